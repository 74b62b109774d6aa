"""``cluster formation``: change the formation of a running cluster, or show it.

Sub-commands (router ``--router``, cluster ``--cluster``)::

    cluster formation set NAME=VALUE... [--over 5s] [--timeout 3s] [--json]
    cluster formation show [--timeout 3s] [--json]

``set`` sends a ``FormationRequest`` whose ``set`` map is the ``NAME=VALUE`` pairs (shape
variables and the heading ``Q_c``, in their SI unit: m or rad) and ``over_s`` the
``--over`` duration (``5``, ``5s``, ``500ms``; default 0: the coordinator chooses), as a
query on ``cs/<cluster>/formation``; the coordinator checks the change, applies it and
answers with a ``FormationReply``.  ``show`` sends an empty request.  Both print the
coordinator's mode, the formation's members, each variable's reference now and its
target (the value once the change has ended) and the time scale.

Exit codes: 0 the coordinator accepted (or answered ``show``), 1 it refused (one line on
stderr: ``cluster formation: refused: REASON``), 2 no coordinator answered within
``--timeout`` or bad arguments (a ConfigError, printed by the CLI).

With ``--certs`` the tool presents ``--identity`` (default ``operator``): only the
``operator`` and ``fault`` identities may send formation requests (docs/security.md).
The session: :mod:`clusterspace.toolsession`; the messages: :mod:`protocol.formation_wire`.
"""

import json
import logging
import math
import sys
import time

from clusterspace.faultspec import DURATION_HELP, parse_duration
from clusterspace.toolsession import (
    add_sub_net_options,
    open_tool_session,
    tool_stdout,
    tool_target,
)
from protocol import keys
from protocol.errors import ConfigError, DecodeError
from protocol.messages import MAX_FORMATION_ENTRIES, MAX_FORMATION_OVER_S, MAX_TEXT_LEN

log = logging.getLogger(__name__)

#: default identity of the tool (its certificate with --certs, its name in the request)
OPERATOR = "operator"
#: how long the tool waits for the coordinator's reply, s
REPLY_TIMEOUT_S = 3.0
#: a request that found no coordinator sooner than this before its timeout is sent again
#: (a fresh session may not know the route yet), s
RETRY_MARGIN_S = 0.1
RETRY_PAUSE_S = 0.05


def parse_assignments(items):
    """``["d_c=0.4", "Q_c=1.57"]`` -> ``{"d_c": 0.4, "Q_c": 1.57}`` (floats).

    Raises ConfigError naming the item for a missing ``=``, an empty or too long name, a
    value that is not a finite number, a name given twice, or more than 64 pairs.
    """
    out = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ConfigError("%r: expected NAME=VALUE, e.g. d_c=0.4" % (item,))
        if len(name) > MAX_TEXT_LEN:
            raise ConfigError("%r: a name has at most %d characters" % (item, MAX_TEXT_LEN))
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise ConfigError(
                "%r: %r is not a finite number (SI units: m or rad)" % (item, text.strip())
            )
        if name in out:
            raise ConfigError("%r: %s is given twice" % (item, name))
        out[name] = value
    if len(out) > MAX_FORMATION_ENTRIES:
        raise ConfigError("at most %d NAME=VALUE pairs, got %d" % (MAX_FORMATION_ENTRIES, len(out)))
    return out


def parse_over(text):
    """``--over``: seconds in [0, 600] from ``5``, ``5s`` or ``500ms`` (ConfigError)."""
    over_s = parse_duration(text, "--over")
    if over_s > MAX_FORMATION_OVER_S:
        raise ConfigError("--over: %r is longer than %g s" % (text, MAX_FORMATION_OVER_S))
    return over_s


def reply_table(reply):
    """The text ``show`` prints for a decoded ``FormationReply``."""
    lines = [
        "mode        %s" % reply.mode,
        "members     %s" % (", ".join(reply.members) or "(none)"),
        "time scale  %.3f" % reply.time_scale,
        "%-10s %12s %12s" % ("variable", "reference", "target"),
    ]
    for name, now, target in zip(reply.names, reply.reference, reply.targets):
        lines.append("%-10s %12.4f %12.4f" % (name, now, target))
    return "\n".join(lines)


def reply_dict(reply):
    """A decoded ``FormationReply`` as a JSON-able dict (its fields)."""
    return dict(reply._asdict())


def ask(session, cluster, payload, timeout_s, clock=time.monotonic):
    """Send the request until a coordinator answers or ``timeout_s`` (s) has passed; returns
    the reply payload (bytes) or None.  A request is sent again only when it came back
    with no reply well before its timeout (no coordinator known yet on the route), never
    after one that may have reached the coordinator."""
    from protocol.zenoh_link import request_formation

    deadline = clock() + timeout_s
    while True:
        remaining = deadline - clock()
        if remaining <= 0.0:
            return None
        started = clock()
        got = request_formation(session, cluster, payload, remaining)
        if got is not None:
            return got
        if clock() - started >= remaining - RETRY_MARGIN_S:
            return None  # it waited out its timeout: the coordinator may have had it
        time.sleep(RETRY_PAUSE_S)


# --------------------------------------------------------------------------- CLI


def add_parser(sub, formatter, common_net):
    """Add ``cluster formation`` and its sub-commands to the subparsers ``sub``."""
    p = sub.add_parser(
        "formation",
        formatter_class=formatter,
        help="change the formation of a running cluster (shape, heading), or show it",
        description="Ask the coordinator of a running cluster to move its formation to new "
        "shape values or a new heading Q_c (a smooth change over --over), or show the "
        "formation.  Values are in SI units (m, rad).\n"
        "Exit codes: 0 accepted, 1 refused (the reason on stderr), 2 no coordinator "
        "answered or bad arguments.",
    )
    common_net(p, identity=OPERATOR)
    fsub = p.add_subparsers(dest="formation_command", metavar="FORMATION_COMMAND")
    fsub.required = True

    def options(q):
        add_sub_net_options(q, "formation", OPERATOR)
        q.add_argument(
            "--timeout",
            metavar="DURATION",
            default="%gs" % REPLY_TIMEOUT_S,
            help="how long to wait for the coordinator's answer (default: %gs)" % REPLY_TIMEOUT_S,
        )
        q.add_argument(
            "--json",
            action="store_true",
            help="print the coordinator's reply as one JSON object (its fields)",
        )

    q = fsub.add_parser(
        "set",
        formatter_class=formatter,
        help="move shape variables and/or the heading Q_c to new values",
        description="Set shape variables (e.g. d_c for two robots; beta_c, q_c, p_c for "
        "three) and the heading Q_c to new final values; the coordinator moves the "
        "formation there smoothly over --over and confirms, or refuses with the reason "
        "(an unknown name, a pose variable, robots that would collide...).  %s." % DURATION_HELP,
    )
    q.add_argument(
        "assignments",
        metavar="NAME=VALUE",
        nargs="+",
        help="a variable and its new value in m or rad, e.g. d_c=0.4 Q_c=1.57",
    )
    q.add_argument(
        "--over",
        metavar="DURATION",
        default="0",
        help="how long the change takes, e.g. 5s or 500ms (default: 0, the coordinator chooses)",
    )
    options(q)

    q = fsub.add_parser(
        "show",
        formatter_class=formatter,
        help="show the formation: mode, members, reference and targets, time scale",
        description="Ask the coordinator for its formation: mode, members in slot order, "
        "each variable's reference now and its target, and the time scale.",
    )
    options(q)


def _err(text):
    print("cluster formation: %s" % text, file=sys.stderr)


def run(args, stop):
    """Run ``cluster formation ...`` from parsed ``args``; returns the exit code (0, 1, 2).

    Bad arguments raise ConfigError and an unreachable router LinkError (the CLI prints
    either and exits with 2).
    """
    from protocol.formation_wire import read_reply, request_payload

    target = tool_target(args)
    operator = keys.validate_id(getattr(args, "identity", None) or OPERATOR, "identity")
    values = parse_assignments(args.assignments) if args.formation_command == "set" else {}
    over_s = parse_over(args.over) if args.formation_command == "set" else 0.0
    timeout_s = parse_duration(args.timeout, "--timeout")
    seq = time.time_ns() // 1000000  # grows across invocations
    payload = request_payload(operator, seq, time.monotonic(), values, over_s)
    out = tool_stdout()
    session = open_tool_session(target.router, target.zenoh_extra)
    try:
        got = ask(session, target.cluster, payload, timeout_s)
    finally:
        try:
            session.close()
        except Exception as exc:  # noqa: BLE001 - closing must never raise
            log.debug("closing the formation tool's session: %s", exc)
    if got is None:
        _err(
            "no coordinator of cluster %s answered within %g s (is it running, and may "
            "this identity ask? docs/security.md)" % (target.cluster, timeout_s)
        )
        return 2
    try:
        reply = read_reply(got)
    except DecodeError as exc:
        _err("the coordinator's reply is invalid: %s" % exc)
        return 2
    if args.json:
        print(json.dumps(reply_dict(reply), sort_keys=True), file=out)
    if not reply.ok:
        _err("refused: %s" % reply.reason)
        out.flush()
        return 1
    if not args.json:
        if values:
            print(
                "accepted: %s%s"
                % (
                    " ".join("%s=%g" % item for item in values.items()),
                    " over %g s" % over_s if over_s > 0 else "",
                ),
                file=out,
            )
        print(reply_table(reply), file=out)
    out.flush()
    return 0
