"""``cluster plot FILE.mcap -o DIR``: figures of a recording (``cluster record`` of a live
cluster, or ``cluster sim run --record``); without ``-o`` into ``FILE-plot/``
(:func:`default_out_dir`).

Figures (PNG, matplotlib Agg), written by :func:`write_figures`:

* ``paths.png`` - each robot's odometry path (``state`` pose, dashed) and true path
  (``truth`` pose, solid, when recorded), the reference cluster centre (status
  ``reference`` ``x_c``/``y_c``, black dashed) and the actual centre (status ``cluster``);
  the robot bodies (discs of their body radius: the ``body_radius_m`` of their recorded
  ``info``, else 0.10 m) at four instants (faint) and at the end, on their true poses
  (odometry when no truth was recorded), and, given a world file (``--world FILE``), its
  obstacles (grey) and the arena's edge (black rectangle);
* ``cluster.png`` - every cluster variable (status ``cluster``) against its reference;
* ``errors.png`` - the tracking errors (status ``error``) the coordinator computed;
* ``commands.png`` - the commanded ``v`` and ``w`` per robot (``cmd`` twist);
* ``links.png`` - per robot: state age (status ``robots[<id>].age_s``), state rate and
  loss, computed from the ``seq`` gaps of the recorded ``state`` messages (always
  available; :func:`seq_stats`) and, when the coordinator reports them, its own
  ``rate_hz``/``loss`` (dashed), and the cumulative number of lost states.

On every time axis, fault windows are shaded grey (recorded ``fault`` messages: a
non-empty spec opens a window on that robot, ``{}`` or the next fault message closes it,
``for_s`` ends it after that many seconds; :func:`fault_windows`) and absence windows red
(liveliness ``alive`` events: from a disappearance to the next appearance;
:func:`absence_windows`) and purple the intervals in which the coordinator's safety filter
changed some robot's command (status ``robots[<id>].safety``; :func:`safety_intervals`).
Time is in seconds from the first record of a Unix-time (live) recording, or the recorder
clock itself (simulated seconds) otherwise.

Status ``robots`` entries of older coordinators lack ``rate_hz``, ``loss``, ``lost``,
``present``, ``fault``, ``ok`` and ``safety``: missing keys are plotted as gaps (no
safety interval), never an error.
"""

import logging
import math
import os

log = logging.getLogger(__name__)

#: seconds of the sliding window of the state rate and loss (as the coordinator's ``loss``)
LOSS_WINDOW_S = 2.0
#: seconds between two points of the state rate/loss curves
STATS_STEP_S = 0.1

_FIGURES = ("paths", "cluster", "errors", "commands", "links")
#: the default figures folder is the recording's name plus this (``out/line.mcap`` ->
#: ``out/line-plot``): not ``out/line``, where ``cluster sim run --plot out/line`` writes
#: figures of the same names
DEFAULT_OUT_SUFFIX = "-plot"


def add_parser(sub, formatter, common_net):
    """Add the ``plot`` subcommand to the argparse sub-parsers ``sub``; return it."""
    p = sub.add_parser(
        "plot",
        formatter_class=formatter,
        help="figures (PNG) of an MCAP recording (cluster record / cluster sim run --record)",
        description="Read FILE.mcap and write paths.png (with the robot bodies, and the "
        "obstacles and arena of --world), cluster.png, errors.png, "
        "commands.png and links.png (state age, rate and loss per robot) into "
        "DIR; fault windows are shaded grey, robot absences red and the intervals "
        "where the safety filter acted purple.  Prints each figure's path.",
    )
    p.add_argument("file", metavar="FILE.mcap", help="recording to plot")
    p.add_argument(
        "-o",
        "--out",
        metavar="DIR",
        default=None,
        help="folder for the figures, created if missing; figures already in it are "
        "replaced (default: FILE without its .mcap suffix plus %s, e.g. out/line.mcap -> "
        "out/line%s/, next to `sim run --plot out/line`'s, never over them)"
        % (DEFAULT_OUT_SUFFIX, DEFAULT_OUT_SUFFIX),
    )
    p.add_argument(
        "--world",
        metavar="FILE",
        default=None,
        help="world file (TOML: [[obstacles]], [arena]) whose obstacles and arena the "
        "paths figure draws (a recording does not hold them; default: none)",
    )
    # no --router/--cluster (``common_net``, which the other tools take): a file needs no
    # network
    return p


def is_angle(name):
    """True if the cluster variable ``name`` is an angle (rad), False if a length (m):
    :func:`clusterspace.report.unit_of`, the one rule of every figure and summary."""
    from clusterspace.report import unit_of

    return unit_of(name) == "rad"


# ---------------------------------------------------------------------- pure extraction


def seq_stats(t_s, seq, window_s=LOSS_WINDOW_S, step_s=STATS_STEP_S):
    """Rate and loss of one robot's state stream from the ``seq`` of its messages.

    ``t_s`` (s) and ``seq`` are the arrival times and ``seq`` fields of its ``state``
    messages in arrival order.  A ``seq`` more than one above the previous one counts
    the states in between as lost (charged to the arrival that reveals the gap); a
    ``seq`` not above the previous one (duplicate, reordered, agent restart) loses
    nothing.  Returns a dict of equal-length lists on a grid every ``step_s`` from the
    first to the last arrival: ``t_s`` (s), ``rate_hz`` (states received in the last
    ``window_s``, per second), ``loss`` (fraction 0..1 of the states sent in that window
    that were lost; 1 when none arrived) and ``lost`` (cumulative count); plus ``total_lost``
    and ``received`` (ints).  Empty lists when there are fewer than two messages.
    """
    import numpy as np

    t = np.asarray(t_s, dtype=float)
    s = np.asarray(seq, dtype=np.int64)
    out = {
        "t_s": [],
        "rate_hz": [],
        "loss": [],
        "lost": [],
        "total_lost": 0,
        "received": int(len(t)),
    }
    if len(t) < 2:
        return out
    gaps = np.zeros(len(s), dtype=np.int64)
    d = np.diff(s)
    gaps[1:] = np.where(d > 1, d - 1, 0)
    lost_cum = np.cumsum(gaps)
    grid = np.arange(t[0] + step_s, t[-1] + step_s / 2, step_s)
    if len(grid) == 0:
        grid = np.array([t[-1]])
    hi = np.searchsorted(t, grid, side="right")  # messages with t <= g
    lo = np.searchsorted(t, grid - window_s, side="right")  # messages with t <= g - window
    received = hi - lo
    lost_hi = np.where(hi > 0, lost_cum[np.maximum(hi - 1, 0)], 0)
    lost_lo = np.where(lo > 0, lost_cum[np.maximum(lo - 1, 0)], 0)
    lost_w = lost_hi - lost_lo
    span = np.minimum(window_s, grid - t[0])
    sent = received + lost_w
    loss = np.where(sent > 0, lost_w / np.maximum(sent, 1), 1.0)
    loss = np.where(received == 0, 1.0, loss)
    # a window that reaches back to the first arrival spans one period fewer than arrivals
    rate = np.where(grid - t[0] < window_s, np.maximum(received - 1, 0) / span, received / span)
    out.update(
        t_s=grid.tolist(),
        rate_hz=rate.tolist(),
        loss=loss.tolist(),
        lost=lost_hi.tolist(),
        total_lost=int(lost_cum[-1]),
    )
    return out


def fault_windows(faults, end_s):
    """Fault windows of one robot from its recorded ``fault`` messages.

    ``faults``: ``(t_s, spec)`` pairs in time order (``spec`` the message's dict).  A
    non-empty spec opens a window at ``t_s``, ending at ``t_s + for_s`` when it has a
    positive number ``for_s``; the next fault message (``{}`` clears) closes an open
    window; a window still open ends at ``end_s``.  Returns ``(start_s, end_s, spec)``
    triples with ``start_s < end_s`` (a ``for_s`` window is cut at ``end_s``).
    """
    out = []
    current = None  # (start, planned end or None, spec)
    for t, spec in faults:
        if current is not None:
            start, planned, cur_spec = current
            stop = t if planned is None else min(planned, t)
            out.append((start, stop, cur_spec))
            current = None
        if isinstance(spec, dict) and spec:
            for_s = spec.get("for_s")
            timed = (
                isinstance(for_s, (int, float))
                and not isinstance(for_s, bool)
                and math.isfinite(for_s)
                and for_s > 0
            )
            current = (t, t + for_s if timed else None, spec)
    if current is not None:
        start, planned, cur_spec = current
        out.append((start, end_s if planned is None else planned, cur_spec))
    return [(a, min(b, end_s), sp) for a, b, sp in out if min(b, end_s) > a]


def absence_windows(events, end_s):
    """Absence windows from liveliness events.

    ``events``: ``(t_s, who, alive)`` in time order (``who`` a robot id, or
    ``"coordinator"``; ``alive`` bool).  A disappearance opens a window of ``who`` that
    the next appearance of ``who`` closes (or ``end_s``).  Returns ``(who, start_s,
    end_s)`` triples, in order of their start.
    """
    open_since = {}
    out = []
    for t, who, alive in events:
        if not alive:
            open_since.setdefault(who, t)
        elif who in open_since:
            out.append((who, open_since.pop(who), t))
    for who, t in open_since.items():
        if end_s > t:
            out.append((who, t, end_s))
    return sorted(out, key=lambda w: w[1])


def safety_intervals(t_s, entries):
    """The intervals ``(start_s, end_s)`` in which the safety filter acted, from statuses.

    ``t_s``: the status times (s); ``entries``: per robot a map with a list ``safety`` of
    one value per status (1.0 acting, 0.0 not, NaN unknown; a big cluster's summary
    entry counts the robots, > 0 acting).  A status's value holds until the next status
    (the last one's: one median status period).  :func:`sim.plots.active_intervals`."""
    from sim.plots import active_intervals

    acting = [False] * len(t_s)
    for entry in entries:
        for k, value in enumerate(entry.get("safety", [])[: len(t_s)]):
            if value > 0.0:  # (NaN is not)
                acting[k] = True
    return active_intervals(t_s, acting)


class RecordingData:
    """What :func:`extract` pulls out of a recording's records (times relative, s).

    Attributes: ``robots`` (sorted ids), ``state``/``truth`` (id -> lists ``t_s``,
    ``x_m``, ``y_m``, ``theta_rad``, ``seq``), ``cmd`` (id -> lists ``t_s``, ``v_mps``,
    ``w_radps``), ``status`` (lists ``t_s``, ``mode``, ``cluster``, ``reference``,
    ``error`` (NaN rows where the coordinator sent all-zero placeholders outside
    ``running``), ``names``, and ``robots``: id -> key -> list, NaN where missing),
    ``faults`` (id -> windows of :func:`fault_windows`), ``absences``
    (:func:`absence_windows`), ``safety`` (:func:`safety_intervals`), ``info`` (id -> last
    info record), ``end_s``, ``t0_s`` (the time subtracted) and ``counts`` (kind ->
    records).
    """

    def __init__(self):
        self.robots = []
        self.state = {}
        self.truth = {}
        self.cmd = {}
        self.status = {
            "t_s": [],
            "mode": [],
            "cluster": [],
            "reference": [],
            "error": [],
            "names": [],
            "robots": {},
        }
        self.faults = {}
        self.absences = []
        self.safety = []
        self.info = {}
        self.end_s = 0.0
        self.t0_s = 0.0
        self.counts = {}


#: status robot entry keys plotted (numbers; bools as 0/1)
STATUS_ROBOT_KEYS = (
    "age_s",
    "rate_hz",
    "loss",
    "lost",
    "present",
    "ok",
    "states",
    "rejected",
    "safety",
)


def _number(value):
    if isinstance(value, bool):
        return 1.0 if value else 0.0
    if isinstance(value, (int, float)) and math.isfinite(value):
        return float(value)
    return math.nan


def extract(records, clock="recorder"):
    """Pull the plotted series out of ``records`` (:class:`RecordedMessage` list in time
    order, as :func:`protocol.recording.read_recording` returns) into a
    :class:`RecordingData`.  ``clock`` is the recording's time base (metadata
    ``clock``): with ``"unix"`` times start at the first record, otherwise they are kept.
    Malformed records (missing or ill-typed fields) are skipped, never an error."""
    data = RecordingData()
    if not records:
        return data
    t0 = records[0].t_s if clock == "unix" else 0.0
    data.t0_s = t0
    data.end_s = max(r.t_s for r in records) - t0
    fault_msgs = {}
    alive_events = []
    robots = set()
    status_robot_rows = []
    for rec in records:
        t = rec.t_s - t0
        d = rec.data
        data.counts[rec.kind] = data.counts.get(rec.kind, 0) + 1
        channel = rec.topic.rsplit("/", 1)[-1]
        try:
            if rec.kind == "state" and rec.robot_id is not None:
                target = data.truth if channel == "truth" else data.state
                series = target.setdefault(
                    rec.robot_id, {"t_s": [], "x_m": [], "y_m": [], "theta_rad": [], "seq": []}
                )
                x, y, theta = (float(v) for v in d["pose"][:3])
                seq = int(d["seq"])
                series["t_s"].append(t)
                series["x_m"].append(x)
                series["y_m"].append(y)
                series["theta_rad"].append(theta)
                series["seq"].append(seq)
                robots.add(rec.robot_id)
            elif rec.kind == "cmd" and rec.robot_id is not None:
                v, w = float(d["twist"][0]), float(d["twist"][1])
                series = data.cmd.setdefault(rec.robot_id, {"t_s": [], "v_mps": [], "w_radps": []})
                series["t_s"].append(t)
                series["v_mps"].append(v)
                series["w_radps"].append(w)
                robots.add(rec.robot_id)
            elif rec.kind == "status":
                names = [str(n) for n in d["names"]]
                rows = [[float(v) for v in d[k]] for k in ("cluster", "reference", "error")]
                st = data.status
                if names != st["names"] and st["t_s"]:
                    log.warning("status names changed at %.3f s; later ones skipped", t)
                    continue
                mode = str(d.get("mode", ""))
                if mode != "running" and all(v == 0.0 for row in rows for v in row):
                    # not computed (waiting, stopped, degraded without hold): placeholders
                    rows = [[math.nan] * len(names) for _ in rows]
                st["names"] = names
                st["t_s"].append(t)
                st["mode"].append(mode)
                for key, row in zip(("cluster", "reference", "error"), rows):
                    st[key].append((row + [math.nan] * len(names))[: len(names)])
                entries = d.get("robots") if isinstance(d.get("robots"), dict) else {}
                status_robot_rows.append(entries)
                robots.update(rid for rid in entries if isinstance(rid, str))
            elif rec.kind == "fault" and rec.robot_id is not None:
                fault_msgs.setdefault(rec.robot_id, []).append((t, d.get("spec")))
                robots.add(rec.robot_id)
            elif rec.kind == "info" and rec.robot_id is not None:
                data.info[rec.robot_id] = d
            elif rec.kind == "event" and d.get("name") == "alive":
                ev = d.get("data") or {}
                who = rec.robot_id if ev.get("role") == "robot" else ev.get("role")
                if isinstance(who, str) and isinstance(ev.get("alive"), bool):
                    alive_events.append((t, who, ev["alive"]))
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            log.debug("skipping a malformed %s record at %.3f s: %s", rec.kind, t, exc)
    data.robots = sorted(robots)
    per_robot = {rid: {k: [] for k in STATUS_ROBOT_KEYS} for rid in data.robots}
    for entries in status_robot_rows:
        for rid in data.robots:
            entry = entries.get(rid)
            entry = entry if isinstance(entry, dict) else {}
            for key in STATUS_ROBOT_KEYS:
                per_robot[rid][key].append(_number(entry.get(key)))
    data.status["robots"] = per_robot
    data.faults = {rid: fault_windows(msgs, data.end_s) for rid, msgs in fault_msgs.items()}
    data.absences = absence_windows(alive_events, data.end_s)
    data.safety = safety_intervals(data.status["t_s"], per_robot.values())
    return data


def load(path):
    """Read the recording ``path`` into a :class:`RecordingData`.

    Raises :class:`~protocol.errors.ConfigError` when the file is missing or cannot be
    read, :class:`~protocol.errors.DecodeError` when it is not a complete MCAP recording,
    and :class:`~protocol.errors.ClusterspaceError` when it holds nothing to plot (no
    state, cmd or status message).
    """
    from protocol.errors import ClusterspaceError, ConfigError
    from protocol.recording import read_metadata, read_recording

    try:
        metadata = read_metadata(path)
        records = read_recording(path)
    except FileNotFoundError as exc:
        raise ConfigError("%s: no such recording" % (path,)) from exc
    except IsADirectoryError as exc:
        raise ConfigError("%s: is a folder, not a recording" % (path,)) from exc
    except OSError as exc:
        raise ConfigError("%s: cannot read: %s" % (path, exc)) from exc
    data = extract(records, metadata.get("clock", "recorder"))
    if not any(data.counts.get(k) for k in ("state", "cmd", "status")):
        raise ClusterspaceError(
            "%s: no state, cmd or status message recorded (%d records): "
            "nothing to plot" % (path, len(records))
        )
    return data


# ------------------------------------------------------------------------------ figures


def _shade(ax, data):
    """Shade the fault windows (grey), absence windows (red) and safety intervals
    (purple) of ``data`` on ``ax``."""
    from sim.plots import shade_intervals

    for windows in data.faults.values():
        for start, end, _spec in windows:
            ax.axvspan(start, end, color="0.5", alpha=0.18, lw=0)
    for _who, start, end in data.absences:
        ax.axvspan(start, end, color="tab:red", alpha=0.15, lw=0)
    shade_intervals(ax, data.safety)


def _legend_note(data):
    """What the shading of a time-series figure means (for its title)."""
    return "grey: faults, red: absent%s" % (", purple: safety filter" if data.safety else "")


def _no_data(ax, what):
    ax.text(
        0.5,
        0.5,
        "no %s recorded" % what,
        transform=ax.transAxes,
        ha="center",
        va="center",
        color="0.4",
    )


def _color(data, rid):
    return "C%d" % (data.robots.index(rid) % 10)


def _time_label(data):
    return "time [s]" if data.t0_s == 0.0 else "time since the first record [s]"


def body_radii(data, radii_m=None):
    """The body radius (m) of each robot of ``data`` (id -> float): ``radii_m`` (a number
    for all, or id -> number) where it gives one, else the ``body_radius_m`` of the
    robot's recorded ``info``, else :data:`sim.plots.DEFAULT_BODY_RADIUS_M`."""
    from sim.plots import DEFAULT_BODY_RADIUS_M

    out = {}
    for rid in data.robots:
        given = radii_m.get(rid) if isinstance(radii_m, dict) else radii_m
        info = data.info.get(rid)
        reported = info.get("body_radius_m") if isinstance(info, dict) else None
        radius = DEFAULT_BODY_RADIUS_M
        for candidate in (given, reported):
            # (None, bools, NaN and numbers <= 0 are not radii)
            if not isinstance(candidate, bool) and _number(candidate) > 0.0:
                radius = float(candidate)
                break
        out[rid] = radius
    return out


def _body_poses(series, times):
    """``series``' poses ``(x, y, theta)`` at its samples nearest to each of ``times``."""
    import bisect

    t = series["t_s"]
    out = []
    for when in times:
        k = min(bisect.bisect_left(t, when), len(t) - 1)
        if k > 0 and when - t[k - 1] < t[k] - when:
            k -= 1
        out.append((series["x_m"][k], series["y_m"][k], series["theta_rad"][k]))
    return out


def _draw_bodies(ax, data, radii):
    """The bodies of every robot with a recorded pose (truth, else odometry) at
    :data:`sim.plots.BODY_INSTANTS` instants from its first to its last pose."""
    from sim.plots import BODY_INSTANTS, draw_bodies

    for rid in data.robots:
        series = data.truth.get(rid) or data.state.get(rid)
        if not series or not series["t_s"]:
            continue
        first, last = series["t_s"][0], series["t_s"][-1]
        count = BODY_INSTANTS if last > first else 1
        times = [first + (last - first) * i / max(1, count - 1) for i in range(count)]
        poses = _body_poses(series, times)
        color = _color(data, rid)
        for k, pose in enumerate(poses):
            draw_bodies(ax, [pose], [radii[rid]], [color], final=k == len(poses) - 1)


def _paths(plt, data, title, world=None, radii_m=None):
    from sim.plots import draw_world

    fig, ax = plt.subplots(figsize=(6.5, 7))
    draw_world(ax, world)
    st = data.status
    names = st["names"]
    if st["t_s"] and "x_c" in names and "y_c" in names:
        ix, iy = names.index("x_c"), names.index("y_c")
        ax.plot(
            [r[ix] for r in st["reference"]],
            [r[iy] for r in st["reference"]],
            "k--",
            lw=1,
            label="reference centre",
        )
        ax.plot(
            [r[ix] for r in st["cluster"]],
            [r[iy] for r in st["cluster"]],
            "k-",
            lw=0.8,
            alpha=0.7,
            label="centre (status)",
        )
    drawn = False
    for rid in data.robots:
        color = _color(data, rid)
        truth = data.truth.get(rid)
        if truth and truth["t_s"]:
            ax.plot(truth["x_m"], truth["y_m"], "-", color=color, lw=2, label=rid + " (truth)")
            drawn = True
        odo = data.state.get(rid)
        if odo and odo["t_s"]:
            ax.plot(odo["x_m"], odo["y_m"], "--", color=color, lw=1, label=rid + " (odometry)")
            ax.plot(odo["x_m"][0], odo["y_m"][0], "o", color=color)
            drawn = True
    _draw_bodies(ax, data, body_radii(data, radii_m))
    if not drawn and not st["t_s"]:
        _no_data(ax, "robot state")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if drawn or st["t_s"]:
        ax.legend(loc="best", fontsize=7)
    ax.set_title("%s: robot paths and bodies" % title)
    return fig


def _status_series(plt, data, title, name, keys, ylabel):
    from clusterspace.report import unit_of

    st = data.status
    names = st["names"]
    n = max(len(names), 1)
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 1.6 * n + 1), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for j in range(n):
        ax = axes[j]
        _shade(ax, data)
        if not names:
            _no_data(ax, "status")
            continue
        unit = unit_of(names[j])
        for key, style, label in keys:
            ax.plot(st["t_s"], [r[j] for r in st[key]], style, lw=1.2, label=label)
        if name == "errors":
            ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(ylabel % (names[j], unit))
        ax.grid(True, alpha=0.3)
    if names and len(keys) > 1:
        axes[0].legend(loc="best", fontsize=7)
    axes[-1].set_xlabel(_time_label(data))
    axes[0].set_title(title)
    return fig


def _commands(plt, data, title):
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True)
    for ax, key, label in zip(axes, ("v_mps", "w_radps"), ("v command [m/s]", "w command [rad/s]")):
        _shade(ax, data)
        for rid in data.robots:
            series = data.cmd.get(rid)
            if series:
                ax.plot(series["t_s"], series[key], lw=1, color=_color(data, rid), label=rid)
        if not data.cmd:
            _no_data(ax, "cmd")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    if data.cmd:
        axes[0].legend(loc="best", fontsize=7)
    axes[-1].set_xlabel(_time_label(data))
    axes[0].set_title("%s: commands sent\n(%s)" % (title, _legend_note(data)))
    return fig


def _links(plt, data, title):
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 9), sharex=True)
    st = data.status
    for ax in axes:
        _shade(ax, data)
        ax.grid(True, alpha=0.3)
    for rid in data.robots:
        color = _color(data, rid)
        entries = st["robots"].get(rid, {})
        if st["t_s"]:
            age_ms = [1000.0 * a for a in entries.get("age_s", [])]
            axes[0].plot(st["t_s"], age_ms, lw=1, color=color, label=rid)
        series = data.state.get(rid)
        if series:
            stats = seq_stats(series["t_s"], series["seq"])
            axes[1].plot(
                stats["t_s"], stats["rate_hz"], lw=1.2, color=color, label=rid + " (from seq)"
            )
            axes[2].plot(
                stats["t_s"],
                [100.0 * v for v in stats["loss"]],
                lw=1.2,
                color=color,
                label=rid + " (from seq)",
            )
            axes[3].plot(
                stats["t_s"], stats["lost"], lw=1.2, color=color, label=rid + " (from seq)"
            )
        for ax, key, scale in (
            (axes[1], "rate_hz", 1.0),
            (axes[2], "loss", 100.0),
            (axes[3], "lost", 1.0),
        ):
            values = entries.get(key, [])
            if st["t_s"] and any(not math.isnan(v) for v in values):
                ax.plot(
                    st["t_s"],
                    [scale * v for v in values],
                    "--",
                    lw=0.9,
                    color=color,
                    label=rid + " (coordinator)",
                )
    for ax, label in zip(
        axes, ("state age [ms]", "state rate [Hz]", "state loss [%]", "states lost")
    ):
        ax.set_ylabel(label)
        if ax.lines:
            ax.legend(loc="best", fontsize=7)
        else:
            _no_data(ax, "status" if ax is axes[0] else "state")
    axes[2].set_ylim(-5, 105)
    axes[-1].set_xlabel(_time_label(data))
    axes[0].set_title(
        "%s: state age, rate and loss over the last %.0f s\n(%s)"
        % (title, LOSS_WINDOW_S, _legend_note(data))
    )
    return fig


def figures(data, title="recording", world=None, radii_m=None):
    """The figures of ``data`` (a :class:`RecordingData`), not yet written: name (those of
    :data:`_FIGURES`, in that order) -> matplotlib Figure (close them when done).
    ``title`` prefixes each figure's title; ``world`` (a
    :class:`coordinator.world.World`, None: none) is drawn on the paths; ``radii_m`` (a
    number, or id -> number, m) overrides the body radii (:func:`body_radii`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    built = {}
    try:
        built["paths"] = _paths(plt, data, title, world, radii_m)
        built["cluster"] = _status_series(
            plt,
            data,
            "%s: cluster state (solid) and reference (dashed)" % title,
            "cluster",
            (("cluster", "-", "cluster"), ("reference", "k--", "reference")),
            "%s [%s]",
        )
        built["errors"] = _status_series(
            plt,
            data,
            "%s: errors, reference - cluster\n(%s)" % (title, _legend_note(data)),
            "errors",
            (("error", "-", "error"),),
            "e_%s [%s]",
        )
        built["commands"] = _commands(plt, data, title)
        built["links"] = _links(plt, data, title)
    except BaseException:
        for fig in built.values():
            plt.close(fig)
        raise
    return built


def write_figures(data, out_dir, title="recording", world=None, radii_m=None):
    """Write the :func:`figures` of ``data`` (a :class:`RecordingData`; ``title``,
    ``world`` and ``radii_m`` as there) into ``out_dir`` (created) as PNG; return their
    paths (str) in the order of :data:`_FIGURES`.  Raises ``OSError`` when ``out_dir``
    cannot be created or written."""
    os.makedirs(out_dir, exist_ok=True)
    built = figures(data, title, world, radii_m)  # (selects Agg)
    import matplotlib.pyplot as plt

    paths = []
    try:
        for name in _FIGURES:
            fig = built[name]
            path = os.path.join(out_dir, name + ".png")
            fig.tight_layout()
            fig.savefig(path, dpi=110)
            paths.append(path)
    finally:
        for fig in built.values():
            plt.close(fig)
    return paths


def default_out_dir(path):
    """The figures folder of recording ``path`` when ``-o`` is not given: the path without
    its ``.mcap`` suffix (if it has one) plus :data:`DEFAULT_OUT_SUFFIX`."""
    root, ext = os.path.splitext(path)
    return (root if ext.lower() == ".mcap" else path) + DEFAULT_OUT_SUFFIX


def run(args, stop):
    """Run ``cluster plot`` for the parsed ``args``: read the recording (and the world
    file of ``--world``), write the figures, print each path; return the exit code (0).
    Errors are ClusterspaceError (a bad world file: ConfigError naming the key)."""
    from protocol.errors import ConfigError

    path = args.file
    out_dir = args.out
    if out_dir is None:
        out_dir = default_out_dir(path)
    world = None
    world_file = getattr(args, "world", None)
    if world_file is not None:
        from coordinator.world import load_world_file

        world = load_world_file(world_file)
    data = load(path)
    title = os.path.splitext(os.path.basename(path))[0]
    try:
        written = write_figures(data, out_dir, title=title, world=world)
    except OSError as exc:
        raise ConfigError("cannot write figures into %s: %s" % (out_dir, exc)) from exc
    for figure in written:
        print("figure: %s" % figure)
    for rid in data.robots:
        series = data.state.get(rid)
        if series:
            stats = seq_stats(series["t_s"], series["seq"])
            sent = stats["received"] + stats["total_lost"]
            print(
                "states %s: %d received, %d lost (%.1f %%)"
                % (
                    rid,
                    stats["received"],
                    stats["total_lost"],
                    100.0 * stats["total_lost"] / sent if sent else 0.0,
                )
            )
    return 0
