"""The per-channel QoS table (protocol/zenoh_link.py QOS): the one place publishers get
their reliability, congestion control, priority and express flag, equal to
docs/protocol.md, and what the links' publishers really carry."""

import ast
import pathlib

import pytest
import zenoh

from protocol import zenoh_link
from protocol.link import CMD, FAULT, STATE, STATUS, TRUTH

ROOT = pathlib.Path(__file__).resolve().parents[2]
#: where publishers are declared: every package of the project and the benchmarks
SOURCES = ("protocol", "agents", "coordinator", "sim", "clusterspace", "benchmarks")
ZENOH_QOS_ENUMS = {"Priority", "CongestionControl", "Reliability"}
QOS_KEYWORDS = {"congestion_control", "reliability", "express"}


def doc_table():
    """``{channel: (reliability, congestion, priority, express)}`` from docs/protocol.md."""
    text = (ROOT / "docs" / "protocol.md").read_text()
    head = "| channel | reliability | congestion control | priority | express |"
    assert head in text
    rows = {}
    for line in text.split(head, 1)[1].splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip().strip("`") for c in line.strip("|").split("|")]
        channel, reliability, congestion, priority, express = cells
        rows[channel] = (reliability, congestion, priority, express)
    return rows


def test_the_table_is_what_docs_protocol_md_documents():
    doc = doc_table()
    assert set(doc) == set(zenoh_link.QOS) == {STATE, TRUTH, STATUS, CMD, FAULT}
    for channel, qos in zenoh_link.QOS.items():
        assert doc[channel] == (
            qos.reliability.replace("_", " "),
            qos.congestion_control,
            qos.priority.upper(),
            "yes" if qos.express else "no",
        ), channel


# what the wire carried before the table (the values are unchanged; fault: BLOCK, as the
# fault tool always had, where the coordinator's own fault publisher had DROP)
EXPECTED = {
    STATE: ("BEST_EFFORT", "DROP", "REAL_TIME", True),
    TRUTH: ("BEST_EFFORT", "DROP", "DATA", True),
    STATUS: ("BEST_EFFORT", "DROP", "DATA", False),
    CMD: ("RELIABLE", "BLOCK", "REAL_TIME", True),
    FAULT: ("RELIABLE", "BLOCK", "DATA", False),
}


@pytest.mark.parametrize("channel", sorted(EXPECTED))
def test_the_options_are_the_zenoh_settings(channel):
    reliability, congestion, priority, express = EXPECTED[channel]
    options = zenoh_link.QOS[channel].publisher_options()
    assert options == {
        "reliability": getattr(zenoh.Reliability, reliability),
        "congestion_control": getattr(zenoh.CongestionControl, congestion),
        "priority": getattr(zenoh.Priority, priority),
        "express": express,
    }
    put = zenoh_link.QOS[channel].put_options()
    assert put == {k: v for k, v in options.items() if k != "reliability"}


@pytest.mark.parametrize(
    "fields",
    [
        ("reliable", "block", "urgent", True),
        ("sometimes", "block", "data", True),
        ("reliable", "BLOCK", "data", True),
        ("reliable", "drop", "data", 1),
    ],
)
def test_unknown_values_are_refused(fields):
    with pytest.raises(ValueError, match="ChannelQos"):
        zenoh_link.ChannelQos(*fields)


def qos_uses(path):
    """``(line, what)`` of every zenoh QoS enum or QoS keyword argument in ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and node.attr in ZENOH_QOS_ENUMS:
            found.append((node.lineno, node.attr))
        elif isinstance(node, ast.ImportFrom) and node.module == "zenoh":
            found += [(node.lineno, a.name) for a in node.names if a.name in ZENOH_QOS_ENUMS]
        elif isinstance(node, ast.Call):
            name = getattr(node.func, "attr", getattr(node.func, "id", None))
            for kw in node.keywords:
                if kw.arg in QOS_KEYWORDS or (
                    kw.arg == "priority" and name in ("declare_publisher", "put")
                ):
                    found.append((node.lineno, kw.arg + "="))
    return found


def project_sources():
    for top in SOURCES:
        yield from sorted((ROOT / top).rglob("*.py"))


def test_no_module_but_zenoh_link_sets_qos():
    table = ROOT / "protocol" / "zenoh_link.py"
    offenders = {
        str(path.relative_to(ROOT)): uses
        for path in project_sources()
        if path != table and (uses := qos_uses(path))
    }
    assert offenders == {}


def test_the_checker_sees_each_way_of_setting_qos(tmp_path):
    path = tmp_path / "m.py"
    path.write_text(
        "from zenoh import Reliability\n"
        "s.declare_publisher(k, priority=zenoh.Priority.DATA)\n"
        "s.put(k, v, express=True)\n"
        "controller(priority=3)\n"  # a priority that is not zenoh's is fine
    )
    assert sorted(what for _, what in qos_uses(path)) == [
        "Priority",
        "Reliability",
        "express=",
        "priority=",
    ]


def test_every_publisher_in_zenoh_link_takes_its_settings_from_the_table():
    tree = ast.parse((ROOT / "protocol" / "zenoh_link.py").read_text())
    calls = [
        node
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "declare_publisher"
    ]
    assert len(calls) == 1  # inside zenoh_link.declare_publisher
    (call,) = calls
    assert [kw.arg for kw in call.keywords] == [None]  # only **QOS[channel].publisher_options()
    assert ast.unparse(call.keywords[0].value) == "QOS[channel].publisher_options()"
    # and the enums are named only in ChannelQos, which builds the options
    qos_class = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "ChannelQos")
    inside = {id(n) for n in ast.walk(qos_class)}
    outside = [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and n.attr in ZENOH_QOS_ENUMS and id(n) not in inside
    ]
    assert outside == []


@pytest.mark.integration
def test_the_links_publishers_carry_the_table():
    # a peer session needs no router: the publishers exist and report their settings
    session = zenoh_link.open_session(zenoh_link.make_config("peer"))
    try:
        agent = zenoh_link.ZenohAgentLink("r1", cluster="qos", session=session)
        coordinator = zenoh_link.ZenohCoordinatorLink("qos", session=session, announce=False)
        coordinator.send("r1", CMD, b"x", 0.0)
        coordinator.send("r1", FAULT, b"x", 0.0)
        publishers = {
            STATE: agent._state_pub,
            TRUTH: agent._truth_pub,
            STATUS: coordinator._status_pub,
            CMD: coordinator._cmd_pubs[("r1", CMD)],
            FAULT: coordinator._cmd_pubs[("r1", FAULT)],
        }
        for channel, pub in publishers.items():
            reliability, congestion, priority, _express = EXPECTED[channel]
            assert (pub.reliability, pub.congestion_control, pub.priority) == (
                getattr(zenoh.Reliability, reliability),
                getattr(zenoh.CongestionControl, congestion),
                getattr(zenoh.Priority, priority),
            ), channel
        agent.close()
        coordinator.close()
    finally:
        session.close()
