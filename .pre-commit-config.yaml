# pre-commit hooks: `make setup`, then `.venv/bin/pre-commit install` once per clone.
# Every hook is local and runs the tool pinned in the project's venv (.venv, made by
# `make setup` from the dev extra), so nothing is fetched and a hook checks exactly what
# `make lint`, `make typecheck` and `make vermin` check.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: vermin-brickside
        name: vermin (brick-side modules, Python 3.5)
        entry: sh -c '.venv/bin/vermin --no-tips --target=3.5- --violations $(.venv/bin/python -m agents.brickside)'
        language: system
        files: ^(protocol|agents)/.*\.py$
        pass_filenames: false
      - id: brickside-syntax
        name: brick-side syntax vermin misses (trailing comma after *args)
        entry: .venv/bin/python -m pytest -q -p no:cacheprovider tests/test_brickside_syntax.py
        language: system
        files: ^((protocol|agents)/.*\.py|pyproject\.toml|tests/test_brickside_syntax\.py)$
        pass_filenames: false
      - id: mypy
        name: mypy (protocol, coordinator, sim)
        entry: .venv/bin/mypy
        language: system
        files: ^(protocol|agents|coordinator|sim)/.*\.py$|^pyproject\.toml$
        pass_filenames: false
