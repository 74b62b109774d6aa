"""End-of-run summary and figures from a coordinator ``status`` history."""

import math
import os
import re

import numpy as np

#: the names of the cluster variables that are angles (every other one is a length, m):
#: the heading ``Q_c``, the three-robot cluster's corner angle ``beta_c``, each robot's
#: heading ``q1``, ``q2``, ... and names that start with ``theta`` or ``phi`` (other
#: conventions, docs/protocol.md)
ANGLE_NAME = re.compile(r"(Q|theta|phi|beta)|q\d+$")
#: the variables the formation's convergence is not judged on: the centre, which trails a
#: moving path by design
CENTRE = ("x_c", "y_c")
#: convergence thresholds of the demo (issue 2), on every other variable (the formation's
#: heading and shape): |error| below 1 cm for a length, 0.05 rad for an angle
CONVERGED_M = 0.01
CONVERGED_RAD = 0.05


def unit_of(name):
    """The unit of cluster variable ``name`` (str): ``"rad"`` for an angle
    (:data:`ANGLE_NAME`), ``"m"`` for every other variable (the centre, and the shape's
    lengths: ``d_c``, ``p_c``, ``q_c``, ``u2``, ``w2``, ...)."""
    return "rad" if ANGLE_NAME.match(name) else "m"


def converged_rule(names):
    """``{name: threshold}`` (m or rad) of the variables ``names`` convergence is judged on,
    and the rule as text, e.g. ``"|e_Q_c| < 0.05 rad, |e_d_c| < 1 cm"``."""
    rule = {n: CONVERGED_RAD if unit_of(n) == "rad" else CONVERGED_M for n in names}
    rule = {n: v for n, v in rule.items() if n not in CENTRE}
    text = ", ".join(
        "|e_%s| < %s" % (n, "%g rad" % v if unit_of(n) == "rad" else "%g cm" % (100 * v))
        for n, v in rule.items()
    )
    return rule, text


def running_samples(history):
    """Return ``(t_s, statuses)`` of the samples taken while the cluster was running.

    ``history`` is a list of ``(local_time_s, Status)``; ``t_s`` starts at 0 at the
    first running sample.
    """
    rows = [(t, m) for t, m in history if m.mode == "running"]
    if not rows:
        return np.zeros(0), []
    t0 = rows[0][0]
    return np.array([t - t0 for t, _ in rows]), [m for _, m in rows]


def summarize(history):
    """Return ``{"text": str, "json": dict}`` with the final cluster errors."""
    t, msgs = running_samples(history)
    if not msgs:
        text = "the cluster never ran (no status in mode 'running' was received)"
        return {"text": text, "json": {"ran": False}}
    names = list(msgs[-1].names)
    # the formation's newest cluster only (a formation that re-formed or took robots in
    # changed its variables: docs/formations.md)
    same = [i for i, m in enumerate(msgs) if list(m.names) == names]
    ran_s = float(t[-1])
    t = t[same]
    err = np.array([msgs[i].error for i in same])
    tail = err[t >= t[-1] * 0.9] if t[-1] > 0 else err[-1:]
    final = dict(zip(names, [float(v) for v in err[-1]]))
    mean_tail = dict(zip(names, [float(v) for v in np.mean(np.abs(tail), axis=0)]))
    rule, rule_text = converged_rule(names)
    converged = all(abs(final[k]) < v for k, v in rule.items())
    modes = {}
    for _, m in history:
        modes[m.mode] = modes.get(m.mode, 0) + 1
    watchdog = sum(1 for m in msgs for e in m.robots.values() if "watchdog" in e.get("flags", ()))
    lines = [
        "cluster ran for %.1f s (%d status samples while running)" % (ran_s, len(msgs)),
        "final cluster errors (reference - measured):",
    ]
    for n in names:
        lines.append(
            "  e_%-4s = %+9.4f %-3s  (mean |e| over the last 10 %%: %.4f)"
            % (n, final[n], unit_of(n), mean_tail[n])
        )
    lines.append("formation converged (%s): %s" % (rule_text, "yes" if converged else "NO"))
    return {
        "text": "\n".join(lines),
        "json": {
            "ran": True,
            "duration_s": ran_s,
            "final_error": final,
            "mean_abs_error_last_10pct": mean_tail,
            "converged": converged,
            "status_samples": len(msgs),
            "modes": modes,
            "watchdog_samples_while_running": watchdog,
        },
    }


def _reference_robot_positions(ref):
    """Robot positions of the two-robot cluster for reference ``[x_c, y_c, Q_c, d_c]``."""
    x, y, q, d = ref
    phi = q - math.pi / 2
    return (x + d * math.cos(phi), y + d * math.sin(phi)), (
        x - d * math.cos(phi),
        y - d * math.sin(phi),
    )


def figures(history, world=None, radii_m=None):
    """The figures of a live run, ``{"paths": Figure, "errors": Figure}`` (empty before the
    cluster ran); see :func:`write_figures`.

    ``history`` the ``(time, Status)`` pairs of the run; ``world`` the obstacles and arena
    drawn on the paths (a :class:`coordinator.world.World`, None: none); ``radii_m`` the
    robots' body radii by id (default: the EV3's 0.10 m), drawn at their last pose.  The
    error panels are shaded where the status says the safety filter acted on a robot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coordinator.safety import DEFAULT_BODY_RADIUS_M
    from sim.plots import active_intervals, draw_bodies, draw_world, shade_intervals

    t, msgs = running_samples(history)
    out = {}
    if not msgs:
        return out
    names = list(msgs[-1].names)
    robot_ids = sorted(msgs[-1].robots)

    fig, ax = plt.subplots(figsize=(6, 7))
    ref = np.array([m.reference for m in msgs])
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label="reference centre")
    if len(robot_ids) == 2 and ref.shape[1] >= 4:
        pts = [_reference_robot_positions(r) for r in ref]
        for k, _rid in enumerate(robot_ids):  # above the paths, which would hide them
            ax.plot(
                [p[k][0] for p in pts],
                [p[k][1] for p in pts],
                ":",
                lw=1.4,
                color="k",
                zorder=4,
                gid="reference",
                label="reference positions" if k == 0 else None,
            )
    for k, rid in enumerate(robot_ids):
        pose = np.array([m.robots[rid]["pose"] for m in msgs if "pose" in m.robots[rid]])
        if len(pose):
            ax.plot(pose[:, 0], pose[:, 1], "-", color="C%d" % k, lw=2, label=rid)
            ax.plot(pose[0, 0], pose[0, 1], "o", color="C%d" % k)
    cl = np.array([m.cluster for m in msgs])
    ax.plot(cl[:, 0], cl[:, 1], "-", color="0.4", lw=1, label="cluster centre")
    draw_world(ax, world)
    last = msgs[-1].robots
    radii = radii_m or {}
    shown = [rid for rid in robot_ids if "pose" in last[rid]]
    draw_bodies(
        ax,
        [last[rid].get("truth") or last[rid]["pose"] for rid in shown],
        [radii.get(rid, DEFAULT_BODY_RADIUS_M) for rid in shown],
        ["C%d" % robot_ids.index(rid) for rid in shown],
        final=True,
    )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("robot paths (odometry) and reference")
    fig.tight_layout()
    out["paths"] = fig

    err = np.array([m.error for m in msgs])
    acting = [any(bool(e.get("safety")) for e in m.robots.values()) for m in msgs]
    safety = active_intervals(t, acting)
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 1.8 * len(names) + 1), sharex=True)
    for i, n in enumerate(names):
        shade_intervals(axes[i], safety)
        axes[i].plot(t, err[:, i], lw=1.5)
        axes[i].axhline(0.0, color="k", lw=0.5)
        axes[i].set_ylabel("e_%s [%s]" % (n, unit_of(n)))
        axes[i].grid(True, alpha=0.3)
    axes[-1].set_xlabel("time since the cluster started [s]")
    axes[0].set_title(
        "cluster errors (reference - measured)"
        + ("; shaded: the safety filter acted" if safety else "")
    )
    fig.tight_layout()
    out["errors"] = fig
    return out


def write_figures(history, out_dir, world=None, radii_m=None):
    """Write ``paths.png`` (paths, reference, the obstacles and arena of ``world``, the
    bodies at their last pose, radii ``radii_m`` by robot id) and ``errors.png`` (shaded
    where the safety filter acted) into ``out_dir``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, fig in figures(history, world, radii_m).items():
        path = os.path.join(out_dir, name + ".png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
