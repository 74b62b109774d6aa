"""``cluster fault`` and ``cluster watch`` against real router, coordinator and agents."""

import json
import subprocess
import sys
import time

import pytest

from clusterspace.faultspec import same_faults
from clusterspace.linkkeys import new_keys
from clusterspace.up import coordinator_args
from clusterspace.watch import LiveWatch
from tests.integration.conftest import start_gateway, start_udp_agents
from tests.integration.test_cluster_processes import POSES, start_cluster
from tests.integration.test_gateway import free_udp_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def cli(router, cluster, *args, timeout_s=15.0):
    """Run ``cluster COMMAND --router R --cluster C ARGS...``; returns CompletedProcess."""
    command, rest = args[0], list(args[1:])
    argv = [
        sys.executable,
        "-m",
        "clusterspace",
        command,
        "--router",
        router,
        "--cluster",
        cluster,
    ] + [str(a) for a in rest]
    return subprocess.run(
        argv, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout_s
    )


def ok(proc):
    assert proc.returncode == 0, "exit %d\nstdout: %s\nstderr: %s" % (
        proc.returncode,
        proc.stdout,
        proc.stderr,
    )
    return proc


def show(router, cluster):
    return json.loads(ok(cli(router, cluster, "fault", "show", "--json")).stdout)["robots"]


def poll(watch, condition, timeout_s, what):
    """Update ``watch`` until ``condition(snapshot)`` holds; returns that snapshot."""
    deadline = time.monotonic() + timeout_s
    snap = None
    while time.monotonic() < deadline:
        watch.update()
        snap = watch.snapshot()
        if condition(snap):
            return snap
        time.sleep(0.02)
    raise AssertionError("%s: not within %.1f s; last snapshot %s" % (what, timeout_s, snap))


def fresh(snap, rid, max_age_s=0.2):
    r = snap["robots"].get(rid)
    return r is not None and r["present"] and r["age_s"] is not None and r["age_s"] < max_age_s


def all_fresh(snap):
    return all(fresh(snap, rid) for rid in POSES)


def test_a_timed_fault_is_confirmed_shown_watched_and_clears_itself(processes, router):
    cluster = "itfw"
    start_cluster(processes, router, cluster)
    watch = LiveWatch(router, cluster)
    try:
        poll(watch, all_fresh, 20.0, "both robots publishing")
    finally:
        watch.close()

    # 5 s (not 3): time to start two more processes on 2 shared cores while it lasts
    sent = {"direction": "both", "loss": 0.3, "delay_s": 0.02, "for_s": 5.0}
    t_set = time.monotonic()
    out = ok(
        cli(
            router, cluster, "fault", "set", "r1", "--loss", "30%", "--delay", "20ms", "--for", "5s"
        )
    ).stdout
    assert "r1: both: delay 20 ms, loss 30%; for 5 s (confirmed" in out
    # watch (collecting for 1 s) and show, side by side, while the fault lasts
    watcher = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "clusterspace",
            "watch",
            "--router",
            router,
            "--cluster",
            cluster,
            "--json",
            "--once",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        robots = show(router, cluster)
        stdout, stderr = watcher.communicate(timeout=15)
    finally:
        if watcher.poll() is None:
            watcher.kill()
            watcher.wait()
    assert time.monotonic() - t_set < 5.0, "too slow to see the fault while it lasted"
    assert set(robots) == {"r1", "r2"}
    assert same_faults(robots["r1"]["fault"], sent) and robots["r1"]["fault"] == sent
    assert robots["r2"]["fault"] == {}
    assert watcher.returncode == 0, stderr
    snap = json.loads(stdout)
    assert snap["cluster"] == cluster and snap["mode"] is not None
    r1, r2 = snap["robots"]["r1"], snap["robots"]["r2"]
    assert "fault" in r1["flags"] and r1["fault"] == sent and r1["present"]
    assert r1["loss"] > 0.05, r1  # 30 % of ~40 states: losing none is a 1e-6 event
    # (the coordinator's 2 s window may still hold up to a second of states from before the
    # fault, 40 Hz: r1's rate is below r2's, not necessarily below 0.7 x 40 Hz)
    assert r1["rate_hz"] < r2["rate_hz"], (r1, r2)
    assert "fault" not in r2["flags"] and r2["fault"] == {} and r2["present"]
    assert r2["loss"] < r1["loss"] and r2["rate_hz"] > 30.0, r2
    # one set of figures: the coordinator's, from its fresh status
    assert snap["status"] == "fresh" and r1["source"] == r2["source"] == "coordinator"
    assert (r1["loss"], r1["lost"]) == (r1["coordinator"]["loss"], r1["coordinator"]["lost"])

    # the robot clears it by itself 5 s after it received it; show and watch follow
    deadline = t_set + 10.0
    while time.monotonic() < deadline:
        robots = show(router, cluster)
        if robots["r1"]["fault"] == {}:
            break
        time.sleep(0.1)
    cleared_s = time.monotonic() - t_set
    assert robots["r1"]["fault"] == {}, robots
    assert cleared_s >= 5.0, "cleared after %.2f s, before its 5 s were up" % cleared_s
    snap = json.loads(ok(cli(router, cluster, "watch", "--json", "--once")).stdout)
    # a wrong cluster name: exit 1, naming the clusters there are
    wrong = cli(router, "other", "watch", "--json", "--once")
    assert wrong.returncode == 1, (wrong.stdout, wrong.stderr)
    assert "cluster 'other': no robot, coordinator or status seen" in wrong.stderr
    assert cluster in wrong.stderr.split("clusters seen on this router: ")[1], wrong.stderr
    assert cluster in json.loads(wrong.stdout)["clusters_seen"]
    for rid in POSES:
        assert "fault" not in snap["robots"][rid]["flags"], snap["robots"][rid]
        assert snap["robots"][rid]["fault"] == {}


def test_a_partition_stops_the_states_until_it_ends_and_clear_clears_all(processes, router):
    cluster = "itfp"
    start_cluster(processes, router, cluster)
    watch = LiveWatch(router, cluster)
    try:
        poll(watch, all_fresh, 20.0, "both robots publishing")
        t0 = time.monotonic()
        out = ok(cli(router, cluster, "fault", "partition", "r2", "--for", "1s")).stdout
        assert "r2: both: partition; for 1 s (confirmed" in out
        snap = poll(watch, lambda s: s["robots"]["r2"]["age_s"] > 0.5, 5.0, "r2's states stop")
        assert fresh(snap, "r1"), snap["robots"]["r1"]  # r1 is not affected
        assert snap["robots"]["r2"]["present"]  # the partition drops frames, not the token
        assert snap["robots"]["r2"]["fault"] == {
            "direction": "both",
            "partition": True,
            "for_s": 1.0,
        }
        snap = poll(watch, lambda s: fresh(s, "r2", 0.1), 5.0, "r2's states resume")
        gap_s = time.monotonic() - t0
        assert gap_s > 0.9, "r2 resumed %.2f s after the partition started" % gap_s
        # ~40 seqs dropped: shown once the coordinator's next status counts them (the
        # watch shows the coordinator's figures, which lag its own receipt by a status)
        poll(watch, lambda s: s["robots"]["r2"]["lost"] > 20, 2.0, "r2's lost states shown")
        poll(
            watch,
            lambda s: (
                "fault" not in s["robots"]["r2"]["flags"] and s["robots"]["r2"]["fault"] == {}
            ),
            5.0,
            "r2 reports the partition over",
        )
    finally:
        watch.close()

    ok(cli(router, cluster, "fault", "set", "r1", "--delay", "10ms"))
    ok(cli(router, cluster, "fault", "set", "r2", "--loss", "10%", "--direction", "to_robot"))
    robots = show(router, cluster)
    assert robots["r1"]["fault"] == {"direction": "both", "delay_s": 0.01}
    assert robots["r2"]["fault"] == {"direction": "to_robot", "loss": 0.1}
    out = ok(cli(router, cluster, "fault", "clear")).stdout
    assert "r1: clear (confirmed" in out and "r2: clear (confirmed" in out
    robots = show(router, cluster)
    assert robots["r1"]["fault"] == {} and robots["r2"]["fault"] == {}

    for args in (("set", "r9", "--loss", "10%"), ("clear", "r9"), ("partition", "r9")):
        proc = cli(router, cluster, "fault", *args)
        assert proc.returncode == 1, (args, proc.stdout, proc.stderr)
        assert "robot 'r9' is not present in cluster itfp (present: r1, r2)" in proc.stderr
    proc = cli(router, cluster, "fault", "set", "r1", "--loss", "20")
    assert proc.returncode == 2 and "did you mean 20%" in proc.stderr


def test_udp_robots_behind_the_gateway_report_their_faults_the_same_way(
    processes, router, tmp_path
):
    cluster = "itfg"
    keys_dir = str(tmp_path / "keys")
    new_keys(list(POSES), keys_dir)
    port = free_udp_port()
    listen = "udp://127.0.0.1:%d" % port
    start_gateway(processes, router, cluster, keys_dir, listen)
    processes.start("coordinator", *coordinator_args(router, cluster))
    start_udp_agents(processes, listen, keys_dir, POSES)
    watch = LiveWatch(router, cluster)
    try:
        poll(watch, all_fresh, 20.0, "both UDP robots publishing through the gateway")
        t_set = time.monotonic()
        out = ok(cli(router, cluster, "fault", "set", "r1", "--loss", "30%", "--for", "4s")).stdout
        assert "(confirmed" in out
        robots = show(router, cluster)
        assert robots["r1"]["fault"] == {"direction": "both", "loss": 0.3, "for_s": 4.0}
        assert robots["r2"]["fault"] == {}
        snap = poll(
            watch,
            lambda s: (
                "fault" in s["robots"]["r1"]["flags"] and (s["robots"]["r1"]["lost"] or 0) > 0
            ),
            3.0,
            "the gateway flags r1's states and drops some",
        )
        assert "fault" not in snap["robots"]["r2"]["flags"]
        # the gateway clears the timed fault; its report of the robot clears too
        snap = poll(
            watch,
            lambda s: (
                "fault" not in s["robots"]["r1"]["flags"] and s["robots"]["r1"]["fault"] == {}
            ),
            6.0,
            "r1's fault expires",
        )
        assert time.monotonic() - t_set >= 4.0
        assert fresh(snap, "r1")
    finally:
        watch.close()
    assert show(router, cluster)["r1"]["fault"] == {}
