"""``cluster fault``: runtime fault injection on one robot's link, and what is in force.

Sub-commands (router ``--router``, cluster ``--cluster``)::

    cluster fault set ROBOT [--delay 50ms] [--jitter 10ms] [--loss 20%] [--burst LEN]
                            [--duplicate 5%] [--reorder 5%] [--direction ...] [--for 5s]
    cluster fault partition ROBOT [--direction ...] [--for 2s]
    cluster fault clear [ROBOT]        no ROBOT: every robot whose liveliness token is present
    cluster fault show [--json]        robot -> the fault its info reports

``set``/``partition``/``clear`` build the fault map with :mod:`protocol.faults` (so an
invalid combination is a :class:`~protocol.errors.ConfigError` naming the key), publish a
``Fault`` message on ``cs/<cluster>/robot/<id>/fault`` (reliable), then query that robot's
``info`` until its ``fault`` field is the map that was sent: the robot (or the gateway of
a UDP robot) confirms it.  Exit codes: 0 done and confirmed, 1 robot not present or no
confirmation in time, 2 bad arguments (raised as ConfigError, printed by the CLI).

Units on the command line: durations are ``50ms``, ``0.05s`` or ``2s`` (a bare number is
seconds); fractions are ``20%`` or ``0.2`` (a bare number above 1 is refused: write
``20%``).  The parsing, message building and formatting here are pure and unit-tested;
only :func:`run` and the ``_Net`` helper touch zenoh (imported inside functions).
"""

import argparse
import io
import json
import logging
import math
import os
import re
import sys
import time

from protocol import codec, defaults, keys
from protocol.errors import ConfigError, DecodeError, LinkError
from protocol.faults import CLEAR, CLEAR_LINK, DIRECTIONS, FaultSpec, LinkFaults
from protocol.messages import SEQ_LIMIT, Fault

log = logging.getLogger(__name__)

#: how long ``set``/``partition``/``clear`` wait for the robot's info to show the fault, s
CONFIRM_TIMEOUT_S = 2.0
#: timeout of one info query or liveliness query, s
QUERY_TIMEOUT_S = 0.5
#: re-publish the fault if the robot has not confirmed it this long after a publish, s
REPUBLISH_AFTER_S = 0.5
#: how long a tool waits for the router before giving up, ms
CONNECT_TIMEOUT_MS = 3000

DURATION_HELP = "durations: 50ms, 0.05s or 2s; a bare number is seconds"
FRACTION_HELP = "fractions: 20% or 0.2 (a bare number must be in 0..1)"

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_DURATION_RE = re.compile(r"\s*(" + _NUMBER + r")\s*([A-Za-z]*)\s*\Z")
_FRACTION_RE = re.compile(r"\s*(" + _NUMBER + r")\s*(%?)\s*\Z")
_DURATION_UNITS = {"": 1.0, "s": 1.0, "ms": 1e-3}

#: command-line option of each fault key (for error messages)
_OPTION_OF = {
    "delay_s": "--delay",
    "jitter_s": "--jitter",
    "loss": "--loss",
    "burst_len": "--burst",
    "duplicate": "--duplicate",
    "reorder": "--reorder",
    "reorder_delay_s": "--reorder-delay",
    "rate_limit_hz": "--rate-limit",
    "for_s": "--for",
    "direction": "--direction",
    "partition": "partition",
}


def _finite(option, text, value):
    if not math.isfinite(value):
        raise ConfigError("%s: %r is not a finite number" % (option, text))
    if value < 0.0:
        raise ConfigError("%s: %r is negative" % (option, text))
    return value


def parse_duration(text, option="duration"):
    """Seconds (float >= 0) from ``"50ms"``, ``"0.05s"``, ``"2s"`` or ``"2"`` (seconds).

    ``option`` names the option in the error.  Raises ConfigError for anything else:
    other or ambiguous units (``"5m"``: minutes or milliseconds?), negative, NaN or
    infinite values.
    """
    m = _DURATION_RE.match(text)
    if m is None:
        raise ConfigError("%s: %r is not a duration (%s)" % (option, text, DURATION_HELP))
    number, unit = m.group(1), m.group(2)
    if unit not in _DURATION_UNITS:
        raise ConfigError(
            "%s: %r: unit %r is ambiguous or unknown; use ms or s (%s)"
            % (option, text, unit, DURATION_HELP)
        )
    return _finite(option, text, float(number) * _DURATION_UNITS[unit])


def parse_fraction(text, option="fraction"):
    """A probability in [0, 1] from ``"20%"`` or ``"0.2"``; ConfigError otherwise.

    A bare number above 1 is refused as ambiguous (``"20"``: 20 % or 2000 %?).
    """
    m = _FRACTION_RE.match(text)
    if m is None:
        raise ConfigError("%s: %r is not a fraction (%s)" % (option, text, FRACTION_HELP))
    value = _finite(option, text, float(m.group(1)))
    if m.group(2):
        value /= 100.0
    elif value > 1.0:
        raise ConfigError(
            "%s: %r: a bare number is a fraction 0..1; did you mean %s%%?"
            % (option, text, m.group(1))
        )
    if value > 1.0:
        raise ConfigError("%s: %r is above 100%%" % (option, text))
    return value


def parse_positive(text, option):
    """A finite number > 0 (e.g. ``--burst 3``); ConfigError otherwise."""
    try:
        value = float(text)
    except ValueError:
        raise ConfigError("%s: %r is not a number" % (option, text)) from None
    _finite(option, text, value)
    if value <= 0.0:
        raise ConfigError("%s: %r must be > 0" % (option, text))
    return value


def _with_option(exc):
    """ConfigError ``exc`` from protocol.faults, prefixed with the option of its key."""
    text = str(exc)
    for key, option in _OPTION_OF.items():
        if "%r" % (key,) in text:
            return ConfigError("%s: %s" % (option, text))
    return ConfigError(text)


def build_faults(
    command,
    direction="both",
    for_s=None,
    delay_s=None,
    jitter_s=None,
    loss=None,
    burst_len=None,
    duplicate=None,
    reorder=None,
    reorder_delay_s=None,
    rate_limit_hz=None,
):
    """The :class:`LinkFaults` of ``command`` (``"set"``, ``"partition"`` or ``"clear"``).

    Values are SI floats (already parsed) or None for "not given".  ``set`` needs at least
    one fault and a combination that changes something (``--burst`` alone does not);
    ``clear`` takes no options.  Raises ConfigError naming the option and the fault key.
    """
    try:
        if command == "clear":
            return CLEAR_LINK
        if command == "partition":
            return LinkFaults.on(direction, FaultSpec(partition=True), for_s)
        if command != "set":
            raise ValueError("unknown fault command %r" % (command,))
        given = dict(
            (k, v)
            for k, v in (
                ("delay_s", delay_s),
                ("jitter_s", jitter_s),
                ("loss", loss),
                ("burst_len", burst_len),
                ("duplicate", duplicate),
                ("reorder", reorder),
                ("reorder_delay_s", reorder_delay_s),
                ("rate_limit_hz", rate_limit_hz),
            )
            if v is not None
        )
        if not given:
            raise ConfigError(
                "set: name at least one fault (--delay, --jitter, --loss, "
                "--duplicate, --reorder, --rate-limit); "
                "`cluster fault partition` partitions, `clear` clears"
            )
        spec = FaultSpec(**given)
        if spec.is_clear():
            raise ConfigError(
                "set: %s changes nothing (--burst needs --loss, --reorder-delay "
                "needs --reorder, zero values are no fault)"
                % ", ".join(_OPTION_OF[k] for k in sorted(given))
            )
        return LinkFaults.on(direction, spec, for_s)
    except ConfigError as exc:
        if str(exc).startswith(("set:", "--")):
            raise
        raise _with_option(exc) from exc


def _compact(spec_dict):
    return dict((k, v) for k, v in spec_dict.items() if CLEAR.to_dict().get(k, object()) != v)


def wire_spec(faults):
    """The wire map of ``faults`` (:class:`LinkFaults`): flat form, default fields left out.

    ``{}`` for clear; e.g. ``{"direction": "both", "delay_s": 0.05, "loss": 0.2,
    "for_s": 5.0}`` (the module docstring of :mod:`protocol.faults`).  Parses back to an
    equal LinkFaults.
    """
    if faults.is_clear():
        return {}
    full = faults.to_dict()
    if "direction" in full:
        out = _compact(full)
        out["direction"] = full["direction"]
    else:
        out = dict(
            (name, _compact(full[name]))
            for name in ("to_robot", "from_robot")
            if _compact(full[name])
        )
    if faults.for_s is not None:
        out["for_s"] = faults.for_s
    return out


def same_faults(reported, sent):
    """True when the fault map a robot reports means the same faults as ``sent``.

    Both are wire maps; a map that does not parse never matches.  A clear ``sent``
    matches a report of ``{}``.
    """
    try:
        a = LinkFaults.from_dict(reported) if reported else CLEAR_LINK
        b = LinkFaults.from_dict(sent) if sent else CLEAR_LINK
    except ConfigError:
        return False
    if a.is_clear() and b.is_clear():
        return True
    return a == b


def _ms(seconds):
    return "%g ms" % round(seconds * 1000.0, 3) if seconds < 1.0 else "%g s" % seconds


def _pct(fraction):
    return "%g%%" % round(fraction * 100.0, 4)


def _describe_spec(spec):
    parts = []
    if spec.partition:
        parts.append("partition")
    if spec.delay_s:
        parts.append("delay %s" % _ms(spec.delay_s))
    if spec.jitter_s:
        parts.append("jitter %s" % _ms(spec.jitter_s))
    if spec.loss:
        parts.append(
            "loss %s" % _pct(spec.loss)
            + (" (bursts of %g)" % spec.burst_len if spec.burst_len is not None else "")
        )
    if spec.duplicate:
        parts.append("duplicate %s" % _pct(spec.duplicate))
    if spec.reorder:
        parts.append("reorder %s by %s" % (_pct(spec.reorder), _ms(spec.reorder_delay_s)))
    if spec.rate_limit_hz is not None:
        parts.append("rate limit %g Hz" % spec.rate_limit_hz)
    return ", ".join(parts) or "clear"


def describe(spec):
    """One human line for a wire fault map: ``"both: delay 20 ms, loss 30%; for 3 s"``.

    ``{}`` is ``"clear"``; a map that does not parse is shown raw with the reason.
    """
    if not spec:
        return "clear"
    try:
        faults = LinkFaults.from_dict(spec)
    except ConfigError as exc:
        return "unreadable %r (%s)" % (spec, exc)
    if faults.is_clear():
        return "clear"
    if faults.to_robot == faults.from_robot:
        text = "both: " + _describe_spec(faults.to_robot)
    else:
        text = "; ".join(
            "%s: %s" % (name, _describe_spec(faults.spec(name)))
            for name in ("to_robot", "from_robot")
            if not faults.spec(name).is_clear()
        )
    if faults.for_s is not None:
        text += "; for %s" % _ms(faults.for_s)
    return text


def fault_message(robot_id, spec, seq, t_s):
    """The encoded :class:`~protocol.messages.Fault` frame for ``robot_id`` (bytes)."""
    return codec.encode(
        Fault(
            id=keys.validate_id(robot_id), seq=int(seq) % SEQ_LIMIT, t=float(t_s), spec=dict(spec)
        )
    )


def put_fault(session, cluster, robot_id, spec):
    """Publish ``spec`` as ``robot_id``'s fault frame on an open zenoh ``session`` (no
    confirmation; ``seq`` from the wall clock in microseconds, like the tool's)."""
    session.put(
        keys.fault_key(cluster, robot_id),
        fault_message(robot_id, spec, int(time.time() * 1e6), time.monotonic()),
    )


def show_table(rows):
    """Text table of ``{robot: {"present": bool, "answered": bool, "fault": map|None}}``."""
    lines = ["%-12s %-8s %s" % ("robot", "present", "fault")]
    for rid in sorted(rows):
        row = rows[rid]
        if not row["answered"]:
            fault = "(no info reply)"
        else:
            fault = "-" if not row["fault"] else describe(row["fault"])
        lines.append("%-12s %-8s %s" % (rid, "yes" if row["present"] else "no", fault))
    if not rows:
        lines.append("(no robot present)")
    return "\n".join(lines)


# --------------------------------------------------------------------------- network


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


def tool_security(args, router):
    """``zenoh_extra`` of a tool run with parsed ``args``: None without ``--certs``, else
    mutual TLS as ``--identity`` (ConfigError unless ``router`` is ``tls/...``)."""
    from clusterspace.certs import zenoh_security

    return zenoh_security(getattr(args, "certs", None), getattr(args, "identity", None), router)


def tool_router(args):
    """The router endpoint of a tool: ``--router``, else the (secure) default."""
    from clusterspace.certs import secure_router

    return secure_router(args.router, getattr(args, "certs", None), defaults.ROUTER)


def open_tool_session(router, zenoh_extra=None):
    """A zenoh client session on ``router`` that gives up after ``CONNECT_TIMEOUT_MS``.

    ``zenoh_extra`` further settings (the TLS identity of :func:`tool_security`).
    Raises LinkError naming the router when it cannot be reached.
    """
    from protocol.zenoh_link import make_config, open_session

    extra = {"connect/timeout_ms": CONNECT_TIMEOUT_MS}
    extra.update(zenoh_extra or {})
    try:
        return open_session(make_config("client", connect=[router], extra=extra))
    except LinkError as exc:
        raise LinkError(
            "no zenoh router reachable at %s within %.0f s (is `cluster router` "
            "or `cluster up` running there?): %s" % (router, CONNECT_TIMEOUT_MS / 1000.0, exc)
        ) from exc


def _matching(pub):
    """True when ``pub`` (a zenoh Publisher) has a matching subscriber."""
    status = pub.matching_status
    return bool(getattr(status, "matching", status))


class _Net:
    """A zenoh client session for one cluster: presence, info queries, fault publishing."""

    def __init__(self, router, cluster, zenoh_extra=None):
        self.cluster = keys.validate_id(cluster, "cluster name")
        self.session = open_tool_session(router, zenoh_extra)
        self._pubs = {}
        self._seq = time.time_ns() // 1000000  # grows across invocations

    def present(self):
        """Robot ids whose liveliness token ``cs/<cluster>/robot/<id>/alive`` is present."""
        import zenoh

        out = set()
        try:
            replies = self.session.liveliness().get(
                keys.robot_wildcard(self.cluster, "alive"), timeout=QUERY_TIMEOUT_S
            )
            for reply in replies:
                if reply.ok is not None:
                    try:
                        out.add(keys.parse_robot_key(str(reply.ok.key_expr))[1])
                    except ValueError as exc:
                        log.warning("ignoring liveliness token %s: %s", reply.ok.key_expr, exc)
        except zenoh.ZError as exc:
            raise LinkError("liveliness query: %s" % exc) from exc
        return out

    def infos(self, robot_ids):
        """``{id: Info or None}``: each robot's info reply (None: no or invalid reply)."""
        import zenoh

        pending = {}
        out = {}
        try:
            for rid in robot_ids:  # all queries in flight at once
                pending[rid] = self.session.get(
                    keys.info_key(self.cluster, rid),
                    target=zenoh.QueryTarget.ALL,
                    timeout=QUERY_TIMEOUT_S,
                )
            for rid, replies in pending.items():
                out[rid] = None
                for reply in replies:
                    if reply.ok is None or out[rid] is not None:
                        continue
                    try:
                        out[rid] = codec.decode(reply.ok.payload.to_bytes(), expected_kind="info")
                    except DecodeError as exc:
                        log.warning("invalid info reply of %s: %s", rid, exc)
        except zenoh.ZError as exc:
            raise LinkError("info query: %s" % exc) from exc
        return out

    def publish(self, robot_id, spec, wait_match_s=1.0):
        """Publish the fault map ``spec`` to ``robot_id`` (reliable), once."""
        import zenoh

        try:
            pub = self._pubs.get(robot_id)
            if pub is None:
                pub = self.session.declare_publisher(
                    keys.fault_key(self.cluster, robot_id),
                    reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                self._pubs[robot_id] = pub
                # a fresh publisher learns the robot's subscriber from the router first
                deadline = time.monotonic() + wait_match_s
                while not _matching(pub) and time.monotonic() < deadline:
                    time.sleep(0.01)
            self._seq += 1
            pub.put(fault_message(robot_id, spec, self._seq, time.monotonic()))
        except zenoh.ZError as exc:
            raise LinkError("publishing the fault of %s: %s" % (robot_id, exc)) from exc

    def close(self):
        try:
            self.session.close()
        except Exception as exc:  # noqa: BLE001 - closing must never raise
            log.debug("closing the fault tool's session: %s", exc)


def apply_and_confirm(net, robot_id, spec, stop, timeout_s=CONFIRM_TIMEOUT_S, clock=time.monotonic):
    """Publish ``spec`` to ``robot_id`` and wait until its info reports it.

    Returns ``(confirmed, elapsed_s, last_reported)``: ``last_reported`` is the fault map
    of the last info reply (None if the robot never answered).  The fault is published
    again if it is not confirmed ``REPUBLISH_AFTER_S`` after a publish (a first frame can
    be lost while a fresh session learns its routes).
    """
    t0 = clock()
    last = None
    published_s = None
    while True:
        now = clock()
        if published_s is None or now - published_s >= REPUBLISH_AFTER_S:
            net.publish(robot_id, spec)
            published_s = clock()
        info = net.infos([robot_id]).get(robot_id)
        if info is not None:
            last = info.fault
            if same_faults(info.fault, spec):
                return True, clock() - t0, last
        if clock() - t0 >= timeout_s or stop():
            return False, clock() - t0, last
        time.sleep(0.02)


# --------------------------------------------------------------------------- CLI


def add_parser(sub, formatter, common_net):
    """Add ``cluster fault`` and its sub-commands to the subparsers ``sub``."""
    p = sub.add_parser(
        "fault",
        formatter_class=formatter,
        help="inject network faults on a robot's link at run time, or show them",
        description="Set, partition, clear or show the network faults on a robot's link "
        "while the cluster runs.  The robot's agent (or the gateway of a UDP "
        "robot) applies them to that robot's own traffic and confirms them in "
        "its info reply; this command waits for that confirmation.\n"
        "Units: %s; %s.\n"
        "Exit codes: 0 confirmed, 1 robot not present or not confirmed in time, "
        "2 bad arguments." % (DURATION_HELP, FRACTION_HELP),
    )
    common_net(p, identity="fault")
    fsub = p.add_subparsers(dest="fault_command", metavar="FAULT_COMMAND")
    fsub.required = True

    def net_options(q):
        # --router/--cluster also after the sub-command (``cluster fault set r1 --router
        # EP``); SUPPRESS keeps a value given before it (``cluster fault --router EP set``)
        q.add_argument(
            "--router",
            metavar="ENDPOINT",
            default=argparse.SUPPRESS,
            help="zenoh router endpoint, as `cluster fault --router` (default: %s)"
            % defaults.ROUTER,
        )
        q.add_argument(
            "--cluster",
            metavar="NAME",
            default=argparse.SUPPRESS,
            help="cluster name, as `cluster fault --cluster` (default: %s)" % defaults.CLUSTER,
        )
        q.add_argument(
            "--certs",
            metavar="DIR",
            default=argparse.SUPPRESS,
            help="as `cluster fault --certs`: mutual TLS (default: none)",
        )
        q.add_argument(
            "--identity",
            metavar="NAME",
            default=argparse.SUPPRESS,
            help="as `cluster fault --identity` (default: fault)",
        )

    def direction_and_for(q):
        q.add_argument(
            "--direction",
            choices=DIRECTIONS,
            default="both",
            help="to_robot (commands), from_robot (states) or both (default: both)",
        )
        q.add_argument(
            "--for",
            dest="for_",
            metavar="DURATION",
            default=None,
            help="clear by itself this long after the robot received it "
            "(default: until changed); e.g. 5s",
        )
        q.add_argument(
            "--timeout",
            metavar="DURATION",
            default="%gs" % CONFIRM_TIMEOUT_S,
            help="how long to wait for the robot's confirmation (default: %gs)" % CONFIRM_TIMEOUT_S,
        )

    q = fsub.add_parser(
        "set",
        formatter_class=formatter,
        help="set delay, jitter, loss, duplication, reordering on a link",
        description="Replace the faults on ROBOT's link by these (what is "
        "not named is clear).  %s; %s." % (DURATION_HELP, FRACTION_HELP),
    )
    q.add_argument("robot", metavar="ROBOT", help="robot id")
    net_options(q)
    q.add_argument(
        "--delay", metavar="DURATION", help="added latency per frame, e.g. 50ms (default: none)"
    )
    q.add_argument(
        "--jitter",
        metavar="DURATION",
        help="uniform +-jitter on the delay (never reorders), e.g. 10ms (default: none)",
    )
    q.add_argument(
        "--loss", metavar="FRACTION", help="long-run loss probability, e.g. 20%% (default: none)"
    )
    q.add_argument(
        "--burst",
        metavar="LEN",
        help="mean loss burst length in frames (Gilbert-Elliott; default: independent losses)",
    )
    q.add_argument(
        "--duplicate", metavar="FRACTION", help="duplication probability, e.g. 5%% (default: none)"
    )
    q.add_argument(
        "--reorder",
        metavar="FRACTION",
        help="probability a frame is held back so later ones overtake it (default: none)",
    )
    q.add_argument(
        "--reorder-delay",
        metavar="DURATION",
        help="how long a reordered frame is held back (default: 20ms)",
    )
    q.add_argument(
        "--rate-limit", metavar="HZ", help="at most this many frames per second (default: no limit)"
    )
    direction_and_for(q)

    q = fsub.add_parser(
        "partition",
        formatter_class=formatter,
        help="drop every frame of a link (fault frames still pass)",
        description="Partition ROBOT's link: every state and/or command is "
        "dropped; fault frames bypass the fault layer, so "
        "`cluster fault clear ROBOT` always lifts it.  %s." % DURATION_HELP,
    )
    q.add_argument("robot", metavar="ROBOT", help="robot id")
    net_options(q)
    direction_and_for(q)

    q = fsub.add_parser(
        "clear",
        formatter_class=formatter,
        help="clear the faults of one robot, or of every present robot",
        description="Clear every fault on ROBOT's link; without ROBOT, on the "
        "link of every robot whose liveliness token is present.",
    )
    q.add_argument(
        "robot",
        metavar="ROBOT",
        nargs="?",
        default=None,
        help="robot id (default: every present robot)",
    )
    net_options(q)
    q.add_argument(
        "--timeout",
        metavar="DURATION",
        default="%gs" % CONFIRM_TIMEOUT_S,
        help="how long to wait for each robot's confirmation (default: %gs)" % CONFIRM_TIMEOUT_S,
    )

    q = fsub.add_parser(
        "show",
        formatter_class=formatter,
        help="show the fault in force on every present robot's link",
        description="Query the info of every robot whose liveliness token is "
        "present and print robot -> the fault its info reports.",
    )
    net_options(q)
    q.add_argument(
        "--json",
        action="store_true",
        help='print one JSON object: {"cluster": ..., "robots": {id: {"present", '
        '"answered", "fault"}}}',
    )


def faults_from_args(args):
    """The :class:`LinkFaults` that parsed ``args`` ask for (ConfigError if invalid)."""
    command = args.fault_command
    if command == "clear":
        return CLEAR_LINK
    for_s = None if args.for_ is None else parse_duration(args.for_, "--for")
    if for_s is not None and for_s <= 0.0:
        raise ConfigError("--for: %r must be > 0" % (args.for_,))
    if command == "partition":
        return build_faults("partition", args.direction, for_s)

    def opt(value, parse, option):
        return None if value is None else parse(value, option)

    return build_faults(
        "set",
        args.direction,
        for_s,
        delay_s=opt(args.delay, parse_duration, "--delay"),
        jitter_s=opt(args.jitter, parse_duration, "--jitter"),
        loss=opt(args.loss, parse_fraction, "--loss"),
        burst_len=opt(args.burst, parse_positive, "--burst"),
        duplicate=opt(args.duplicate, parse_fraction, "--duplicate"),
        reorder=opt(args.reorder, parse_fraction, "--reorder"),
        reorder_delay_s=opt(args.reorder_delay, parse_duration, "--reorder-delay"),
        rate_limit_hz=opt(args.rate_limit, parse_positive, "--rate-limit"),
    )


def _err(text):
    print("cluster fault: %s" % text, file=sys.stderr)


#: rounds of info queries ``cluster fault show`` makes for robots that have not answered
#: (each of up to QUERY_TIMEOUT_S: one slow reply on a loaded machine is not "no answer")
SHOW_QUERY_ROUNDS = 3


def _show(net, as_json, out):
    present = net.present()
    infos = net.infos(sorted(present))
    for _ in range(SHOW_QUERY_ROUNDS - 1):
        silent = sorted(rid for rid in present if infos.get(rid) is None)
        if not silent:
            break
        infos.update(net.infos(silent))
    rows = dict(
        (
            rid,
            {
                "present": True,
                "answered": infos.get(rid) is not None,
                "fault": None if infos.get(rid) is None else dict(infos[rid].fault),
            },
        )
        for rid in present
    )
    if as_json:
        print(json.dumps({"cluster": net.cluster, "robots": rows}, sort_keys=True), file=out)
    else:
        print(show_table(rows), file=out)
    return 0


def _apply(net, robot_ids, spec, timeout_s, stop, out):
    failed = 0
    for rid in robot_ids:
        ok, elapsed, last = apply_and_confirm(net, rid, spec, stop, timeout_s)
        if ok:
            print(
                "%s: %s (confirmed by the robot in %.2f s)" % (rid, describe(spec), elapsed),
                file=out,
            )
        else:
            failed += 1
            if last is None:
                _err("%s did not confirm the fault within %.1f s: no info reply" % (rid, timeout_s))
            else:
                _err(
                    "%s did not confirm the fault within %.1f s: its info reports %s, "
                    "not %s" % (rid, timeout_s, describe(last), describe(spec))
                )
    return 1 if failed else 0


def run(args, stop):
    """Run ``cluster fault ...`` from parsed ``args``; returns the exit code (0, 1).

    Bad arguments raise ConfigError (the CLI prints it and exits with 2); an unreachable
    router raises LinkError.
    """
    router = tool_router(args)
    extra = tool_security(args, router)
    cluster = keys.validate_id(args.cluster or defaults.CLUSTER, "cluster name")
    command = args.fault_command
    robot = getattr(args, "robot", None)
    if robot is not None:
        keys.validate_id(robot)
    spec = None
    timeout_s = None
    if command != "show":
        spec = wire_spec(faults_from_args(args))
        timeout_s = parse_duration(args.timeout, "--timeout")
    out = tool_stdout()
    net = _Net(router, cluster, extra)
    try:
        if command == "show":
            return _show(net, args.json, out)
        present = net.present()
        if robot is None:
            targets = sorted(present)
            if not targets:
                print("no robot present in cluster %s: nothing to clear" % cluster, file=out)
                return 0
        elif robot not in present:
            _err(
                "robot %r is not present in cluster %s (present: %s)"
                % (robot, cluster, ", ".join(sorted(present)) or "none")
            )
            return 1
        else:
            targets = [robot]
        return _apply(net, targets, spec, timeout_s, stop, out)
    finally:
        net.close()
        out.flush()
