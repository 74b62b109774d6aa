"""How a one-shot tool reaches the cluster: from its command-line options to a zenoh session.

Every tool that talks to a live cluster (``cluster fault``, ``cluster watch``,
``cluster record``, the benchmarks' clients) opens its session here, so the router
default, the TLS identity, the connect timeout and the "no router" message are the same
for all of them:

* :func:`tool_target` - parsed ``--router``/``--cluster``/``--certs``/``--identity``
  (``clusterspace.cli._common_net``) to a :class:`ToolTarget`: the router endpoint (the
  secure default with ``--certs``), the validated cluster name and the ``zenoh_extra``
  settings of the identity (None without ``--certs``);
* :func:`tool_config` / :func:`open_tool_session` - a zenoh *client* configuration and
  session on that router that gives up after ``connect_timeout_ms`` (default
  :data:`CONNECT_TIMEOUT_MS`; None: retry for ever, as the long-running processes do), a
  :class:`~protocol.errors.LinkError` naming the router otherwise;
* :func:`tool_stdout` - the stream for the tool's results, kept free of zenoh's own log
  lines (which go to file descriptor 1).

Zenoh is imported inside the functions (``cluster --help`` does not load it).
"""

import argparse
import io
import os
import sys
from typing import NamedTuple

from protocol import defaults, keys
from protocol.errors import LinkError

#: how long a tool waits for the router before giving up, ms
CONNECT_TIMEOUT_MS = 3000


class ToolTarget(NamedTuple):
    """Where a tool connects: ``router`` endpoint, ``cluster`` name, ``zenoh_extra``
    settings (the TLS identity; None for plain tcp)."""

    router: str
    cluster: str
    zenoh_extra: dict | None


def add_sub_net_options(parser, tool, identity):
    """``--router``, ``--cluster``, ``--certs`` and ``--identity`` on the sub-command
    ``parser`` of ``cluster TOOL`` (``identity`` its default identity), so they may come
    after the sub-command too; SUPPRESS keeps a value given before it (``cluster TOOL
    --router EP SUB``)."""
    parser.add_argument(
        "--router",
        metavar="ENDPOINT",
        default=argparse.SUPPRESS,
        help="zenoh router endpoint, as `cluster %s --router` (default: %s)"
        % (tool, defaults.ROUTER),
    )
    parser.add_argument(
        "--cluster",
        metavar="NAME",
        default=argparse.SUPPRESS,
        help="cluster name, as `cluster %s --cluster` (default: %s)" % (tool, defaults.CLUSTER),
    )
    parser.add_argument(
        "--certs",
        metavar="DIR",
        default=argparse.SUPPRESS,
        help="as `cluster %s --certs`: mutual TLS (default: none)" % tool,
    )
    parser.add_argument(
        "--identity",
        metavar="NAME",
        default=argparse.SUPPRESS,
        help="as `cluster %s --identity` (default: %s)" % (tool, identity),
    )


def tool_router(args):
    """The router endpoint of a tool: ``--router``, else the (secure) default."""
    from clusterspace.certs import secure_router

    return secure_router(args.router, getattr(args, "certs", None), defaults.ROUTER)


def tool_security(args, router):
    """``zenoh_extra`` of a tool run with parsed ``args``: None without ``--certs``, else
    mutual TLS as ``--identity`` (ConfigError unless ``router`` is ``tls/...``)."""
    from clusterspace.certs import zenoh_security

    return zenoh_security(getattr(args, "certs", None), getattr(args, "identity", None), router)


def tool_target(args):
    """The :class:`ToolTarget` of a tool's parsed ``args`` (``--router``, ``--cluster``,
    ``--certs``, ``--identity``).  Raises ConfigError for a TLS identity that does not fit
    the router and InvalidIdError for a bad cluster name."""
    router = tool_router(args)
    extra = tool_security(args, router)
    cluster = keys.validate_id(args.cluster or defaults.CLUSTER, "cluster name")
    return ToolTarget(router, cluster, extra)


def tool_config(router, zenoh_extra=None, connect_timeout_ms=CONNECT_TIMEOUT_MS):
    """The ``zenoh.Config`` of a tool's client session on ``router``.

    ``zenoh_extra`` further settings (the TLS identity of :func:`tool_security`);
    ``connect_timeout_ms`` how long opening waits for the router, ms (None: for ever).
    """
    from protocol.zenoh_link import make_config

    extra = {} if connect_timeout_ms is None else {"connect/timeout_ms": int(connect_timeout_ms)}
    extra.update(zenoh_extra or {})
    return make_config("client", connect=[router], extra=extra)


def open_tool_session(router, zenoh_extra=None, connect_timeout_ms=CONNECT_TIMEOUT_MS, stop=None):
    """A zenoh client session on ``router`` (:func:`tool_config`).

    Raises LinkError naming the router when it cannot be reached within
    ``connect_timeout_ms`` (ms; None: waits for ever).  ``stop`` the process's stop flag
    (optional): opening then never blocks the main thread, and a stop meanwhile raises
    :class:`protocol.zenoh_link.ConnectCancelled` at once.
    """
    from protocol.zenoh_link import ConnectCancelled, open_session

    try:
        return open_session(
            tool_config(router, zenoh_extra, connect_timeout_ms),
            stop=stop,
            endpoint=router,
            notice_s=None,
        )
    except ConnectCancelled:
        raise
    except LinkError as exc:
        within = (
            "" if connect_timeout_ms is None else " within %g s" % (connect_timeout_ms / 1000.0)
        )
        raise LinkError(
            "no zenoh router reachable at %s%s (is `cluster router` "
            "or `cluster up` running there?): %s" % (router, within, exc)
        ) from exc


def tool_stdout():
    """The stream a tool prints its results to, kept free of zenoh's own log lines.

    zenoh's Rust logger writes to file descriptor 1, which would corrupt ``--json``
    output.  When ``sys.stdout`` is the process's real stdout, fd 1 is pointed at stderr
    (so those log lines land there) and a stream on a duplicate of the original stdout
    is returned; otherwise (tests capturing ``sys.stdout``) ``sys.stdout`` itself.
    """
    if sys.stdout is not sys.__stdout__ or sys.stdout is None:
        return sys.stdout
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return sys.stdout
    sys.stdout.flush()
    keep = os.dup(fd)
    os.dup2(sys.stderr.fileno(), fd)
    return io.TextIOWrapper(io.FileIO(keep, "w"), encoding="utf-8", line_buffering=True)
