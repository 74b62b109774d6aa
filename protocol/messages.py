"""Wire message types of the clusterspace protocol (schema version 1).

Each message is an immutable :func:`collections.namedtuple` subclass with a ``KIND``
class attribute (the ``kind`` field on the wire).  Constructing one does **not**
validate it (that would cost time in every loop); :func:`protocol.codec.encode`
validates before anything reaches the wire, :func:`protocol.codec.decode` validates
everything it returns, and :func:`protocol.codec.validate` can be called explicitly.

Common fields of every message:

* ``id``  -- sender id (robot id; for ``Status`` the coordinator id), ``[A-Za-z0-9_-]{1,32}``.
* ``seq`` -- per-sender, per-kind counter, int, ``0 <= seq < 2**53`` (:data:`SEQ_LIMIT`).
* ``t``   -- sender's monotonic clock in seconds (finite float).  Never compared across
  machines; receivers time everything by their own receive clock.

Vectors are lists of finite numbers (int or float, never bool) of exact length; the
decoder returns them as lists of float.  SI units everywhere, REP-103 frames (x forward,
y left, angles counter-clockwise positive).  See ``docs/protocol.md`` for the full
specification.

Value limits (checked by the codec in both directions; a value outside them is a
:class:`protocol.codec.OutOfRangeError`, a ``DecodeError`` naming the field).  They are
far beyond what any robot of this project does, so only nonsense is refused:

=====================================  ===============================================
``seq`` (every kind)                   ``0 <= seq < 2**53`` (:data:`SEQ_LIMIT`: exact in a
                                       float64 / JSON number; 2**53 us is year 2255, so
                                       wall-clock-microsecond seeds fit)
``State.cmd_seq``                      ``-1 <= cmd_seq < 2**53``
``Cmd.twist``, ``State.twist``         ``|v| <= 100 m/s`` (:data:`MAX_SPEED_MPS`),
                                       ``|w| <= 1000 rad/s`` (:data:`MAX_YAW_RATE_RADPS`)
``State.wheel_speeds``                 ``|left|, |right| <= 1000 rad/s``
                                       (:data:`MAX_WHEEL_SPEED_RADPS`)
``State.pose``                         ``|x|, |y| <= 1e6 m`` (:data:`MAX_POSITION_M`),
                                       ``-pi <= theta <= pi`` (wrapped heading; senders
                                       wrap to (-pi, pi], -pi is tolerated)
``Cmd.ttl_s``                          ``0 < ttl_s <= 10 s`` (:data:`MAX_TTL_S`)
``Info.wheel_radius_m``                ``0 < r <= 10 m`` (:data:`MAX_WHEEL_RADIUS_M`)
``Info.wheel_separation_m``            ``0 < b <= 100 m`` (:data:`MAX_WHEEL_SEPARATION_M`)
``Info.max_wheel_speed_radps``         ``0 < w <= 1000 rad/s``
``Info`` optional ``body_radius_m``    ``0 < r <= 10 m`` (:data:`MAX_BODY_RADIUS_M`)
``t`` and every other number           finite (NaN and +-inf are refused everywhere)
``Status.robots[<id>]`` str values     at most 256 characters (:data:`MAX_ROBOT_STR_LEN`)
``FormationRequest.set``               at most 64 entries (:data:`MAX_FORMATION_ENTRIES`),
                                       names of 1..64 characters, finite values
``FormationRequest.over_s``            ``0 <= over_s <= 600 s`` (:data:`MAX_FORMATION_OVER_S`)
``FormationReply.reason``              at most 256 characters (:data:`MAX_REASON_LEN`)
``FormationReply.time_scale``          ``0 <= time_scale <= 1`` (:data:`MAX_TIME_SCALE`)
=====================================  ===============================================

Optional fields (additive evolution, ``docs/protocol.md`` section 5): fields added after
schema version 1 are *not* namedtuple fields (every frame must carry those, and old
decoders require exactly them); they travel next to them in the frame, are written by
``codec.encode(msg, extras={...})`` (left out when equal to their default, so such a frame
is byte for byte what an old sender sends), read by ``codec.decode(data, extras={})``
(the default when absent) and ignored by old decoders as unknown fields:

* ``cmd`` ``state_seq`` (int, ``-1 <= state_seq < 2**53``, default ``-1``): the ``seq``
  of the newest ``state`` of this robot that the coordinator had when it computed the
  command; ``-1``: none (e.g. a stop sent before any state).  The agent matches it with
  the local publish time of that state to measure the distributed loop's latency
  (state published -> command computed from it applied), with one clock.

Status of a big cluster: ``Status.robots`` carries at most :data:`MAX_STATUS_ROBOTS`
(256) entries and a frame at most 64 KiB, so a coordinator of more robots sends the
entries of the robots that are *not ok* first (then the others, in cluster order) up to
its per-status limit, and the whole cluster's figures in ``Status.robots["_cluster"]``
(see :data:`STATUS_SUMMARY_KEY`; a reserved id: never name a robot so).

Brick-side module: Python 3.5 compatible, standard library only.
"""

import collections
import time

__all__ = [
    "SCHEMA_VERSION",
    "KINDS",
    "MESSAGE_TYPES",
    "FLAG_WATCHDOG",
    "FLAG_SATURATED",
    "KNOWN_FLAGS",
    "MAX_FLAGS",
    "MAX_FLAG_LEN",
    "MAX_TEXT_LEN",
    "MAX_SPEC_ENTRIES",
    "MAX_SPEC_KEY_LEN",
    "MAX_SPEC_STR_LEN",
    "MAX_STATUS_DIMS",
    "MAX_STATUS_ROBOTS",
    "MAX_ROBOT_ENTRIES",
    "MAX_ROBOT_LIST_LEN",
    "MAX_ROBOT_STR_LEN",
    "SEQ_LIMIT",
    "MAX_SPEED_MPS",
    "MAX_YAW_RATE_RADPS",
    "MAX_WHEEL_SPEED_RADPS",
    "MAX_POSITION_M",
    "MAX_TTL_S",
    "MAX_WHEEL_RADIUS_M",
    "MAX_BODY_RADIUS_M",
    "MAX_WHEEL_SEPARATION_M",
    "STATUS_SUMMARY_KEY",
    "MAX_FORMATION_ENTRIES",
    "MAX_FORMATION_OVER_S",
    "MAX_REASON_LEN",
    "MAX_TIME_SCALE",
    "State",
    "Cmd",
    "Info",
    "Fault",
    "Status",
    "FormationRequest",
    "FormationReply",
]

SCHEMA_VERSION = 1

#: ``seq`` and ``cmd_seq`` are below this bound: every such int is exact as a float64
#: (JSON, Foxglove), and a seed of wall-clock microseconds stays below it until 2255.
#: A larger ``seq`` is refused as nonsense: accepted, it would make every later frame
#: of its sender look stale.
SEQ_LIMIT = 2**53


def wall_clock_seq(now_s=None):
    """A ``seq`` seed from the wall clock: microseconds since the Unix epoch at ``now_s``
    (s; default ``time.time()``), below :data:`SEQ_LIMIT`.  What a live coordinator, agent
    and tool start their numbering at, so that a restarted sender's frames are newer
    than its previous incarnation's (docs/protocol.md "Command order")."""
    if now_s is None:
        now_s = time.time()
    return int(now_s * 1e6) % SEQ_LIMIT


# Value limits (checked by the codec in both directions, see the module docstring).
MAX_SPEED_MPS = 100.0  # |v| of Cmd.twist and State.twist, m/s
MAX_YAW_RATE_RADPS = 1000.0  # |w| of Cmd.twist and State.twist, rad/s
MAX_WHEEL_SPEED_RADPS = 1000.0  # |State.wheel_speeds|, Info.max_wheel_speed_radps, rad/s
MAX_POSITION_M = 1.0e6  # |x|, |y| of State.pose, m (theta: |theta| <= pi)
MAX_TTL_S = 10.0  # Cmd.ttl_s in (0, MAX_TTL_S], s
MAX_WHEEL_RADIUS_M = 10.0  # Info.wheel_radius_m in (0, MAX_WHEEL_RADIUS_M], m
MAX_WHEEL_SEPARATION_M = 100.0  # Info.wheel_separation_m in (0, ...], m
MAX_BODY_RADIUS_M = 10.0  # Info's optional body_radius_m in (0, ...], m

#: Known ``State.flags`` (unknown flags are allowed and passed through).
FLAG_WATCHDOG = "watchdog"  # no fresh command: the agent is stopping / stopped the robot
FLAG_SATURATED = "saturated"  # a wheel speed set-point was clipped to the motor limit
KNOWN_FLAGS = (FLAG_WATCHDOG, FLAG_SATURATED)

# Schema size limits (checked by the codec in both directions).
MAX_FLAGS = 16  # State.flags entries
MAX_FLAG_LEN = 32  # characters per flag (1..32)
MAX_TEXT_LEN = 64  # Info.backend, Info.version, Status.mode, Status.names items
MAX_SPEC_ENTRIES = 32  # Fault.spec / Info.fault entries
MAX_SPEC_KEY_LEN = 64  # characters per spec key (1..64)
MAX_SPEC_STR_LEN = 256  # characters per str spec value
MAX_STATUS_DIMS = 256  # Status.names / cluster / reference / error length
MAX_STATUS_ROBOTS = 256  # Status.robots entries
MAX_ROBOT_ENTRIES = 32  # entries of one Status.robots[<id>] map
MAX_ROBOT_LIST_LEN = 32  # items of a list value inside a Status.robots[<id>] map
MAX_ROBOT_STR_LEN = 256  # characters of a str value (or list item) in that map
MAX_FORMATION_ENTRIES = 64  # FormationRequest.set entries (names of 1..MAX_TEXT_LEN chars)
MAX_FORMATION_OVER_S = 600.0  # FormationRequest.over_s in [0, MAX_FORMATION_OVER_S], s
MAX_REASON_LEN = 256  # characters of FormationReply.reason (0..256)
MAX_TIME_SCALE = 1.0  # FormationReply.time_scale in [0, MAX_TIME_SCALE]

#: ``Status.robots`` key of the whole-cluster summary entry a coordinator sends when
#: the cluster is too big for one entry per robot (module docstring); reserved, never a
#: robot id.
STATUS_SUMMARY_KEY = "_cluster"


class State(collections.namedtuple("State", "id seq t pose twist wheel_speeds cmd_seq flags")):
    """Robot state, agent -> all, on ``cs/<cluster>/robot/<id>/state`` (best effort).

    * ``id`` (str): robot id.  ``seq`` (int): state counter.  ``t`` (float, s): agent clock.
    * ``pose`` ``[x_m, y_m, theta_rad]``: odometry pose in the robot's odometry frame,
      ``theta_rad`` wrapped to (-pi, pi]; ``|x_m|, |y_m| <= 1e6``, ``|theta_rad| <= pi``.
      On the ``truth`` key: the ground-truth pose, heading wrapped the same way.
    * ``twist`` ``[v_mps, w_radps]``: measured forward speed (m/s) and yaw rate (rad/s),
      ``|v| <= 100``, ``|w| <= 1000``.
    * ``wheel_speeds`` ``[left_radps, right_radps]``: measured wheel speeds (rad/s),
      each ``|.| <= 1000``.
    * ``cmd_seq`` (int): ``seq`` of the last command applied, ``-1`` if none yet;
      ``-1 <= cmd_seq < 2**53``.
    * ``flags`` (list of str): at most 16 flags of 1..32 characters; known ones are
      ``"watchdog"`` and ``"saturated"``, unknown ones are allowed.
    """

    __slots__ = ()
    KIND = "state"


class Cmd(collections.namedtuple("Cmd", "id seq t twist ttl_s")):
    """Velocity command, coordinator -> one robot, on ``cs/<cluster>/robot/<id>/cmd``.

    * ``id`` (str): id of the robot the command is for.  ``seq`` (int): command counter;
      the agent drops commands whose ``seq`` is not greater than the last applied one.
      ``t`` (float, s): coordinator clock.
    * ``twist`` ``[v_mps, w_radps]``: commanded forward speed (m/s) and yaw rate (rad/s),
      ``|v| <= 100 m/s``, ``|w| <= 1000 rad/s`` (the agent saturates its wheels far
      below; a command beyond these is nonsense and refused, never clipped).
    * ``ttl_s`` (float, ``0 < ttl_s <= 10``, s): how long after its *local receive time*
      the agent may obey the command (the agent uses ``min(ttl_s, cmd_timeout_s)``).

    Optional on the wire (not a namedtuple field; see the module docstring):
    ``state_seq`` (int, default -1), the ``seq`` of the robot's newest state the
    command was computed from.
    """

    __slots__ = ()
    KIND = "cmd"


class Info(
    collections.namedtuple(
        "Info",
        "id seq t backend version wheel_radius_m wheel_separation_m max_wheel_speed_radps fault",
    )
):
    """Robot description, reply of the ``cs/<cluster>/robot/<id>/info`` queryable.

    * ``backend`` (str, 1..64 chars): hardware backend (e.g. ``"ev3dev"``, ``"sim"``).
    * ``version`` (str, 1..64 chars): agent software version.
    * ``wheel_radius_m`` (float in (0, 10], m), ``wheel_separation_m`` (float in
      (0, 100], m: track width), ``max_wheel_speed_radps`` (float in (0, 1000], rad/s).
    * ``fault`` (dict): the fault spec currently active on the robot's link (same rules
      as :attr:`Fault.spec`), ``{}`` when none.
    """

    __slots__ = ()
    KIND = "info"


class Fault(collections.namedtuple("Fault", "id seq t spec")):
    """Runtime fault injection, tool -> one robot, on ``cs/<cluster>/robot/<id>/fault``.

    * ``id`` (str): id of the robot whose link gets the fault.
    * ``spec`` (dict): at most 32 entries, keys str of 1..64 characters, values
      finite number, bool, str (<= 256 characters) or None.  Its meaning is defined by
      the fault model, not by the protocol; ``{}`` clears all faults.
    """

    __slots__ = ()
    KIND = "fault"


class Status(
    collections.namedtuple("Status", "id seq t mode names cluster reference error robots")
):
    """Cluster status, coordinator -> all, on ``cs/<cluster>/status``.

    * ``id`` (str): coordinator id.  ``t`` (float, s): coordinator clock.
    * ``mode`` (str, 1..64 chars): e.g. ``"waiting"``, ``"running"``, ``"degraded"``,
      ``"stopped"``.
    * ``names`` (list of str, 1..64 chars each, at most 256): names of the cluster-space
      variables, e.g. ``["x_c", "y_c", "theta_c", "phi1", "phi2", "p", "q"]``.
    * ``cluster``, ``reference``, ``error`` (lists of float, same length as ``names``):
      cluster state, reference and tracking error as computed by the coordinator, each
      component in its SI unit (m or rad).
    * ``robots`` (dict): robot id -> small map (str keys, at most 32 entries; values
      finite number, bool, str of at most 256 characters, None or a list of at most 32
      such scalars), e.g.
      ``{"r1": {"age_s": 0.02, "flags": []}}``.  The keys a coordinator sends are listed
      in ``docs/protocol.md``; a receiver treats every one as optional (older
      coordinators send fewer).  Among them ``safety`` (bool): the coordinator's safety
      filter changed this robot's command at its newest tick; absent (older
      coordinators): read it as False.
    """

    __slots__ = ()
    KIND = "status"


class FormationRequest(collections.namedtuple("FormationRequest", "id seq t set over_s")):
    """A live formation change (or a question), operator -> coordinator: the payload of a
    query on ``cs/<cluster>/formation``; the coordinator answers with a
    :class:`FormationReply`.

    * ``id`` (str): the operator's name (e.g. the tool identity ``operator``).
      ``seq`` (int): the operator's request counter.  ``t`` (float, s): operator clock.
    * ``set`` (dict): cluster variable name (str of 1..64 characters) -> its new final
      value (finite number, SI unit of the variable: m or rad), at most 64 entries; only
      shape variables and the heading ``Q_c`` can be set (the coordinator refuses the
      others, with the reason).  ``{}``: change nothing, just report (``show``).
    * ``over_s`` (float, ``0 <= over_s <= 600``, s): how long the change takes (a
      quintic from the values now to the targets); 0: the coordinator's default.
    """

    __slots__ = ()
    KIND = "formation_request"


class FormationReply(
    collections.namedtuple(
        "FormationReply",
        "id seq t ok reason mode names reference targets members time_scale",
    )
):
    """The coordinator's answer to a :class:`FormationRequest` (the query's reply).

    * ``id`` (str): coordinator id.  ``seq`` (int): the ``seq`` of the request answered
      (0 when the request could not be decoded).  ``t`` (float, s): coordinator clock.
    * ``ok`` (bool): True when the change was accepted (or the request only asked);
      ``reason`` (str, at most 256 characters, ``""`` when ok): why it was refused.
    * ``mode`` (str, 1..64 chars): the coordinator's mode (as ``Status.mode``).
    * ``names`` (list of str, 1..64 chars each, at most 256): the current cluster's
      ``n_pose`` variable names (pose, then shape), e.g. ``["x_c", "y_c", "Q_c", "d_c"]``.
    * ``reference`` (list of float, one per name): the reference now (m or rad).
    * ``targets`` (list of float, one per name): the reference's values once every
      transition in progress has ended (m or rad; pose entries at that end time).
    * ``members`` (list of robot ids, at most 256): the robots in the formation, in slot
      order (robot 1 of the cluster first).
    * ``time_scale`` (float, ``0 <= time_scale <= 1``): the reference's time scale now
      (1: full speed).
    """

    __slots__ = ()
    KIND = "formation_reply"


#: Message class by wire ``kind``.
MESSAGE_TYPES = collections.OrderedDict(
    (cls.KIND, cls) for cls in (State, Cmd, Info, Fault, Status, FormationRequest, FormationReply)
)

#: All wire kinds, in a fixed order.
KINDS = tuple(MESSAGE_TYPES)
