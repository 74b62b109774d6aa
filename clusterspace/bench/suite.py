"""``cluster bench``: every speed figure of BENCHMARKS.md from one command.

:func:`run_suite` measures (IR-SIM last, see :data:`PARTS`; each part is a function of its own):

* ``machine`` - CPU model, cores, Python, numpy, eclipse-zenoh, osqp (and ir-sim) versions;
* ``controller_step_us`` - p50/p99 of one controller ``step`` for every controller kind on
  the ``two`` and ``three`` clusters, and the MPC at horizon 1, 10 and 20
  (:func:`clusterspace.bench.controllers.time_steps`: closed loop around ideal unicycles);
* ``loop_latency_ms`` - :func:`clusterspace.bench.latency.measure_loop_latency` (imported
  lazily: ``{"error": ...}`` when that module is missing or fails);
* ``sim_rtf`` - real-time factor of the lockstep simulator (:func:`sim.runner.run_scenario`,
  the full stack: 1 kHz plants, agent loops, coordinator, bus) for 2, 3, 10 and 100 robots
  (:func:`clusterspace.bench.simulators.experiment`);
* ``plant_rtf`` - the simulated robots alone, set up like the IR-SIM runs (fixed command,
  poses read every 25 ms; :func:`plant_rtf`): the like-for-like counterpart of ``irsim_rtf``;
* ``irsim_rtf`` - the same robot counts in IR-SIM (``pip install 'clusterspace[bench]'``;
  headless, diff-drive robots, 25 ms kinematic steps with a fixed command, states read back
  every step, no controller), or ``{"error": ...}`` when it is not installed or fails;
* ``coordinator_tick_ms`` - :meth:`coordinator.runtime.CoordinatorRuntime.step` on an
  in-process bus (decode n states, cluster maps, PD, encode and send n commands, status)
  for ``n`` clusters of 10, 100 and 1000 robots, with fresh valid State frames of every
  robot put on the bus before each (untimed) tick, and ``max_robots_at_40hz``: the largest
  n whose p99 tick stays under 25 ms (search over n);
* ``agent_tick_us`` - CPU time of one ``AgentRuntime.step`` (:func:`clusterspace.bench.agent.run`,
  ideal backend; the ev3dev backend on a fake sysfs tree as a sub-key);
* ``agent_rss_mb`` - resident memory of one real ``cluster agent --backend sim`` process
  connected to a zenoh router on a free loopback port, a few seconds after its start;
* ``safety_step_us`` - p50/p99 of one :meth:`coordinator.safety.SafetyFilter.step` for 2, 10
  and 100 robots pressing together in a crowded scene (:mod:`clusterspace.bench.safety`:
  closed loop around ideal unicycles, most constraints active);
* ``safety_anchor_step_us`` - the same for the Robotarium-style anchor (one dense cvxopt QP
  over all pairs, ``benchmarks/safety_anchor.py``) on the same steps' inputs, or
  ``{"error": ...}`` outside a source checkout or without cvxopt (the bench extra);
* ``reform_plan_us`` - p50/p99 of one :func:`coordinator.formation.plan_reform` (re-spacing,
  slot assignment, transition planning) after a random robot of a 3-, 10- or 100-robot
  formation is lost (:mod:`clusterspace.bench.formation`).

``quick=True`` shortens every part (fewer steps, shorter runs, a coarser search) so the
whole suite finishes in well under a minute on a 2-core machine; every key is still there.
"""

from __future__ import annotations

import contextlib
import gc
import importlib
import importlib.metadata
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from clusterspace.bench import controllers as bench_controllers
from clusterspace.bench.common import SPACING_M, free_port
from clusterspace.bench.common import machine as common_machine

#: robot counts of the simulator comparison
SIM_COUNTS = (2, 3, 10, 100)
#: cluster sizes whose coordinator tick is reported
TICK_COUNTS = (10, 100, 1000)
#: controller kinds (the MPC in its default mode) and the MPC horizons timed on their own
CONTROLLER_CASES = tuple(
    [
        ("mpc", {"kind": "mpc"}) if name == "mpc_gains_n1" else (name, spec)
        for name, spec in bench_controllers.CASES
    ]
)
PERIOD_S = 0.025
TICK_BUDGET_MS = 25.0

Progress = Callable[[str], None]


def _quiet(_text: str) -> None:
    pass


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _pcts(values, scale: float, digits: int = 1) -> dict:
    """``{"p50", "p99"}`` of ``values`` times ``scale``."""
    arr = np.asarray(values, dtype=float) * scale
    return {
        "p50": round(float(np.median(arr)), digits),
        "p99": round(float(np.percentile(arr, 99)), digits),
    }


def machine() -> dict:
    """This machine and the versions the figures depend on."""
    out = dict(common_machine())
    out.update(
        numpy=np.__version__,
        zenoh=_version("eclipse-zenoh"),
        osqp=_version("osqp"),
        msgpack=_version("msgpack"),
        irsim=_version("ir-sim"),
        quadprog=_version("quadprog"),
        daqp=_version("daqp"),
        cvxopt=_version("cvxopt"),
    )
    try:
        out["load_avg"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        pass
    return out


# -- controllers ------------------------------------------------------------------------
def controller_step_us(quick: bool, progress: Progress = _quiet) -> dict:
    """``{case: {"two": {"p50", "p99"}, "three": {...}}}`` in microseconds per step."""
    from clusterspace.bench.controllers import time_steps

    steps = 150 if quick else 600
    out: dict[str, Any] = {"steps": steps}
    for name, spec in CONTROLLER_CASES:
        progress("controller %s" % name)
        out[name] = {
            kind: _pcts(time_steps(spec, kind, steps)[20:], 1e6) for kind in ("two", "three")
        }
    return out


# -- loop latency (someone else's module) ---------------------------------------------------
def loop_latency_ms(quick: bool, progress: Progress = _quiet) -> dict:
    """:func:`clusterspace.bench.latency.measure_loop_latency`, or ``{"error": ...}``."""
    progress("loop latency")
    try:
        module = importlib.import_module("clusterspace.bench.latency")
    except ImportError as exc:
        return {"error": "clusterspace.bench.latency is not available: %s" % exc}
    try:
        return dict(module.measure_loop_latency(quick))
    except Exception as exc:  # a broken part must not lose the other figures
        return {"error": "measure_loop_latency failed: %s: %s" % (type(exc).__name__, exc)}


# -- simulators ---------------------------------------------------------------------------
def _sim_plan(quick: bool) -> dict:
    """Simulated seconds and repeats per robot count."""
    if quick:
        return {2: (5.0, 1), 3: (5.0, 1), 10: (5.0, 1), 100: (2.0, 1)}
    return {2: (30.0, 3), 3: (30.0, 3), 10: (30.0, 3), 100: (10.0, 1)}


def sim_rtf(quick: bool, progress: Progress = _quiet) -> dict:
    """Real-time factor of the lockstep simulator per robot count (median of the runs)."""
    from clusterspace.bench.simulators import experiment
    from sim.runner import run_scenario
    from sim.scenario import parse_scenario

    out: dict[str, Any] = {"physics_rate_hz": 1000.0, "control_period_s": PERIOD_S}
    for n, (duration_s, repeats) in _sim_plan(quick).items():
        progress("lockstep simulator, %d robots" % n)
        scenario = parse_scenario(experiment(n, duration_s))
        runs = [run_scenario(scenario).metrics["realtime_factor"] for _ in range(repeats)]
        out[str(n)] = {"rtf": statistics.median(runs), "runs": runs, "duration_s": duration_s}
    return out


def plant_rtf(quick: bool, progress: Progress = _quiet) -> dict:
    """Real-time factor of the simulated robots alone, set up as the IR-SIM runs are.

    The like-for-like counterpart of ``irsim_rtf``: the same robot counts and start poses
    (:func:`clusterspace.bench.simulators.experiment`), one :class:`sim.plant.RobotPlant`
    each (1 kHz physics, default EV3 parameters, closed-form spans where the model is
    linear), a fixed command (27 % duty: ~0.1 m/s, IR-SIM's fixed 0.1 m/s), every plant
    advanced and its pose read back every 25 ms; no agent, controller or bus.
    """
    from clusterspace.bench.simulators import experiment
    from sim.plant import RobotPlant

    out: dict[str, Any] = {"physics_rate_hz": 1000.0, "step_s": PERIOD_S, "duty_pct": 27.0}
    for n, (duration_s, repeats) in _sim_plan(quick).items():
        progress("plants alone, %d robots" % n)
        poses = [robot["pose"] for robot in experiment(n, duration_s)["robots"]]
        runs = []
        for _ in range(repeats):
            plants = [RobotPlant(pose=pose) for pose in poses]
            for plant in plants:
                plant.set_duty(27.0, 27.0)
            steps = int(round(duration_s / PERIOD_S))
            start = time.perf_counter()
            for k in range(1, steps + 1):
                t_s = k * PERIOD_S
                for plant in plants:
                    plant.advance_to(t_s)
                    plant.pose  # noqa: B018 (read back, as the IR-SIM runs do)
            runs.append(round(duration_s / (time.perf_counter() - start), 2))
        out[str(n)] = {"rtf": statistics.median(runs), "runs": runs, "duration_s": duration_s}
    return out


def _irsim_world(path: Path, n: int) -> None:
    """An IR-SIM world of ``n`` diff-drive robots at the lockstep benchmark's start poses."""
    half_pi = math.pi / 2
    if n == 3:
        poses = [[0.0, 0.3, half_pi], [-0.2, 0.0, half_pi], [0.2, -0.05, half_pi]]
    else:
        poses = [[-SPACING_M * i, 0.02 * (i % 2), half_pi] for i in range(n)]
    size = SPACING_M * n + 20.0
    states = ", ".join("[%r, %r, %r]" % tuple(p) for p in poses)
    path.write_text(
        "world:\n"
        "  height: %r\n  width: %r\n  offset: [%r, -10.0]\n"
        "  step_time: %r\n  sample_time: %r\n"
        "  collision_mode: 'unobstructed'\n  control_mode: 'auto'\n"
        "robot:\n"
        "  - number: %d\n"
        "    distribution: {name: 'manual'}\n"
        "    kinematics: {name: 'diff'}\n"
        "    shape: {name: 'circle', radius: 0.07}\n"
        "    vel_max: [1.0, 10.0]\n"
        "    state: [%s]\n" % (size, size, -(SPACING_M * n + 10.0), PERIOD_S, PERIOD_S, n, states)
    )


def irsim_rtf(quick: bool, progress: Progress = _quiet) -> dict:
    """IR-SIM's real-time factor for the same robot counts, or ``{"error": ...}``."""
    try:
        os.environ.setdefault("MPLBACKEND", "Agg")
        with contextlib.redirect_stdout(sys.stderr):  # it prints its backend choice
            import irsim
    except Exception as exc:
        return {
            "error": "IR-SIM is not installed (pip install 'clusterspace[bench]', "
            "PyPI ir-sim): %s: %s" % (type(exc).__name__, exc)
        }
    out: dict[str, Any] = {
        "version": getattr(irsim, "__version__", None),
        "step_s": PERIOD_S,
        "headless": True,
    }
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for n, (duration_s, repeats) in _sim_plan(quick).items():
                progress("IR-SIM, %d robots" % n)
                world = Path(tmp) / ("bench-%d.yaml" % n)
                _irsim_world(world, n)
                runs = [_irsim_run(irsim, world, n, duration_s) for _ in range(repeats)]
                out[str(n)] = {
                    "rtf": statistics.median(runs),
                    "runs": runs,
                    "duration_s": duration_s,
                }
    except Exception as exc:
        out["error"] = "IR-SIM failed: %s: %s" % (type(exc).__name__, exc)
    return out


def _irsim_run(irsim, world: Path, n: int, duration_s: float) -> float:
    steps = int(round(duration_s / PERIOD_S))
    with contextlib.redirect_stdout(sys.stderr):  # keep --json's stdout clean
        env = irsim.make(str(world), headless=True, log_level="ERROR")
        try:
            if env.robot_number != n:
                raise RuntimeError("world has %d robots, wanted %d" % (env.robot_number, n))
            actions = [np.array([[0.1], [0.0]]) for _ in range(n)]
            ids = list(range(n))
            start = time.perf_counter()
            for _ in range(steps):
                env.step(actions, action_id=ids)
                for robot in env.robot_list:  # what a controller would read
                    robot.state  # noqa: B018
            wall_s = time.perf_counter() - start
        finally:
            with contextlib.suppress(Exception):
                env.end(0)
    return round(duration_s / wall_s, 2)


# -- coordinator tick ----------------------------------------------------------------------
class _TickRig:
    """A coordinator of an ``n`` cluster on an in-process bus with ``n`` fake agents that put
    a fresh State frame of every robot on the bus before each tick."""

    def __init__(self, n: int):
        from coordinator.cluster import make_cluster_for
        from coordinator.config import COORDINATOR_SCHEMA
        from coordinator.controllers import make_controller
        from coordinator.reference import make_reference
        from coordinator.runtime import CoordinatorRuntime
        from protocol import codec, ev3
        from protocol.inproc import InProcBus
        from protocol.messages import Info, State

        self.codec, self.State = codec, State
        ids = ["r%d" % (i + 1) for i in range(n)]
        self.poses = [(-SPACING_M * i, 0.02 * (i % 2), math.pi / 2) for i in range(n)]
        cluster = make_cluster_for("n", n)
        c0 = cluster.forward(np.array(self.poses, dtype=float).reshape(-1))[: cluster.n_pose]
        reference = make_reference(
            {
                "kind": "line",
                "origin_m": [float(c0[0]), float(c0[1])],
                "velocity_mps": [0.0, 0.1],
                "heading_rad": float(c0[2]),
                "shape": [float(v) for v in c0[3:]],
            },
            cluster.n_pose,
        )
        config = COORDINATOR_SCHEMA.update(
            COORDINATOR_SCHEMA.defaults(), {"robots": ids, "kind": "n", "controller": "pd"}
        )
        bus = InProcBus()
        self.agents = [bus.agent_link(rid) for rid in ids]
        for rid, link in zip(ids, self.agents):
            link.set_info(
                codec.encode(
                    Info(
                        id=rid,
                        seq=1,
                        t=0.0,
                        backend="ideal",
                        version="bench",
                        wheel_radius_m=ev3.WHEEL_RADIUS_M,
                        wheel_separation_m=ev3.WHEEL_SEPARATION_M,
                        max_wheel_speed_radps=ev3.MAX_WHEEL_SPEED_RADPS,
                        fault={},
                    )
                )
            )
        self.ids = ids
        self.runtime = CoordinatorRuntime(
            config,
            cluster,
            make_controller({"kind": "pd"}, cluster),
            reference,
            bus.coordinator_link(),
        )
        self.seq = 0

    def fill(self, now_s: float) -> None:
        """Every robot's newest state (valid, seq advancing), as its agent would send it."""
        self.seq += 1
        encode, state = self.codec.encode, self.State
        for rid, link, (x, y, q) in zip(self.ids, self.agents, self.poses):
            link.send(
                "state",
                encode(
                    state(
                        id=rid,
                        seq=self.seq,
                        t=now_s,
                        pose=[x, y + 0.1 * now_s, q],
                        twist=[0.1, 0.0],
                        wheel_speeds=[3.5, 3.5],
                        cmd_seq=-1,
                        flags=[],
                    )
                ),
                now_s,
            )

    def drain(self, now_s: float) -> None:
        for link in self.agents:
            link.receive(now_s)

    def tick_times_ms(self, ticks: int, warmup: int = 5) -> list[float]:
        times = []
        for k in range(ticks + warmup):
            now_s = k * PERIOD_S
            self.fill(now_s)
            start = time.perf_counter()
            self.runtime.step(now_s)
            elapsed = time.perf_counter() - start
            self.drain(now_s)
            if k >= warmup:
                times.append(elapsed * 1e3)
        return times


def tick_ms(n: int, ticks: int) -> dict:
    """p50/p99 (ms) of the coordinator's tick with ``n`` robots, its mode and counters, and
    the full (generation 2) garbage collections seen meanwhile (count, longest ms).

    As in the coordinator service (:func:`clusterspace.services.settle_heap`), the heap
    is collected and frozen once the runtime is built, so a full collection walks what
    the ticks allocate, not what start-up (here: every earlier part of the suite) left;
    it is unfrozen afterwards."""
    from clusterspace.services import settle_heap

    rig = _TickRig(n)
    settle_heap()
    pauses: list[float] = []

    def watch_gc(phase, info):
        if info.get("generation") == 2:
            if phase == "start":
                pauses.append(time.perf_counter())
            elif pauses:
                pauses[-1] = (time.perf_counter() - pauses[-1]) * 1e3

    gc.callbacks.append(watch_gc)
    try:
        times = rig.tick_times_ms(ticks)
    finally:
        gc.callbacks.remove(watch_gc)
        gc.unfreeze()
    out = _pcts(times, 1.0, 3)
    out.update(
        ticks=ticks,
        mode=rig.runtime.mode,
        rejected=dict(rig.runtime.rejected),
        status_frames=rig.runtime.link.bus.status_frames,
        gc_full=len(pauses),
        gc_full_max_ms=round(max(pauses), 1) if pauses else 0.0,
    )
    return out


def coordinator_tick_ms(quick: bool, progress: Progress = _quiet) -> dict:
    """Tick p50/p99 for 10, 100 and 1000 robots and the largest n with p99 < 25 ms."""
    ticks = 60 if quick else 400
    out: dict[str, Any] = {"budget_ms": TICK_BUDGET_MS}
    for n in TICK_COUNTS:
        progress("coordinator tick, %d robots" % n)
        out[str(n)] = tick_ms(n, ticks)
    out["max_robots_at_40hz"], out["search"] = _search_max_robots(
        {n: out[str(n)]["p99"] for n in TICK_COUNTS}, quick, progress
    )
    return out


def _search_max_robots(known: dict, quick: bool, progress: Progress) -> tuple[int, list]:
    """Largest n whose p99 tick is under the budget: gallop past the known sizes, then
    bisect to ~5 % (quick: ~15 %)."""
    ticks = 40 if quick else 150
    tolerance = 0.15 if quick else 0.05
    probes = []

    def passes(n: int) -> bool:
        if n in known:
            return known[n] < TICK_BUDGET_MS
        progress("coordinator tick search, %d robots" % n)
        p99 = tick_ms(n, ticks)["p99"]
        known[n] = p99
        probes.append({"n": n, "p99": p99})
        return p99 < TICK_BUDGET_MS

    good = max((n for n, p in known.items() if p < TICK_BUDGET_MS), default=2)
    bad = min((n for n, p in known.items() if p >= TICK_BUDGET_MS and n > good), default=None)
    while bad is None:  # gallop upwards
        n = good * 2
        if n > 64000:
            return good, probes
        if passes(n):
            good = n
        else:
            bad = n
    while bad - good > max(1, int(tolerance * good)):
        mid = (good + bad) // 2
        if passes(mid):
            good = mid
        else:
            bad = mid
    return good, probes


# -- agent --------------------------------------------------------------------------------
def agent_tick_us(quick: bool, progress: Progress = _quiet) -> dict:
    """CPU time of one agent tick (bench_agent's method), microseconds."""
    from agents.backends.ev3dev import Ev3devBackend
    from agents.backends.ideal import IdealBackend
    from clusterspace.bench.agent import fake_tree, run
    from protocol import ev3

    ticks = 5000 if quick else 20000
    progress("agent tick")
    out = _pcts(run(IdealBackend(ev3.WHEEL_RADIUS_M, ev3.WHEEL_SEPARATION_M), ticks), 1e6)
    out.update(backend="ideal", ticks=ticks)
    with tempfile.TemporaryDirectory() as tmp:
        fake_tree(Path(tmp))
        out["ev3dev_fake_sysfs"] = _pcts(run(Ev3devBackend(sysfs_root=tmp), ticks), 1e6)
    return out


def _status_kb(pid: int) -> dict:
    fields = {}
    with open("/proc/%d/status" % pid) as fh:
        for line in fh:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                fields[key] = int(value.split()[0])
    return fields


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def agent_rss_mb(quick: bool, progress: Progress = _quiet) -> dict:
    """Resident memory of one real agent process (``--backend sim``) against a router of
    our own on a free loopback port, ``settle`` seconds after it started."""
    progress("agent process memory")
    settle_s = 3.0 if quick else 6.0
    endpoint = "tcp/127.0.0.1:%d" % free_port()
    python = [sys.executable, "-m", "clusterspace", "--log-level", "WARNING"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # the folder holding clusterspace/ (a checkout or site-packages): the child runs this code
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    router = agent = None
    with tempfile.TemporaryFile() as errors:  # a file: a full pipe would stall the agent
        try:
            router = subprocess.Popen(
                python + ["router", "--listen", endpoint],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            time.sleep(1.0)
            agent = subprocess.Popen(
                python
                + [
                    "agent",
                    "--backend",
                    "sim",
                    "--robot-id",
                    "r1",
                    "--router",
                    endpoint,
                    "--cluster",
                    "bench%d" % os.getpid(),
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=errors,
            )
            time.sleep(settle_s)
            if agent.poll() is not None:
                errors.seek(0)
                tail = errors.read().decode(errors="replace")[-400:].strip()
                return {"error": "the agent exited (%s): %s" % (agent.returncode, tail)}
            kb = _status_kb(agent.pid)
            router_kb = _status_kb(router.pid) if router.poll() is None else {}
            return {
                "rss": round(kb["VmRSS"] / 1024, 1),
                "peak": round(kb["VmHWM"] / 1024, 1),
                "router_rss": round(router_kb["VmRSS"] / 1024, 1) if router_kb else None,
                "after_s": settle_s,
                "backend": "sim",
            }
        except Exception as exc:
            return {"error": "%s: %s" % (type(exc).__name__, exc)}
        finally:
            for proc in (agent, router):
                if proc is not None:
                    _stop(proc)


# -- safety filter -------------------------------------------------------------------------
def safety_step_us(quick: bool, progress: Progress = _quiet) -> dict:
    """:func:`clusterspace.bench.safety.safety_step_us`: our filter's step, us."""
    from clusterspace.bench import safety

    return safety.safety_step_us(quick, progress)


def safety_anchor_step_us(quick: bool, progress: Progress = _quiet) -> dict:
    """:func:`clusterspace.bench.safety.safety_anchor_step_us`: the anchor's, or an error."""
    from clusterspace.bench import safety

    return safety.safety_anchor_step_us(quick, progress)


# -- formation operations ------------------------------------------------------------------
def reform_plan_us(quick: bool, progress: Progress = _quiet) -> dict:
    """:func:`clusterspace.bench.formation.reform_plan_us`: one re-forming plan, us."""
    from clusterspace.bench import formation

    return formation.reform_plan_us(quick, progress)


# -- the suite ----------------------------------------------------------------------------
#: in the order they run: IR-SIM last, so that its modules (matplotlib, shapely, ...) are
#: not in the heap a full garbage collection walks during the coordinator's timed ticks
PARTS = (
    ("controller_step_us", controller_step_us),
    ("loop_latency_ms", loop_latency_ms),
    ("sim_rtf", sim_rtf),
    ("plant_rtf", plant_rtf),
    ("coordinator_tick_ms", coordinator_tick_ms),
    ("agent_tick_us", agent_tick_us),
    ("agent_rss_mb", agent_rss_mb),
    ("safety_step_us", safety_step_us),
    ("safety_anchor_step_us", safety_anchor_step_us),
    ("reform_plan_us", reform_plan_us),
    ("irsim_rtf", irsim_rtf),
)
#: the order of the keys in the result
KEYS = (
    "date",
    "quick",
    "machine",
    "controller_step_us",
    "loop_latency_ms",
    "sim_rtf",
    "plant_rtf",
    "irsim_rtf",
    "coordinator_tick_ms",
    "agent_tick_us",
    "agent_rss_mb",
    "safety_step_us",
    "safety_anchor_step_us",
    "reform_plan_us",
    "wall_s",
)


def run_suite(quick: bool = False, progress: Progress | None = None) -> dict:
    """Every figure as one JSON-ready dict (see the module docstring for the keys).

    ``progress(text)`` is told what runs next.  A part that raises is reported as
    ``{"error": ...}`` under its key; the others still run."""
    progress = progress or _quiet
    started = time.time()
    out: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(started)),
        "quick": bool(quick),
        "machine": machine(),
    }
    for key, part in PARTS:
        t0 = time.perf_counter()
        try:
            out[key] = part(quick, progress)
        except Exception as exc:
            out[key] = {"error": "%s: %s" % (type(exc).__name__, exc)}
        progress("%s: %.1f s" % (key, time.perf_counter() - t0))
    out["wall_s"] = round(time.time() - started, 1)
    with contextlib.suppress(OSError):  # others' work on a shared machine moves the figures
        out["machine"]["load_avg_end"] = [round(v, 2) for v in os.getloadavg()]
    return {key: out[key] for key in KEYS}


# -- the table ----------------------------------------------------------------------------
def _fmt(value, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        text = "%.3g" % value if abs(value) < 100 else "%.0f" % value
    else:
        text = str(value)
    return text + unit


def format_table(result: dict) -> str:
    """A readable summary of :func:`run_suite`'s result."""
    m = result["machine"]
    lines = [
        "cluster bench%s, %s" % (" --quick" if result.get("quick") else "", result.get("date", "")),
        "machine: %s, %s cores; Python %s, numpy %s, eclipse-zenoh %s, osqp %s, ir-sim %s"
        % (
            m.get("cpu"),
            m.get("cores"),
            m.get("python"),
            m.get("numpy"),
            m.get("zenoh"),
            m.get("osqp"),
            m.get("irsim") or "not installed",
        ),
        "QP solvers: quadprog %s, daqp %s, cvxopt %s (the safety anchor's)"
        % tuple(m.get(k) or "not installed" for k in ("quadprog", "daqp", "cvxopt")),
        "",
    ]

    def error_of(key):
        part = result.get(key)
        return part.get("error") if isinstance(part, dict) else "missing"

    cs = result["controller_step_us"]
    lines.append("controller step, us       two p50   two p99  three p50 three p99")
    if error_of("controller_step_us"):
        lines.append("  error: %s" % error_of("controller_step_us"))
    else:
        for name, _ in CONTROLLER_CASES:
            row = cs[name]
            lines.append(
                "  %-20s %9s %9s %10s %9s"
                % (
                    name,
                    _fmt(row["two"]["p50"]),
                    _fmt(row["two"]["p99"]),
                    _fmt(row["three"]["p50"]),
                    _fmt(row["three"]["p99"]),
                )
            )
    lines.append("")
    lat = result["loop_latency_ms"]
    if error_of("loop_latency_ms"):
        lines.append("loop latency: error: %s" % lat["error"])
    else:
        lines.append(
            "loop latency, ms: p50 %s, p99 %s (floor p50 %s, p99 %s)"
            % (
                _fmt(lat.get("p50")),
                _fmt(lat.get("p99")),
                _fmt(lat.get("floor_p50")),
                _fmt(lat.get("floor_p99")),
            )
        )
    lines.append("")
    sim, plants, irs = result["sim_rtf"], result["plant_rtf"], result["irsim_rtf"]
    lines.append("real-time factor    lockstep sim (full stack)   plants alone   IR-SIM")
    for n in SIM_COUNTS:
        row = [
            part.get(str(n), {}).get("rtf") if isinstance(part, dict) else None
            for part in (sim, plants, irs)
        ]
        lines.append("  %4d robots %29s %14s %8s" % ((n,) + tuple(_fmt(v, "x") for v in row)))
    for key in ("sim_rtf", "plant_rtf", "irsim_rtf"):
        if error_of(key):
            lines.append("  %s error: %s" % (key, error_of(key)))
    lines.append("")
    tick = result["coordinator_tick_ms"]
    if error_of("coordinator_tick_ms"):
        lines.append("coordinator tick: error: %s" % tick["error"])
    else:
        lines.append("coordinator tick, ms       p50       p99")
        for n in TICK_COUNTS:
            row = tick[str(n)]
            lines.append("  %5d robots %12s %9s" % (n, _fmt(row["p50"]), _fmt(row["p99"])))
        lines.append("  max robots at 40 Hz (p99 < 25 ms): %s" % tick["max_robots_at_40hz"])
    lines.append("")
    agent, rss = result["agent_tick_us"], result["agent_rss_mb"]
    if error_of("agent_tick_us"):
        lines.append("agent tick: error: %s" % agent["error"])
    else:
        lines.append(
            "agent tick, us: p50 %s, p99 %s (ideal backend, CPU time)"
            % (_fmt(agent["p50"]), _fmt(agent["p99"]))
        )
    if error_of("agent_rss_mb"):
        lines.append("agent memory: error: %s" % rss["error"])
    else:
        lines.append(
            "agent memory (--backend sim, after %s s): RSS %s MB, peak %s MB"
            % (_fmt(rss["after_s"]), _fmt(rss["rss"]), _fmt(rss["peak"]))
        )
    lines.append("")
    lines.extend(_safety_lines(result, error_of))
    lines.append("")
    lines.extend(_reform_lines(result, error_of))
    lines.append("")
    lines.append("wall time: %s s" % result.get("wall_s"))
    return "\n".join(lines)


def _safety_lines(result: dict, error_of) -> list[str]:
    """The safety filter's rows of :func:`format_table`: ours and the anchor per robot
    count, and the anchor's time over ours at the largest count."""
    from clusterspace.bench.safety import COUNTS as SAFETY_COUNTS

    ours, anchor = result.get("safety_step_us"), result.get("safety_anchor_step_us")
    lines = ["safety filter step, us    ours p50  ours p99  anchor p50  anchor p99"]
    if error_of("safety_step_us"):
        return lines + ["  error: %s" % error_of("safety_step_us")]
    for n in SAFETY_COUNTS:
        row = [ours[str(n)]["p50"], ours[str(n)]["p99"], None, None]
        if not error_of("safety_anchor_step_us") and str(n) in anchor:
            row[2:] = anchor[str(n)]["p50"], anchor[str(n)]["p99"]
        lines.append("  %4d robots %13s %9s %11s %11s" % ((n,) + tuple(_fmt(v) for v in row)))
    if error_of("safety_anchor_step_us"):
        lines.append("  anchor (Robotarium-style) error: %s" % error_of("safety_anchor_step_us"))
    else:
        n = str(SAFETY_COUNTS[-1])
        lines.append(
            "  anchor / ours at %s robots: p50 %s, p99 %s (Robotarium-style dense QP, cvxopt)"
            % (
                n,
                _fmt(anchor[n]["p50"] / ours[n]["p50"], "x"),
                _fmt(anchor[n]["p99"] / ours[n]["p99"], "x"),
            )
        )
    return lines


def _reform_lines(result: dict, error_of) -> list[str]:
    """The re-forming planner's rows of :func:`format_table`."""
    from clusterspace.bench.formation import COUNTS as REFORM_COUNTS

    part = result.get("reform_plan_us")
    lines = ["re-forming plan, us        p50       p99  (one robot lost)"]
    if error_of("reform_plan_us"):
        return lines + ["  error: %s" % error_of("reform_plan_us")]
    for n in REFORM_COUNTS:
        row = part[str(n)]
        lines.append("  %4d robots %10s %9s" % (n, _fmt(row["p50"]), _fmt(row["p99"])))
    return lines


def main(argv=None) -> int:
    """``python -m clusterspace.bench.suite [--quick] [--json]`` (the same as ``cluster bench``)."""
    import argparse
    import json

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs (default: full)")
    parser.add_argument("--json", action="store_true", help="print JSON (default: a table)")
    args = parser.parse_args(argv)
    result = run_suite(args.quick, lambda text: print(text, file=sys.stderr, flush=True))
    print(json.dumps(result) if args.json else format_table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
