"""The reconnection and keep-alive settings of every zenoh session (protocol/zenoh_link.py
``RECONNECT_PERIOD_*``, ``KEEP_ALIVES_PER_LEASE``, ``AGENT_LEASE_MS``) land where zenoh
reads them.  zenoh ignores an unknown key *inside* an object it is given (a misspelt
``connect/retry`` field would silently keep zenoh's 1 s .. 4 s retry), so the check reads
the settings back from the configuration zenoh built."""

import json

import pytest

from protocol import zenoh_link
from protocol.errors import LinkError


def effective(config):
    """The configuration zenoh holds, as a dict (its JSON rendering)."""
    return json.loads(str(config))


@pytest.mark.parametrize("mode", ["client", "peer", "router"])
def test_every_session_gets_the_fast_reconnection_and_the_keep_alives(mode):
    cfg = effective(zenoh_link.make_config(mode, connect=["tcp/127.0.0.1:7447"]))
    assert cfg["connect"]["retry"] == {
        "period_init_ms": zenoh_link.RECONNECT_PERIOD_INIT_MS,
        "period_max_ms": zenoh_link.RECONNECT_PERIOD_MAX_MS,
        "period_increase_factor": zenoh_link.RECONNECT_PERIOD_INCREASE_FACTOR,
    }
    assert cfg["transport"]["link"]["tx"]["keep_alive"] == zenoh_link.KEEP_ALIVES_PER_LEASE


def test_the_waits_grow_from_init_to_max_within_the_recovery_target():
    # the longest a client waits for its next attempt once the router is back must leave
    # room in the 1.5 s target of issue 19 (handshake, re-declarations, a loaded machine)
    assert 0 < zenoh_link.RECONNECT_PERIOD_INIT_MS <= zenoh_link.RECONNECT_PERIOD_MAX_MS <= 750
    assert zenoh_link.RECONNECT_PERIOD_INCREASE_FACTOR >= 1.0


def test_an_agent_session_announces_its_lease():
    cfg = effective(
        zenoh_link.make_config(
            "client", connect=["tcp/127.0.0.1:7447"], lease_ms=zenoh_link.AGENT_LEASE_MS
        )
    )
    assert cfg["transport"]["link"]["tx"]["lease"] == zenoh_link.AGENT_LEASE_MS == 1000
    assert cfg["connect"]["timeout_ms"] == -1  # a client waits for its router forever


def test_extra_settings_still_override():
    cfg = effective(
        zenoh_link.make_config(
            "client",
            connect=["tcp/127.0.0.1:7447"],
            extra={"connect/retry": {"period_init_ms": 7, "period_max_ms": 9}},
        )
    )
    assert cfg["connect"]["retry"]["period_init_ms"] == 7
    assert cfg["connect"]["retry"]["period_max_ms"] == 9


def test_a_retry_field_alone_is_refused_by_zenoh_hence_the_whole_object():
    # what session_settings works around: without our connect/retry object, zenoh has no
    # retry setting to write a field into
    import zenoh

    with pytest.raises(zenoh.ZError):
        zenoh.Config().insert_json5("connect/retry/period_init_ms", "100")
    with pytest.raises(LinkError, match="transport/link/tx/nonsense"):
        zenoh_link.make_config("client", extra={"transport/link/tx/nonsense": 1})


def test_the_agents_default_lease_is_the_links():
    # agents/config.py is brick-side (no zenoh import): its default is written twice, and
    # must stay the one the frozen-robot detection was measured with
    from agents.config import AGENT_SCHEMA

    assert AGENT_SCHEMA.defaults().lease_ms == zenoh_link.AGENT_LEASE_MS
