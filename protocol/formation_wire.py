"""Formation requests on the wire: the few lines between a link's raw requests and the
coordinator, and between a tool and its request (host side; pure, no zenoh, no clock).

The coordinator's loop serves the requests that :meth:`CoordinatorLink.formation_requests
<protocol.link.CoordinatorLink.formation_requests>` hands it::

    for payload, reply in link.formation_requests():
        request, error = read_request(payload)
        ok, reason = request is not None, error
        if request is not None and request.set:
            try:
                apply(request.set, request.over_s)        # the coordinator's own change
            except ValueError as exc:                      # FormationError, ConfigError
                ok, reason = False, str(exc)
        reply(reply_payload(coordinator_id, now_s, request, ok, reason, view_after()))

A tool builds the request with :func:`request_payload` and reads the answer with
:func:`read_reply`.
"""

import math
from collections.abc import Sequence
from typing import NamedTuple

from protocol import codec
from protocol.errors import DecodeError
from protocol.messages import (
    MAX_REASON_LEN,
    MAX_STATUS_ROBOTS,
    FormationReply,
    FormationRequest,
)

__all__ = [
    "FormationView",
    "read_request",
    "reply_payload",
    "request_payload",
    "read_reply",
]

_ELLIPSIS = "..."


class FormationView(NamedTuple):
    """What a reply reports besides ok/reason: ``mode`` (str), ``names`` (the cluster's
    ``n_pose`` variable names), ``reference`` (values now, m or rad), ``targets`` (values
    when every transition has ended), ``members`` (robot ids in slot order),
    ``time_scale`` (in [0, 1]).  Sequences of any kind (numpy arrays included)."""

    mode: str
    names: Sequence[str]
    reference: Sequence[float]
    targets: Sequence[float]
    members: Sequence[str]
    time_scale: float


def read_request(payload):
    """Decode a request's ``payload`` (bytes).

    Returns ``(request, "")`` with a :class:`~protocol.messages.FormationRequest`, or
    ``(None, reason)`` with a one-line reason (str) when the payload is not a valid
    request (that reason is what to reply).  Never raises.
    """
    try:
        return codec.decode(payload, expected_kind=FormationRequest.KIND), ""
    except DecodeError as exc:
        return None, "bad formation request: %s" % exc


def _clip_reason(reason):
    reason = " ".join(str(reason).split())  # one line
    if len(reason) > MAX_REASON_LEN:
        reason = reason[: MAX_REASON_LEN - len(_ELLIPSIS)] + _ELLIPSIS
    return reason


def reply_payload(coordinator_id, t_s, request, ok, reason, view):
    """The encoded :class:`~protocol.messages.FormationReply` (bytes) answering ``request``.

    ``coordinator_id`` (str) and ``t_s`` (float, s: the coordinator's clock) as in its
    status; ``request`` the decoded request (its ``seq`` is the reply's; None for an
    undecodable one: seq 0); ``ok`` (bool); ``reason`` (str; made one line and cut to 256
    characters; ignored when ok and empty); ``view`` a :class:`FormationView` (numbers
    converted to float, the time scale clamped to [0, 1]).  Raises EncodeError only for a
    view that breaks the protocol's limits (a non-finite number, more than 256 names,
    reference or targets not one per name).
    """
    reference = [float(x) for x in view.reference]
    targets = [float(x) for x in view.targets]
    scale = float(view.time_scale)
    if math.isfinite(scale):
        scale = min(max(scale, 0.0), 1.0)
    msg = FormationReply(
        id=coordinator_id,
        seq=0 if request is None else int(request.seq),
        t=float(t_s),
        ok=bool(ok),
        reason=_clip_reason(reason),
        mode=str(view.mode),
        names=[str(n) for n in view.names],
        reference=reference,
        targets=targets,
        members=[str(m) for m in view.members][:MAX_STATUS_ROBOTS],
        time_scale=scale,
    )
    return codec.encode(msg)


def request_payload(operator_id, seq, t_s, values=None, over_s=0.0):
    """The encoded :class:`~protocol.messages.FormationRequest` (bytes).

    ``operator_id`` (str: the operator's name), ``seq`` (int), ``t_s`` (float, s: the
    operator's clock), ``values`` (mapping name -> final value, m or rad; None or empty:
    ``show``), ``over_s`` (float, s, in [0, 600]; 0: the coordinator's default).
    Raises EncodeError naming the field when a value breaks the limits (at most 64
    entries, names of 1..64 characters, finite values).
    """
    values = dict(values or {})
    return codec.encode(
        FormationRequest(
            id=operator_id, seq=int(seq), t=float(t_s), set=values, over_s=float(over_s)
        )
    )


def read_reply(payload):
    """Decode a reply's ``payload`` (bytes) into a
    :class:`~protocol.messages.FormationReply`; raises DecodeError when it is not one."""
    return codec.decode(payload, expected_kind=FormationReply.KIND)
