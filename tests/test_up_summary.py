"""``cluster up``'s end-of-run summary judges only errors the coordinator computed, on the
cluster's own variables (issue 20: "converged: yes" for robots that never moved, and a
``d_c`` rule printed for clusters that have no ``d_c``)."""

from clusterspace.report import converged_rule, summarize
from protocol.messages import Status


def status(t, mode, names, error):
    n = len(names)
    return (
        t,
        Status(
            id="coordinator",
            seq=int(t * 10),
            t=t,
            mode=mode,
            names=list(names),
            cluster=[0.0] * n,
            reference=[0.0] * n,
            error=list(error),
            robots={},
        ),
    )


TWO = ("x_c", "y_c", "Q_c", "d_c")
THREE = ("x_c", "y_c", "Q_c", "beta_c", "q_c", "p_c")


def test_a_cluster_that_was_only_singular_never_ran():
    # the coordinator sends zeros when it computed no error: they must not count
    history = [status(0.1 * k, "singular", TWO, [0.0] * 4) for k in range(50)]
    out = summarize(history)
    assert out["json"] == {"ran": False}
    assert "never ran" in out["text"]


def test_singular_samples_do_not_count_as_running():
    history = [status(0.1 * k, "running", TWO, [0.5, 0.0, 0.3, 0.2]) for k in range(10)]
    history += [status(1.0 + 0.1 * k, "singular", TWO, [0.0] * 4) for k in range(10)]
    out = summarize(history)
    assert out["json"]["converged"] is False
    assert out["json"]["final_error"]["d_c"] == 0.2


def test_convergence_is_judged_on_the_clusters_own_shape_and_heading():
    rule, text = converged_rule(TWO)
    assert rule == {"Q_c": 0.05, "d_c": 0.01}
    assert text == "|e_Q_c| < 0.05 rad, |e_d_c| < 1 cm"
    rule, text = converged_rule(THREE)
    assert rule == {"Q_c": 0.05, "beta_c": 0.05, "q_c": 0.01, "p_c": 0.01}
    history = [status(0.0, "running", THREE, [0.2, 0.1, 0.01, 0.01, 0.002, 0.003])]
    out = summarize(history)
    assert out["json"]["converged"] is True
    assert "|e_beta_c| < 0.05 rad" in out["text"] and "d_c" not in out["text"]
    assert "e_q_c  =   +0.0020 m" in out["text"]  # every variable with its unit
    history.append(status(1.0, "running", THREE, [0.2, 0.1, 0.01, 0.2, 0.002, 0.003]))
    assert summarize(history)["json"]["converged"] is False  # beta_c off by 0.2 rad


def test_the_status_line_gives_every_error_its_unit_and_says_when_no_state_came():
    from clusterspace.up import status_line
    from protocol import codec
    from protocol.messages import STATUS_SUMMARY_KEY

    names = ("x_c", "y_c", "Q_c", "u2", "w2", "u3", "w3", "u4")  # four robots, kind "n"
    msg = Status(
        id="coordinator",
        seq=1,
        t=1.0,
        mode="waiting",
        names=list(names),
        cluster=[0.0] * 8,
        reference=[0.0] * 8,
        error=[0.01, -0.02, 0.1, 0.003, -0.004, 0.0, 0.0, 0.5],
        robots={
            "r1": {"age_s": 0.012, "pose": [0.0, 0.0, 0.0], "flags": []},
            "r2": {"age_s": 1e9, "present": True},  # present, no state yet
            STATUS_SUMMARY_KEY: {"robots": 2},
        },
    )
    line = status_line(codec.decode(codec.encode(msg), expected_kind="status"), 2.0)
    assert "e_x_c=+0.010 m  e_y_c=-0.020 m  e_Q_c=+0.100 rad  e_u2=+0.003 m" in line
    assert "e_w2=-0.004 m" in line and "e_u4=+0.500 m" in line
    assert line.endswith("r1[- age=12ms] r2[no state yet]"), line
