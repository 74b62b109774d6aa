"""zenoh's errors reach the user as LinkErrors without the Rust source locations zenoh
ends them with (issue 20: ``... Timeout! at /root/.cargo/git/.../orchestrator.rs:388.``).
Real zenoh, real errors: a refused endpoint and a router that is not there."""

import pytest

from clusterspace.bench.common import free_port
from protocol import zenoh_link
from protocol.errors import LinkError


def test_a_refused_endpoint_names_no_rust_source():
    with pytest.raises(LinkError) as exc:
        zenoh_link.make_config("client", connect=["bogus"])
    text = str(exc.value)
    assert text.startswith("invalid zenoh setting connect/endpoints: ")
    assert "bogus" in text and ".rs:" not in text and "/root/.cargo" not in text


@pytest.mark.parametrize("with_stop", [False, True])
def test_an_unreachable_router_names_no_rust_source(with_stop):
    config = zenoh_link.make_config(
        "client",
        connect=["tcp/127.0.0.1:%d" % free_port()],
        extra={"connect/timeout_ms": 200, "connect/exit_on_failure": True},
    )
    stop = (lambda: False) if with_stop else None
    with pytest.raises(LinkError) as exc:
        zenoh_link.open_session(config, stop=stop, notice_s=None)
    text = str(exc.value)
    assert text.startswith("cannot open zenoh session: Unable to connect"), text
    assert text.endswith("Timeout!") and ".rs:" not in text, text


def test_a_tool_that_finds_no_router_says_so_in_one_clean_line():
    from clusterspace.toolsession import open_tool_session

    router = "tcp/127.0.0.1:%d" % free_port()
    with pytest.raises(LinkError) as exc:
        open_tool_session(router, connect_timeout_ms=200)
    text = str(exc.value)
    assert text.startswith("no zenoh router reachable at %s within 0.2 s" % router), text
    assert ".rs:" not in text and "\n" not in text, text
