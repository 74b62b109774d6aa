"""Zenoh's own (Rust) log lines into Python's logging: stderr, our format, our level.

zenoh-python's logger (``zenoh.init_log_from_env_or``) writes to file descriptor 1, the
process's stdout, with ANSI colours: a zenoh error once became the first line of
``cluster bench``'s table, and could corrupt any ``--json`` output.  :func:`route_native_stdout`
makes descriptor 1 a pipe read by a daemon thread and gives Python's ``sys.stdout`` the
original stdout (a duplicate of it), so

* what Python prints goes where it always went;
* a zenoh log line (``<time> LEVEL ... message``) is logged through the ``zenoh`` logger at
  its level (colours and the time stamp dropped): it reaches stderr in our format, and
  only if our level lets it through;
* anything else written to descriptor 1 by native code (or by a child process that
  inherited it) is passed through to the original stdout unchanged.

Done at most once per process (:func:`route_native_stdout` returns False afterwards, and
when it cannot: no descriptor 1, e.g. a closed stdout).  Host side only.
"""

from __future__ import annotations

import atexit
import io
import logging
import os
import re
import sys
import threading

log = logging.getLogger("zenoh")

#: an ANSI escape sequence (colours, bold) in a zenoh log line
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
#: a zenoh (tracing) log line: time stamp, level, the rest (target and message)
_LINE = re.compile(r"^\s*(\S+)\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+(.*)$")
#: the start of what may be a zenoh log line (an ANSI escape or a time stamp's year)
_MAYBE_LOG = re.compile(rb"^(\x1b|\s*\d)")
#: the thread id zenoh puts before a log line's target
_THREAD = re.compile(r"^ThreadId\(\d+\)\s+")
#: a Rust source location in a zenoh message (`` at /root/.cargo/.../x.rs:388.``): at its
#: end, and inside where one error wraps another (``Json5Err(... at .../endpoint.rs:615.")``)
_RUST_PATH = re.compile(r"\s+at\s+\S+\.rs:\d+(?::\d+)?\.?")
LEVELS = {
    "TRACE": logging.DEBUG,
    "DEBUG": logging.DEBUG,
    "INFO": logging.INFO,
    "WARN": logging.WARNING,
    "ERROR": logging.ERROR,
}

_lock = threading.Lock()
_routed: list[bool] = []


def strip_rust_path(text: str) -> str:
    """``text`` without its Rust source locations (zenoh's error messages end in one:
    ``... Timeout! at /root/.cargo/git/.../orchestrator.rs:388.``; a wrapped error has
    one inside, too) and without trailing white space."""
    return _RUST_PATH.sub("", text).rstrip()


def parse_line(line: str) -> tuple[int, str] | None:
    """``(logging level, message)`` of one zenoh log line (colours, time stamp and a
    trailing Rust source location dropped), or None if ``line`` is not one."""
    match = _LINE.match(_ANSI.sub("", line.rstrip("\r\n")))
    if match is None:
        return None
    message = _THREAD.sub("", match.group(3), count=1)
    return LEVELS[match.group(2)], strip_rust_path(message)


def _pump(read_fd: int, passthrough) -> None:
    """Read what native code writes to descriptor 1 from ``read_fd`` until EOF: log each
    complete zenoh log line, pass everything else on to ``passthrough`` at once (a
    partial line too, e.g. a status line redrawn with a carriage return; only a partial
    line that may be the start of a zenoh log line waits for its end)."""
    pending = b""
    while True:
        try:
            chunk = os.read(read_fd, 65536)
        except OSError:
            chunk = b""
        if not chunk:
            break
        pending += chunk
        lines = pending.split(b"\n")
        pending = lines.pop()  # the part after the last newline
        out = []
        for raw in lines:
            parsed = parse_line(raw.decode("utf-8", "replace"))
            if parsed is None:
                out.append(raw + b"\n")
            else:
                if out:
                    _write(passthrough, b"".join(out))
                    out = []
                log.log(parsed[0], "%s", parsed[1])
        if pending and not _MAYBE_LOG.match(pending):
            out.append(pending)
            pending = b""
        if out:
            _write(passthrough, b"".join(out))
    if pending:
        _write(passthrough, pending)
    os.close(read_fd)


def _write(stream, data: bytes) -> None:
    try:
        stream.write(data)
        stream.flush()
    except (OSError, ValueError):
        pass


def _on_fd_1(stream) -> bool:
    """True if ``stream`` writes to descriptor 1 (not a test's capture, not None)."""
    try:
        return stream is not None and stream.fileno() == 1
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
        return False


def route_native_stdout() -> bool:
    """Route what native code writes to descriptor 1 (zenoh's log) through a pipe into
    Python's logging, and Python's ``sys.stdout`` to the original stdout.  Returns True
    if it did so now (once per process)."""
    with _lock:
        if _routed or not _on_fd_1(sys.stdout):
            return False  # done already, or stdout is not ours (a test's capture)
        _routed.append(True)
        try:
            original = os.dup(1)
        except OSError:
            return False
        sys.stdout.flush()
        read_fd, write_fd = os.pipe()
        os.dup2(write_fd, 1)
        os.close(write_fd)
        sys.stdout = _like(sys.stdout, original)  # Python's prints: the real stdout
        passthrough = open(os.dup(original), "wb", buffering=0)
        pump = threading.Thread(
            target=_pump, args=(read_fd, passthrough), name="zenoh-log", daemon=True
        )
        pump.start()
        restore = os.dup(original)
        atexit.register(_drain, restore, pump)
        return True


def _like(previous, fd: int):
    """A text stream on ``fd`` buffered as ``previous`` was (a terminal: by line;
    PYTHONUNBUFFERED: no buffer at all, every write goes straight to the descriptor)."""
    unbuffered = isinstance(getattr(previous, "buffer", None), io.FileIO)
    binary = open(fd, "wb", buffering=0 if unbuffered else -1, closefd=True)
    return io.TextIOWrapper(
        binary,
        encoding=getattr(previous, "encoding", None),
        errors=getattr(previous, "errors", None),
        line_buffering=bool(getattr(previous, "line_buffering", False)),
        write_through=unbuffered or bool(getattr(previous, "write_through", False)),
    )


def _drain(restore_fd: int, pump: threading.Thread) -> None:
    """At exit: put the original stdout back on descriptor 1, which closes the pipe's
    write end, and let the pump log and pass on what is left (at most 1 s)."""
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        pass
    os.dup2(restore_fd, 1)
    os.close(restore_fd)
    pump.join(timeout=1.0)
