"""The shared reject counter: counts every frame by reason, logs the first of each reason."""

import json
import logging

from protocol.rejects import RejectCounter

LOGGER = "tests.rejects"


def records(caplog):
    return [r for r in caplog.records if r.name == LOGGER]


def test_counts_every_frame_and_logs_the_first_of_each_reason(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    counter = RejectCounter(logging.getLogger(LOGGER))
    assert counter == {}
    firsts = [counter.reject("decode", "frame %d" % k) for k in range(3)]
    firsts.append(counter.reject("wrong_id", "names r9"))
    firsts.append(counter.reject("decode", "frame 3"))
    assert firsts == [True, False, False, True, False]
    assert counter == {"decode": 4, "wrong_id": 1}
    logged = records(caplog)
    assert [r.levelno for r in logged] == [logging.WARNING] * 2
    assert [r.getMessage() for r in logged] == [
        "rejected frame (decode): frame 0; further ones are only counted",
        "rejected frame (wrong_id): names r9; further ones are only counted",
    ]


def test_prefix_and_wording_are_the_owners(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    RejectCounter(logging.getLogger(LOGGER), prefix="[r1] ").reject("stale_seq", "seq 3")
    RejectCounter(logging.getLogger(LOGGER), what="ignoring a frame").reject("bad_state", "x")
    assert [r.getMessage() for r in records(caplog)] == [
        "[r1] rejected frame (stale_seq): seq 3; further ones are only counted",
        "ignoring a frame (bad_state): x; further ones are only counted",
    ]


def test_two_counters_log_independently(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    a, b = RejectCounter(logging.getLogger(LOGGER)), RejectCounter(logging.getLogger(LOGGER))
    a.reject("decode", "a")
    b.reject("decode", "b")
    assert len(records(caplog)) == 2 and a == b == {"decode": 1}


def test_the_traceback_goes_with_the_first_only_when_asked(caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    counter = RejectCounter(logging.getLogger(LOGGER))
    try:
        raise KeyError("boom")
    except KeyError:
        counter.reject("error", "handling a frame", exc_info=True)
        counter.reject("error", "again", exc_info=True)
    counter.reject("decode", "no traceback")
    logged = records(caplog)
    assert len(logged) == 2
    assert logged[0].exc_info is not None and logged[0].exc_info[0] is KeyError
    assert not logged[1].exc_info


def test_it_is_a_plain_json_ready_dict():
    counter = RejectCounter(logging.getLogger(LOGGER))
    counter.reject("decode", "x")
    assert json.loads(json.dumps(counter)) == {"decode": 1}
    assert type(dict(counter)) is dict and dict(counter) == {"decode": 1}
