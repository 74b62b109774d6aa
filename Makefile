# clusterspace: `make demo` and `make test` each set everything up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# pytest-xdist workers for `make test` (two cores); JOBS=0 runs the tests serially
JOBS   ?= 2

.PHONY: demo test test-fast lint typecheck vermin setup report clean test-packages

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cluster --log-level WARNING up --duration 30 --plot out/demo --log-dir out/demo/logs --summary-json out/demo/summary.json

# the thesis's experiments in the lockstep simulator -> docs/thesis-reproduction.md
# (cluster report thesis alone writes into the current folder)
report: $(STAMP)
	$(VENV)/bin/cluster --log-level ERROR report thesis -o docs/thesis-reproduction.md --figures docs/figures/thesis

vermin: $(STAMP)
	$(VENV)/bin/vermin --no-tips --target=3.5- --violations $$($(PY) -m agents.brickside)

# ruff check, ruff format --check and mypy (the typecheck target)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

# mypy on protocol/, coordinator/ and sim/ ([tool.mypy] in pyproject.toml); part of lint
typecheck: $(STAMP)
	$(VENV)/bin/mypy

# Debian packages used as real components by the tests (OpenSSH server, systemd-analyze)
test-packages:
	sh tools/ensure-test-packages

test: $(STAMP) vermin test-packages
	$(PY) -m pytest -q -n $(JOBS) --durations=25

# the edit-test loop: every test not marked slow (pyproject.toml [tool.pytest.ini_options])
test-fast: $(STAMP) test-packages
	$(PY) -m pytest -q -m "not slow"

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .mypy_cache .ruff_cache
