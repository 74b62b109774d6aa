"""Fault specs from the command line: units, the wire map, one human line, the frame.

Used by ``cluster fault`` (:mod:`clusterspace.faultcli`), ``cluster up --fault`` and the
fault column of ``cluster watch``; pure except :func:`put_fault` (one ``put`` on a session
it is given).

Units on the command line: durations are ``50ms``, ``0.05s`` or ``2s`` (a bare number is
seconds); fractions are ``20%`` or ``0.2`` (a bare number above 1 is refused: write
``20%``).  :func:`build_faults` turns parsed values into a
:class:`~protocol.faults.LinkFaults` (an invalid combination is a
:class:`~protocol.errors.ConfigError` naming the option and the key), :func:`wire_spec`
into the flat wire map a ``Fault`` frame carries, :func:`describe` into one line.
"""

import math
import re
import time

from protocol import codec, keys
from protocol.errors import ConfigError
from protocol.faults import CLEAR, CLEAR_LINK, FaultSpec, LinkFaults
from protocol.messages import SEQ_LIMIT, Fault, wall_clock_seq

DURATION_HELP = "durations: 50ms, 0.05s or 2s; a bare number is seconds"
FRACTION_HELP = "fractions: 20% or 0.2 (a bare number must be in 0..1)"

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_DURATION_RE = re.compile(r"\s*(" + _NUMBER + r")\s*([A-Za-z]*)\s*\Z")
_FRACTION_RE = re.compile(r"\s*(" + _NUMBER + r")\s*(%?)\s*\Z")
_DURATION_UNITS = {"": 1.0, "s": 1.0, "ms": 1e-3}

#: command-line option of each fault key (for error messages)
_OPTION_OF = {
    "delay_s": "--delay",
    "jitter_s": "--jitter",
    "loss": "--loss",
    "burst_len": "--burst",
    "duplicate": "--duplicate",
    "reorder": "--reorder",
    "reorder_delay_s": "--reorder-delay",
    "rate_limit_hz": "--rate-limit",
    "for_s": "--for",
    "direction": "--direction",
    "partition": "partition",
}


def _finite(option, text, value):
    if not math.isfinite(value):
        raise ConfigError("%s: %r is not a finite number" % (option, text))
    if value < 0.0:
        raise ConfigError("%s: %r is negative" % (option, text))
    return value


def parse_duration(text, option="duration"):
    """Seconds (float >= 0) from ``"50ms"``, ``"0.05s"``, ``"2s"`` or ``"2"`` (seconds).

    ``option`` names the option in the error.  Raises ConfigError for anything else:
    other or ambiguous units (``"5m"``: minutes or milliseconds?), negative, NaN or
    infinite values.
    """
    m = _DURATION_RE.match(text)
    if m is None:
        raise ConfigError("%s: %r is not a duration (%s)" % (option, text, DURATION_HELP))
    number, unit = m.group(1), m.group(2)
    if unit not in _DURATION_UNITS:
        raise ConfigError(
            "%s: %r: unit %r is ambiguous or unknown; use ms or s (%s)"
            % (option, text, unit, DURATION_HELP)
        )
    return _finite(option, text, float(number) * _DURATION_UNITS[unit])


def parse_fraction(text, option="fraction"):
    """A probability in [0, 1] from ``"20%"`` or ``"0.2"``; ConfigError otherwise.

    A bare number above 1 is refused as ambiguous (``"20"``: 20 % or 2000 %?).
    """
    m = _FRACTION_RE.match(text)
    if m is None:
        raise ConfigError("%s: %r is not a fraction (%s)" % (option, text, FRACTION_HELP))
    value = _finite(option, text, float(m.group(1)))
    if m.group(2):
        value /= 100.0
    elif value > 1.0:
        raise ConfigError(
            "%s: %r: a bare number is a fraction 0..1; did you mean %s%%?"
            % (option, text, m.group(1))
        )
    if value > 1.0:
        raise ConfigError("%s: %r is above 100%%" % (option, text))
    return value


def parse_positive(text, option):
    """A finite number > 0 (e.g. ``--burst 3``); ConfigError otherwise."""
    try:
        value = float(text)
    except ValueError:
        raise ConfigError("%s: %r is not a number" % (option, text)) from None
    _finite(option, text, value)
    if value <= 0.0:
        raise ConfigError("%s: %r must be > 0" % (option, text))
    return value


def _with_option(exc):
    """ConfigError ``exc`` from protocol.faults, prefixed with the option of its key."""
    text = str(exc)
    for key, option in _OPTION_OF.items():
        if "%r" % (key,) in text:
            return ConfigError("%s: %s" % (option, text))
    return ConfigError(text)


def build_faults(
    command,
    direction="both",
    for_s=None,
    delay_s=None,
    jitter_s=None,
    loss=None,
    burst_len=None,
    duplicate=None,
    reorder=None,
    reorder_delay_s=None,
    rate_limit_hz=None,
):
    """The :class:`LinkFaults` of ``command`` (``"set"``, ``"partition"`` or ``"clear"``).

    Values are SI floats (already parsed) or None for "not given".  ``set`` needs at least
    one fault and a combination that changes something (``--burst`` alone does not);
    ``clear`` takes no options.  Raises ConfigError naming the option and the fault key.
    """
    try:
        if command == "clear":
            return CLEAR_LINK
        if command == "partition":
            return LinkFaults.on(direction, FaultSpec(partition=True), for_s)
        if command != "set":
            raise ValueError("unknown fault command %r" % (command,))
        given = dict(
            (k, v)
            for k, v in (
                ("delay_s", delay_s),
                ("jitter_s", jitter_s),
                ("loss", loss),
                ("burst_len", burst_len),
                ("duplicate", duplicate),
                ("reorder", reorder),
                ("reorder_delay_s", reorder_delay_s),
                ("rate_limit_hz", rate_limit_hz),
            )
            if v is not None
        )
        if not given:
            raise ConfigError(
                "set: name at least one fault (--delay, --jitter, --loss, "
                "--duplicate, --reorder, --rate-limit); "
                "`cluster fault partition` partitions, `clear` clears"
            )
        spec = FaultSpec(**given)
        if spec.is_clear():
            raise ConfigError(
                "set: %s changes nothing (--burst needs --loss, --reorder-delay "
                "needs --reorder, zero values are no fault)"
                % ", ".join(_OPTION_OF[k] for k in sorted(given))
            )
        return LinkFaults.on(direction, spec, for_s)
    except ConfigError as exc:
        if str(exc).startswith(("set:", "--")):
            raise
        raise _with_option(exc) from exc


def _compact(spec_dict):
    return dict((k, v) for k, v in spec_dict.items() if CLEAR.to_dict().get(k, object()) != v)


def wire_spec(faults):
    """The wire map of ``faults`` (:class:`LinkFaults`): flat form, default fields left out.

    ``{}`` for clear; e.g. ``{"direction": "both", "delay_s": 0.05, "loss": 0.2,
    "for_s": 5.0}`` (the module docstring of :mod:`protocol.faults`).  Parses back to an
    equal LinkFaults.
    """
    if faults.is_clear():
        return {}
    full = faults.to_dict()
    if "direction" in full:
        out = _compact(full)
        out["direction"] = full["direction"]
    else:
        out = dict(
            (name, _compact(full[name]))
            for name in ("to_robot", "from_robot")
            if _compact(full[name])
        )
    if faults.for_s is not None:
        out["for_s"] = faults.for_s
    return out


def same_faults(reported, sent):
    """True when the fault map a robot reports means the same faults as ``sent``.

    Both are wire maps; a map that does not parse never matches.  A clear ``sent``
    matches a report of ``{}``.
    """
    try:
        a = LinkFaults.from_dict(reported) if reported else CLEAR_LINK
        b = LinkFaults.from_dict(sent) if sent else CLEAR_LINK
    except ConfigError:
        return False
    if a.is_clear() and b.is_clear():
        return True
    return a == b


def _ms(seconds):
    return "%g ms" % round(seconds * 1000.0, 3) if seconds < 1.0 else "%g s" % seconds


def _pct(fraction):
    return "%g%%" % round(fraction * 100.0, 4)


def _describe_spec(spec):
    parts = []
    if spec.partition:
        parts.append("partition")
    if spec.delay_s:
        parts.append("delay %s" % _ms(spec.delay_s))
    if spec.jitter_s:
        parts.append("jitter %s" % _ms(spec.jitter_s))
    if spec.loss:
        parts.append(
            "loss %s" % _pct(spec.loss)
            + (" (bursts of %g)" % spec.burst_len if spec.burst_len is not None else "")
        )
    if spec.duplicate:
        parts.append("duplicate %s" % _pct(spec.duplicate))
    if spec.reorder:
        parts.append("reorder %s by %s" % (_pct(spec.reorder), _ms(spec.reorder_delay_s)))
    if spec.rate_limit_hz is not None:
        parts.append("rate limit %g Hz" % spec.rate_limit_hz)
    return ", ".join(parts) or "clear"


def describe(spec):
    """One human line for a wire fault map: ``"both: delay 20 ms, loss 30%; for 3 s"``.

    ``{}`` is ``"clear"``; a map that does not parse is shown raw with the reason.
    """
    if not spec:
        return "clear"
    try:
        faults = LinkFaults.from_dict(spec)
    except ConfigError as exc:
        return "unreadable %r (%s)" % (spec, exc)
    if faults.is_clear():
        return "clear"
    if faults.to_robot == faults.from_robot:
        text = "both: " + _describe_spec(faults.to_robot)
    else:
        text = "; ".join(
            "%s: %s" % (name, _describe_spec(faults.spec(name)))
            for name in ("to_robot", "from_robot")
            if not faults.spec(name).is_clear()
        )
    if faults.for_s is not None:
        text += "; for %s" % _ms(faults.for_s)
    return text


def fault_message(robot_id, spec, seq, t_s):
    """The encoded :class:`~protocol.messages.Fault` frame for ``robot_id`` (bytes)."""
    return codec.encode(
        Fault(
            id=keys.validate_id(robot_id), seq=int(seq) % SEQ_LIMIT, t=float(t_s), spec=dict(spec)
        )
    )


def put_fault(session, cluster, robot_id, spec):
    """Publish ``spec`` as ``robot_id``'s fault frame on an open zenoh ``session`` with the
    fault channel's QoS (no confirmation; ``seq`` from the wall clock in microseconds, like
    the tool's)."""
    from protocol.link import FAULT
    from protocol.zenoh_link import QOS

    session.put(
        keys.fault_key(cluster, robot_id),
        fault_message(robot_id, spec, wall_clock_seq(), time.monotonic()),
        **QOS[FAULT].put_options(),
    )
