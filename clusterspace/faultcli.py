"""``cluster fault``: runtime fault injection on one robot's link, and what is in force.

Sub-commands (router ``--router``, cluster ``--cluster``)::

    cluster fault set ROBOT [--delay 50ms] [--jitter 10ms] [--loss 20%] [--burst LEN]
                            [--duplicate 5%] [--reorder 5%] [--direction ...] [--for 5s]
    cluster fault partition ROBOT [--direction ...] [--for 2s]
    cluster fault clear [ROBOT]        no ROBOT: every robot whose liveliness token is present
    cluster fault show [--json]        robot -> the fault its info reports

``set``/``partition``/``clear`` build the fault map with :mod:`protocol.faults` (so an
invalid combination is a :class:`~protocol.errors.ConfigError` naming the key), publish a
``Fault`` message on ``cs/<cluster>/robot/<id>/fault`` (the fault channel's QoS in
:data:`protocol.zenoh_link.QOS`: reliable, blocking), then query that robot's
``info`` until its ``fault`` field is the map that was sent: the robot (or the gateway of
a UDP robot) confirms it.  Exit codes: 0 done and confirmed, 1 robot not present or no
confirmation in time, 2 bad arguments (raised as ConfigError, printed by the CLI).

Units on the command line, the fault map and its wire form: :mod:`clusterspace.faultspec`;
the session (router, TLS identity, connect timeout): :mod:`clusterspace.toolsession`.
Only :func:`run` and the ``_Net`` helper touch zenoh (imported inside functions).
"""

import json
import logging
import sys
import time

from clusterspace.faultspec import (
    DURATION_HELP,
    FRACTION_HELP,
    build_faults,
    describe,
    fault_message,
    parse_duration,
    parse_fraction,
    parse_positive,
    same_faults,
    wire_spec,
)
from clusterspace.toolsession import (
    add_sub_net_options,
    open_tool_session,
    tool_stdout,
    tool_target,
)
from protocol import codec, keys
from protocol.errors import ConfigError, DecodeError, LinkError
from protocol.faults import CLEAR_LINK, DIRECTIONS
from protocol.messages import wall_clock_seq

log = logging.getLogger(__name__)

#: how long ``set``/``partition``/``clear`` wait for the robot's info to show the fault, s
CONFIRM_TIMEOUT_S = 2.0
#: timeout of one info query or liveliness query, s
QUERY_TIMEOUT_S = 0.5
#: re-publish the fault if the robot has not confirmed it this long after a publish, s
REPUBLISH_AFTER_S = 0.5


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
        # the tools' seq: wall-clock microseconds, like every sender's (the agents' replay
        # window compares them across tools, docs/protocol.md "Fault frame order")
        self._seq = wall_clock_seq()
        #: id -> the ``fault_seq`` of its newest info reply (-1: none applied, or an
        #: agent too old to say)
        self.fault_seqs = {}

    def present(self):
        """Robot ids whose liveliness token ``cs/<cluster>/robot/<id>/alive`` is present."""
        import zenoh

        from protocol.zenoh_link import zenoh_error_text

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
            raise LinkError("liveliness query: %s" % zenoh_error_text(exc)) from exc
        return out

    def infos(self, robot_ids):
        """``{id: Info or None}``: each robot's info reply (None: no or invalid reply)."""
        import zenoh

        from protocol.zenoh_link import zenoh_error_text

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
                    extras = {}
                    try:
                        out[rid] = codec.decode(
                            reply.ok.payload.to_bytes(), expected_kind="info", extras=extras
                        )
                        self.fault_seqs[rid] = extras["fault_seq"]
                    except DecodeError as exc:
                        log.warning("invalid info reply of %s: %s", rid, exc)
        except zenoh.ZError as exc:
            raise LinkError("info query: %s" % zenoh_error_text(exc)) from exc
        return out

    def publish(self, robot_id, spec, wait_match_s=1.0):
        """Publish the fault map ``spec`` to ``robot_id`` (the fault channel's QoS), once;
        return the frame's ``seq``."""
        import zenoh

        from protocol.link import FAULT
        from protocol.zenoh_link import declare_publisher, zenoh_error_text

        try:
            pub = self._pubs.get(robot_id)
            if pub is None:
                pub = declare_publisher(self.session, keys.fault_key(self.cluster, robot_id), FAULT)
                self._pubs[robot_id] = pub
                # a fresh publisher learns the robot's subscriber from the router first
                deadline = time.monotonic() + wait_match_s
                while not _matching(pub) and time.monotonic() < deadline:
                    time.sleep(0.01)
            self._seq = max(self._seq + 1, wall_clock_seq())
            pub.put(fault_message(robot_id, spec, self._seq, time.monotonic()))
        except zenoh.ZError as exc:
            raise LinkError(
                "publishing the fault of %s: %s" % (robot_id, zenoh_error_text(exc))
            ) from exc
        return self._seq

    def close(self):
        try:
            self.session.close()
        except Exception as exc:  # noqa: BLE001 - closing must never raise
            log.debug("closing the fault tool's session: %s", exc)


def apply_and_confirm(net, robot_id, spec, stop, timeout_s=CONFIRM_TIMEOUT_S, clock=time.monotonic):
    """Publish ``spec`` to ``robot_id`` and wait until its info reports it *from this
    request*: its ``fault`` is ``spec`` and its ``fault_seq`` one of the frames published
    here (a robot that refused the frame, e.g. one the ACL denied while an identical fault
    was in force, is not confirmed by the old fault; an agent too old to report
    ``fault_seq``, -1, is confirmed by the spec alone).

    Returns ``(confirmed, elapsed_s, last_reported)``: ``last_reported`` is the fault map
    of the last info reply (None if the robot never answered).  The fault is published
    again if it is not confirmed ``REPUBLISH_AFTER_S`` after a publish (a first frame can
    be lost while a fresh session learns its routes).
    """
    t0 = clock()
    last = None
    published_s = None
    sent = set()  # the seqs of our frames
    while True:
        now = clock()
        if published_s is None or now - published_s >= REPUBLISH_AFTER_S:
            sent.add(net.publish(robot_id, spec))
            published_s = clock()
        info = net.infos([robot_id]).get(robot_id)
        if info is not None:
            last = info.fault
            fault_seq = net.fault_seqs.get(robot_id, -1)
            if same_faults(info.fault, spec) and (fault_seq in sent or fault_seq == -1):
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
        add_sub_net_options(q, "fault", "fault")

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
    target = tool_target(args)
    cluster = target.cluster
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
    net = _Net(target.router, cluster, target.zenoh_extra)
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
