"""The lifeline between ``cluster up`` and its children: a child notices when the
supervisor is gone, however it went (SIGKILL included), and stops as on SIGTERM.

The supervisor makes one pipe (:func:`open_lifeline`), keeps its write end open for
as long as it lives and passes the read end to every child (``pass_fds``) with its
number in the environment variable :data:`ENV`.  Nothing is ever written: the read
end reaches end-of-file exactly when the last copy of the write end closes, i.e.
when the supervisor's process is gone.  In the child, :func:`watch` (called once,
early, by the CLI entry) starts a daemon thread blocked on that read; at EOF it sends
this process SIGTERM, so the process's own handlers run its normal stop path (the
agents stop their motors, the coordinator commands a stop).  If the process is still
alive ``hard_exit_s`` later, it is killed (an orphaned cluster must not keep driving).

Standard library only, Python 3.5-clean (the brick's agent may use it too).
"""

import os
import signal
import stat
import threading

#: environment variable naming the lifeline's read-end file descriptor
ENV = "CLUSTER_LIFELINE_FD"

#: seconds between the SIGTERM at end-of-file and a SIGKILL of a process still alive
HARD_EXIT_S = 10.0


def open_lifeline():
    """Supervisor side: return ``(read_fd, write_fd)`` of a new pipe.

    Keep ``write_fd`` open for the supervisor's whole life (never write to it); give
    ``read_fd`` to children with :func:`child_env` and ``pass_fds=(read_fd,)``.  Both
    are non-inheritable (``os.pipe``), so no other child gets them by accident.
    """
    return os.pipe()


def child_env(env, read_fd):
    """Return a copy of the environment mapping ``env`` naming ``read_fd`` as lifeline."""
    env = dict(env)
    env[ENV] = str(read_fd)
    return env


def _on_eof(fd, hard_exit_s):
    """Block until ``fd`` reaches end-of-file, then SIGTERM this process (and later
    SIGKILL it if it is still alive after ``hard_exit_s`` seconds)."""
    try:
        while os.read(fd, 1):
            pass  # nothing is ever written; ignore stray bytes
    except OSError:
        pass  # a closed or broken descriptor: the supervisor is gone as well
    os.kill(os.getpid(), signal.SIGTERM)
    threading.Event().wait(hard_exit_s)
    os.kill(os.getpid(), signal.SIGKILL)


def watch(environ=None, hard_exit_s=HARD_EXIT_S):
    """Child side: if ``environ`` (default ``os.environ``) names a lifeline, start the
    daemon thread watching it and return it; else return None.

    The variable is removed from ``environ`` so that this process's own children do
    not inherit a number that is not theirs.  A number that is not an open pipe is
    ignored (returns None): a stale variable must not stop anything.
    """
    environ = os.environ if environ is None else environ
    value = environ.pop(ENV, None)
    if value is None:
        return None
    try:
        fd = int(value)
        if not stat.S_ISFIFO(os.fstat(fd).st_mode):
            return None
    except (ValueError, OSError):
        return None
    thread = threading.Thread(
        target=_on_eof, args=(fd, hard_exit_s), name="cluster-lifeline", daemon=True
    )
    thread.start()
    return thread
