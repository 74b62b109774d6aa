"""Error hierarchy shared by every clusterspace process.

Each concern has one small exception type deriving from a builtin, so callers can
catch either the precise type or the builtin (python-control style).  Foreign
exceptions are mapped to these at the boundary with ``raise ... from exc``.

Brick-side module: Python 3.5 compatible, standard library only.
"""


class ClusterspaceError(Exception):
    """Base class of every error raised on purpose by clusterspace."""


class ConfigError(ClusterspaceError, ValueError):
    """A configuration key is unknown, ill-typed or out of range (message names the key)."""


class DecodeError(ClusterspaceError, ValueError):
    """A wire frame could not be decoded or failed validation (message names the field)."""

    def __init__(self, message, field=None):
        super(DecodeError, self).__init__(message)
        self.field = field


class InvalidIdError(ClusterspaceError, ValueError):
    """A robot or cluster id does not match ``[A-Za-z0-9_-]{1,32}``."""


class LinkError(ClusterspaceError, OSError):
    """The transport (zenoh, UDP, in-process) failed or was used after close."""


class HardwareError(ClusterspaceError, OSError):
    """A motor or sensor is missing, disconnected or returned nonsense."""
