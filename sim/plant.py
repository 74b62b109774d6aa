"""One simulated EV3 robot: rigid body, two EV3 large motors, gear play, encoders.

Conventions (SI, REP-103): the pose ``(x_m, y_m, theta_rad)`` is that of the wheel-axle
midpoint; wheel angles and speeds are positive when the wheel drives the robot forward;
duty cycles are percent in -100..100, positive forward (the ev3dev backend owns polarity).

Model (all per robot, every parameter in :class:`PlantParams`)
-------------------------------------------------------------
**Body.**  The reduced non-holonomic model of :mod:`coordinator.dynamics` (thesis eq. 2.8
with errata 2-4 of docs/architecture.md §16), written in wheel coordinates
``omega = [omega_l, omega_r]`` (rad/s) with ``V = [v, w] = K omega``,
``K = [[rho_l/2, rho_r/2], [-rho_l/b, rho_r/b]]``::

    (K^T diag(m, I + m d^2) K + J_engaged) omega_dot = tau_wheels - E_w(V) + K^T [F_ext, T_ext]
    E_w = K^T [-m d w^2, m d v w]

``rho_i = wheel_radius_m * (1 - slip_i)``: the kinematic wheel slip (a fraction of every
wheel turn that does not move the contact point) changes the body's motion, never the
encoder.  It acts as a smaller wheel (more thrust per torque, no power lost in the slip):
a model of odometry error, not of traction loss.  ``J_engaged`` adds the motor's rotor
inertia (reflected at the output shaft) to each wheel whose gear is in contact.

**Motor (EV3 large motor, per wheel).**  Output-shaft torque of a DC motor behind an
H-bridge, with the rotor speed ``omega_m``::

    tau_em = scale * stall_torque_nm * duty / 100 - damping * omega_m
    damping = stall_torque_nm / no_load_speed_radps        (back-EMF, N m s/rad)
    J_m     = time_constant_s * damping                    (free-shaft time constant)

At exactly zero duty (after the ev3dev-style rounding to whole percent) the driver brakes:
the damping becomes ``J_m / brake_time_constant_s``, so the wheel stops abruptly (thesis
§4.3, "practical issues").  Friction: ``friction_nm * tanh(omega_m / friction_smoothing_radps)``
in the gear train and ``rolling_resistance_nm * tanh(omega / ...)`` at the wheel.  With the
defaults the loaded top speed at 100 % duty is ~16 rad/s (EV3: 15.7-16.5 rad/s).

**Gear play.**  Between the encoder (motor side) and the wheel there is a play of
``backlash_rad``.  ``gap = theta_motor - theta_wheel`` lies in ``[-h, h]``, ``h = backlash_rad/2``.
A wheel is *engaged* on side ``s = +1`` (``gap = +h``) or ``s = -1`` while the gear transmits
torque into that side; then ``omega_m = omega``.  When the transmitted torque
``tau_em - friction - J_m omega_dot`` changes sign the gear separates: the motor turns through
the play on its own inertia while the wheel gets no motor torque (the encoder moves, the
wheel does not).  Reaching the other side is a plastic impact that conserves the generalised
momentum of motor and body.  Mode changes are resolved at the physics step (1 ms); within a
step the dynamics are smooth and integrated with classical fixed-step RK4.

**Closed-form spans.**  Where the model is linear - both gears engaged, the robot free, no
centre-of-mass offset or external force, both wheels outside the friction band (there
``tanh`` is exactly +-1 in double precision) - the plant jumps up to ten physics steps at
once by the exact solution of the wheel dynamics (two real modes) and a Gauss-Legendre
quadrature of the pose; bounds proven before each span keep it from jumping over a gear
separation or into the friction band (:meth:`RobotPlant._exact_steps`).  The steps it
lands on are the same 1 ms grid; ``RobotPlant(..., exact=False)`` uses RK4 throughout.

**Sensors.**  The encoder reads the motor-side angle ``theta_wheel + gap``, quantised to
``encoder_resolution_rad`` (1 degree); the speed reading is the motor speed plus optional
Gaussian noise, quantised to ``speed_resolution_radps`` (ev3dev reports counts/s).

**Disturbances.**  :class:`~sim.disturbances.Disturbance` windows add a forward force (body
frame), a world-frame force and a yaw torque, or *hold* the robot still (wheels blocked, the
motors stall against them).

Pure state + time arguments: no clock, no I/O.  Scalar ``math`` in the inner loop.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from coordinator.dynamics import RobotParams
from protocol import ev3
from protocol.errors import ConfigError
from protocol.params import declared, param, parse, validate

__all__ = [
    "NX",
    "PlantParams",
    "RobotPlant",
    "plant_rhs",
    "torque_rhs",
]

#: State layout of :class:`RobotPlant` (and :func:`plant_rhs`): pose, wheel speeds, wheel
#: angles, motor speeds, gear gaps.
STATE_NAMES = (
    "x_m",
    "y_m",
    "theta_rad",
    "omega_left_radps",
    "omega_right_radps",
    "wheel_left_rad",
    "wheel_right_rad",
    "motor_left_radps",
    "motor_right_radps",
    "gap_left_rad",
    "gap_right_rad",
)
NX = len(STATE_NAMES)

_DEG = math.pi / 180.0
_INF = math.inf


def _brake_not_weaker(p: Any) -> str | None:
    if p.brake_time_constant_s > p.time_constant_s:
        return (
            "brake_time_constant_s (%r) must not exceed time_constant_s (%r): braking "
            "cannot be weaker than the back-EMF" % (p.brake_time_constant_s, p.time_constant_s)
        )
    return None


@declared(where="[plant]", check=_brake_not_weaker)
@dataclass(frozen=True)
class PlantParams(RobotParams):
    """Every physical parameter of one simulated robot (SI units, validated, frozen).

    The body fields (``mass_kg``, ``inertia_kgm2``, ``com_offset_m``, ``wheel_radius_m``,
    ``wheel_separation_m``) are :class:`coordinator.dynamics.RobotParams`'s declaration,
    extended here by the motor (EV3 large motor, at the output shaft; both wheels alike
    unless scaled), the drive train and sensors, and the integration step.  Each field is
    declared once with its default (the thesis's EV3 robot), unit, bounds and doc
    (``PlantParams.SCHEMA``; the table in ``docs/scenarios.md`` is generated from it).
    ``brake_time_constant_s`` must not exceed ``time_constant_s``.
    """

    no_load_speed_radps: float = param(
        ev3.NO_LOAD_SPEED_RADPS,
        "back-EMF speed at 100 % duty (9 V), zero torque",
        unit="rad/s",
        greater_than=0.0,
    )
    stall_torque_nm: float = param(
        0.4, "torque at 100 % duty and zero speed (output shaft)", unit="N m", greater_than=0.0
    )
    time_constant_s: float = param(
        0.05,
        "free-shaft mechanical time constant J_m / damping; sets the rotor inertia",
        unit="s",
        greater_than=0.0,
    )
    friction_nm: float = param(0.02, "Coulomb friction of the gear train", unit="N m", minimum=0.0)
    rolling_resistance_nm: float = param(
        0.004, "rolling resistance per wheel, on the ground", unit="N m", minimum=0.0
    )
    friction_smoothing_radps: float = param(
        0.05, "width of the tanh that smooths Coulomb friction", unit="rad/s", greater_than=0.0
    )
    brake_time_constant_s: float = param(
        0.005,
        "free-shaft time constant at zero duty: abrupt braking (<= time_constant_s)",
        unit="s",
        greater_than=0.0,
    )
    left_torque_scale: float = param(1.0, "left motor strength (battery, wear)", greater_than=0.0)
    right_torque_scale: float = param(1.0, "right motor strength (battery, wear)", greater_than=0.0)
    backlash_rad: float = param(
        3.0 * _DEG,
        "gear play between encoder and wheel (3 degrees; 0 = rigid)",
        unit="rad",
        minimum=0.0,
        maximum=0.5,
    )
    encoder_resolution_rad: float = param(
        1.0 * _DEG, "encoder quantisation (1 degree; 0 = none)", unit="rad", minimum=0.0
    )
    speed_resolution_radps: float = param(
        1.0 * _DEG,
        "speed reading quantisation (1 degree/s: ev3dev reports counts/s; 0 = none)",
        unit="rad/s",
        minimum=0.0,
    )
    speed_noise_radps: float = param(
        0.0, "standard deviation of the speed reading's noise", unit="rad/s", minimum=0.0
    )
    left_slip: float = param(
        0.0,
        "fraction of each left wheel turn that does not move the robot (kinematic slip)",
        minimum=0.0,
        maximum=0.49,
    )
    right_slip: float = param(
        0.0,
        "fraction of each right wheel turn that does not move the robot (kinematic slip)",
        minimum=0.0,
        maximum=0.49,
    )
    duty_resolution_pct: float = param(
        1.0,
        "duty rounding (ev3dev takes whole percent; 0 = none)",
        unit="%",
        minimum=0.0,
        maximum=100.0,
    )
    physics_rate_hz: float = param(
        1000.0,
        "fixed physics step rate (RK4 steps; closed-form spans land on the same grid)",
        unit="Hz",
        minimum=10.0,
        maximum=1.0e6,
    )

    def __post_init__(self) -> None:
        validate(self)

    # -- derived quantities ------------------------------------------------------------------
    @property
    def damping_nms(self) -> float:
        """Back-EMF damping ``stall / no_load`` (N m s/rad) at the output shaft."""
        return self.stall_torque_nm / self.no_load_speed_radps

    @property
    def rotor_inertia_kgm2(self) -> float:
        """Motor rotor inertia reflected at the output shaft, ``time_constant * damping``."""
        return self.time_constant_s * self.damping_nms

    @property
    def brake_damping_nms(self) -> float:
        """Damping at zero duty, ``J_m / brake_time_constant_s`` (N m s/rad)."""
        return self.rotor_inertia_kgm2 / self.brake_time_constant_s

    @property
    def body(self) -> RobotParams:
        """The rigid-body part as :class:`coordinator.dynamics.RobotParams`."""
        return RobotParams(
            mass_kg=self.mass_kg,
            inertia_kgm2=self.inertia_kgm2,
            com_offset_m=self.com_offset_m,
            wheel_radius_m=self.wheel_radius_m,
            wheel_separation_m=self.wheel_separation_m,
        )

    @property
    def step_s(self) -> float:
        """Physics step (s)."""
        return 1.0 / self.physics_rate_hz

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """Names of every parameter (the keys a scenario's ``[[robots]]`` table may override)."""
        return cls.SCHEMA.keys()

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], where: str = "plant") -> PlantParams:
        """Build from a table (TOML values); errors name the key and ``where``.

        Unknown keys: ``unknown key 'mass' in robot r2 (known: ...)``; bad values:
        ``robot r2.mass_kg must be > 0, got -1``.
        """
        return parse(cls, values, where)


def _constants(p: PlantParams) -> tuple:
    rho = p.wheel_radius_m
    rl = rho * (1.0 - p.left_slip)
    rr = rho * (1.0 - p.right_slip)
    b = p.wheel_separation_m
    m, d = p.mass_kg, p.com_offset_m
    i_ax = p.inertia_kgm2 + m * d * d
    # wheel-space inertia K^T diag(m, I') K
    h11 = m * rl * rl / 4.0 + i_ax * rl * rl / (b * b)
    h22 = m * rr * rr / 4.0 + i_ax * rr * rr / (b * b)
    h12 = m * rl * rr / 4.0 - i_ax * rl * rr / (b * b)
    return (
        rl,
        rr,
        b,
        m,
        d,
        h11,
        h22,
        h12,
        p.rotor_inertia_kgm2,
        p.damping_nms,
        p.brake_damping_nms,
        p.stall_torque_nm * p.left_torque_scale / 100.0,
        p.stall_torque_nm * p.right_torque_scale / 100.0,
        p.friction_nm,
        p.rolling_resistance_nm,
        1.0 / p.friction_smoothing_radps,
    )


def plant_rhs(
    t_s: float,
    x: Sequence[float],
    u: Sequence[float],
    params: Any,
    contact: Sequence[int] = (1, 1),
    external: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    held: bool = False,
) -> list[float]:
    """Time derivative of the plant state (python-control style ``f(t, x, u, params)``).

    ``x``: the :data:`STATE_NAMES` vector (11 floats).  ``u = (duty_left_pct,
    duty_right_pct)`` as applied (already rounded).  ``params``: a :class:`PlantParams` or the
    tuple of its precomputed constants.  ``contact = (s_left, s_right)``: +1/-1 = the gear is
    engaged on that side, 0 = inside the play.  ``external = (force_body_n, force_x_n,
    force_y_n, torque_nm)`` acting on the robot.  ``held``: the robot is held still.
    Returns the 11 derivatives.  ``t_s`` is unused (the model is time invariant between
    input changes) and kept for the standard signature.
    """
    c = _constants(params) if isinstance(params, PlantParams) else params
    rl, rr, b, m, d, h11, h22, h12, jm, damp, brake, kl, kr, fric, roll, inv_s = c
    theta, wl, wr, ml, mr = x[2], x[3], x[4], x[7], x[8]
    du_l, du_r = u[0], u[1]
    sl, sr = contact[0], contact[1]
    damp_l = brake if du_l == 0.0 else damp
    damp_r = brake if du_r == 0.0 else damp
    if held:
        # body and wheels blocked; an engaged motor stalls, a free one turns in the play
        dml = 0.0 if sl else (kl * du_l - damp_l * ml - fric * math.tanh(ml * inv_s)) / jm
        dmr = 0.0 if sr else (kr * du_r - damp_r * mr - fric * math.tanh(mr * inv_s)) / jm
        return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, dml, dmr, 0.0 if sl else ml, 0.0 if sr else mr]
    v = 0.5 * (rl * wl + rr * wr)
    w = (rr * wr - rl * wl) / b
    f_ext = external[0] + external[1] * math.cos(theta) + external[2] * math.sin(theta)
    t_ext = external[3]
    # generalised forces on the wheels: rolling resistance, Coriolis/centripetal, external
    cor_f = m * d * w * w + f_ext
    cor_t = t_ext - m * d * v * w
    ql = 0.5 * rl * cor_f - rl / b * cor_t - roll * math.tanh(wl * inv_s)
    qr = 0.5 * rr * cor_f + rr / b * cor_t - roll * math.tanh(wr * inv_s)
    a11, a22 = h11, h22
    if sl:
        ql += kl * du_l - damp_l * wl - fric * math.tanh(wl * inv_s)
        a11 += jm
        dml = None
    else:
        dml = (kl * du_l - damp_l * ml - fric * math.tanh(ml * inv_s)) / jm
    if sr:
        qr += kr * du_r - damp_r * wr - fric * math.tanh(wr * inv_s)
        a22 += jm
        dmr = None
    else:
        dmr = (kr * du_r - damp_r * mr - fric * math.tanh(mr * inv_s)) / jm
    det = a11 * a22 - h12 * h12
    dwl = (a22 * ql - h12 * qr) / det
    dwr = (a11 * qr - h12 * ql) / det
    return [
        v * math.cos(theta),
        v * math.sin(theta),
        w,
        dwl,
        dwr,
        wl,
        wr,
        dwl if dml is None else dml,
        dwr if dmr is None else dmr,
        0.0 if sl else ml - wl,
        0.0 if sr else mr - wr,
    ]


def torque_rhs(
    t_s: float,
    x: Sequence[float],
    tau: Sequence[float],
    params: Any,
    external: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    held: bool = False,
) -> list[float]:
    """State derivative under **torque actuation**: wheel torques act on the body directly.

    The thesis's simulations drive the reduced model ``H V_dot + E = tau`` with the
    controller's torques; so does this: no motors, no gear play, no friction - only the body
    (``K^T diag(m, I + m d^2) K omega_dot = tau - E_w + K^T [F_ext, T_ext]``).  ``tau =
    (tau_left_nm, tau_right_nm)``; the motor-speed entries of the state follow the wheels
    and the gaps stay zero.  Arguments as :func:`plant_rhs`.
    """
    c = _constants(params) if isinstance(params, PlantParams) else params
    rl, rr, b, m, d, h11, h22, h12 = c[:8]
    if held:
        return [0.0] * NX
    theta, wl, wr = x[2], x[3], x[4]
    v = 0.5 * (rl * wl + rr * wr)
    w = (rr * wr - rl * wl) / b
    f = external[0] + external[1] * math.cos(theta) + external[2] * math.sin(theta)
    f += m * d * w * w
    t = external[3] - m * d * v * w
    ql = tau[0] + 0.5 * rl * f - rl / b * t
    qr = tau[1] + 0.5 * rr * f + rr / b * t
    det = h11 * h22 - h12 * h12
    dwl = (h22 * ql - h12 * qr) / det
    dwr = (h11 * qr - h12 * ql) / det
    return [v * math.cos(theta), v * math.sin(theta), w, dwl, dwr, wl, wr, dwl, dwr, 0.0, 0.0]


#: :meth:`RobotPlant._exact_steps` needs ``|omega| >= SATURATED * friction_smoothing_radps``:
#: from tanh(19.1) on, tanh is exactly 1.0 in double precision.
SATURATED = 20.0
#: longest span (physics steps) of one closed-form step, so the pose quadrature stays exact
EXACT_SPAN_STEPS = 10
#: 4-point Gauss-Legendre nodes and weights on [-1, 1]
_GAUSS4 = (
    (-0.8611363115940526, 0.3478548451374538),
    (-0.3399810435848563, 0.6521451548625461),
    (0.3399810435848563, 0.6521451548625461),
    (0.8611363115940526, 0.3478548451374538),
)


def _span_table(c: tuple, span_s: float, damp_left: float, damp_right: float):
    """Modes of the engaged wheel dynamics and their exponentials over one span.

    ``c``: the plant constants; ``span_s``: the span (s); ``damp_*``: each motor's damping
    (N m s/rad, back-EMF or brake).  ``A = -G diag(damp_left, damp_right)``, ``G`` the
    inverse of the engaged wheel-space inertia, has real eigenvalues (it is similar to a
    symmetric negative-definite matrix).  Returns ``(span_s, lambda_1, lambda_2, V (4
    entries, columns = eigenvectors), V^-1 (4), e^{lambda_k T} (2), (e^{lambda_k T}-1)/
    lambda_k (2), nodes)`` with ``nodes`` the Gauss-Legendre ``(t_j, weight_j,
    e^{lambda_k t_j}, (e^{lambda_k t_j}-1)/lambda_k)``, or False when the modes are
    degenerate (no coupling between the wheels, or a double eigenvalue).
    """
    h11, h22, h12, jm = c[5], c[6], c[7], c[8]
    a11, a22 = h11 + jm, h22 + jm
    det = a11 * a22 - h12 * h12
    g11, g22, g12 = a22 / det, a11 / det, -h12 / det
    m11, m12 = -g11 * damp_left, -g12 * damp_right
    m21, m22 = -g12 * damp_left, -g22 * damp_right
    half = 0.5 * (m11 + m22)
    delta = math.sqrt(max(0.0, 0.25 * (m11 - m22) ** 2 + m12 * m21))
    if abs(m12) < 1e-12 * (abs(m11) + abs(m22)) or delta < 1e-9 * abs(half):
        return False
    l1, l2 = half + delta, half - delta
    v11, v12, v21, v22 = m12, m12, l1 - m11, l2 - m11
    det_v = v11 * v22 - v12 * v21
    w11, w12, w21, w22 = v22 / det_v, -v12 / det_v, -v21 / det_v, v11 / det_v

    def grow(t):
        e_1, e_2 = math.exp(l1 * t), math.exp(l2 * t)
        return e_1, e_2, math.expm1(l1 * t) / l1, math.expm1(l2 * t) / l2

    e1, e2, i1, i2 = grow(span_s)
    nodes = []
    for xi, weight in _GAUSS4:
        t = 0.5 * span_s * (1.0 + xi)
        x1, x2, j1, j2 = grow(t)
        nodes.append((t, 0.5 * span_s * weight, x1, x2, j1, j2))
    return (span_s, l1, l2, v11, v12, v21, v22, w11, w12, w21, w22, e1, e2, i1, i2, tuple(nodes))


def _span_min(const: float, a: float, b: float, e1: float, e2: float) -> float:
    """A lower bound of ``const + a e^{lambda_1 t} + b e^{lambda_2 t}`` for ``t`` in
    ``[0, T]`` (both ``lambda < 0``; ``e1``, ``e2`` = ``e^{lambda_k T}``): each mode term is
    monotonic, so it lies between its value at 0 and at ``T``."""
    return const + (a if a < 0.0 else a * e1) + (b if b < 0.0 else b * e2)


class RobotPlant:
    """A simulated robot advanced in fixed steps of ``params.step_s`` (RK4, or closed form).

    ``RobotPlant(params, pose=(x_m, y_m, theta_rad), seed=None, disturbances=())``.
    Drive it with :meth:`set_duty` and :meth:`advance_to`; read :meth:`encoders`,
    :meth:`speeds`, :attr:`pose`.  ``seed`` seeds the speed-reading noise.  Disturbances are
    objects with ``start_s``, ``end_s``, ``hold`` (bool) and ``external`` (the 4-tuple of
    :func:`plant_rhs`), e.g. :class:`sim.disturbances.Disturbance`.  ``exact`` (default
    True): take closed-form spans where the model is linear (module docstring).
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        pose: Sequence[float] = (0.0, 0.0, 0.0),
        seed: Any = None,
        disturbances: Iterable[Any] = (),
        exact: bool = True,
    ) -> None:
        self.params = PlantParams() if params is None else params
        if not isinstance(self.params, PlantParams):
            raise TypeError("params must be a PlantParams, got %r" % (type(self.params).__name__,))
        try:
            x0, y0, q0 = (float(v) for v in pose)
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                "pose must be three numbers (x_m, y_m, theta_rad), got %r" % (pose,)
            ) from exc
        if not all(math.isfinite(v) for v in (x0, y0, q0)):
            raise ConfigError("pose must be finite, got %r" % (pose,))
        self._c = _constants(self.params)
        self.dt_s = self.params.step_s
        self.half_play_rad = 0.5 * self.params.backlash_rad
        self.x = [x0, y0, q0] + [0.0] * (NX - 3)
        # with no play the gear is always in contact; otherwise start in the middle of it
        rigid = self.half_play_rad == 0.0
        self.contact = [1, 1] if rigid else [0, 0]
        self._rigid = rigid
        self.duty_pct = (0.0, 0.0)
        #: "duty" (the motors turn duty into torque) or "torque" (set_wheel_torque was called:
        #: the controller's torques act on the body directly, motors bypassed)
        self.actuation = "duty"
        self.torque_nm = (0.0, 0.0)
        self.t_s = 0.0
        self.steps = 0
        self._rng = random.Random(seed)
        self.disturbances = tuple(disturbances)
        self._external = (0.0, 0.0, 0.0, 0.0)
        self.held = False
        self._next_event_s = -math.inf
        self._update_disturbances()
        #: take exact spans (:meth:`_exact_steps`) where the model is linear; False: RK4 only
        self.exact = bool(exact)
        self._spans: dict = {}

    # -- inputs ------------------------------------------------------------------------------
    def set_duty(self, left_pct: float, right_pct: float) -> tuple[float, float]:
        """Apply duty cycles (clamped to -100..100, rounded to the duty resolution)."""
        res = self.params.duty_resolution_pct
        left, right = float(left_pct), float(right_pct)
        if not (-_INF < left < _INF and -_INF < right < _INF):
            bad = left_pct if not -_INF < left < _INF else right_pct
            raise ValueError("duty must be finite, got %r" % (bad,))
        left = -100.0 if left < -100.0 else (100.0 if left > 100.0 else left)
        right = -100.0 if right < -100.0 else (100.0 if right > 100.0 else right)
        if res > 0.0:
            left = round(left / res) * res
            right = round(right / res) * res
        self.duty_pct = (left + 0.0, right + 0.0)  # no negative zero
        return self.duty_pct

    def set_wheel_torque(self, left_nm: float, right_nm: float) -> None:
        """Apply wheel torques directly (N m, positive drives forward); see :func:`torque_rhs`.

        The first call switches the plant to torque actuation for good: duty cycles written
        afterwards are recorded but move nothing, and the gears count as rigid.
        """
        left, right = float(left_nm), float(right_nm)
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ValueError("wheel torques must be finite, got %r, %r" % (left_nm, right_nm))
        if self.actuation != "torque":
            self.actuation = "torque"
            self.x[7], self.x[8] = self.x[3], self.x[4]
            self.x[9] = self.x[10] = 0.0
            self.contact = [1, 1]
            self._rigid = True
        self.torque_nm = (left, right)

    # -- disturbances ------------------------------------------------------------------------
    def _update_disturbances(self) -> None:
        t = self.t_s + 0.5 * self.dt_s  # the step about to be taken
        f_body = f_x = f_y = torque = 0.0
        held = False
        nxt = math.inf
        for dist in self.disturbances:
            if dist.start_s <= t < dist.end_s:
                if dist.hold:
                    held = True
                else:
                    e = dist.external
                    f_body += e[0]
                    f_x += e[1]
                    f_y += e[2]
                    torque += e[3]
                nxt = min(nxt, dist.end_s)
            elif dist.start_s > t:
                nxt = min(nxt, dist.start_s)
        if held and not self.held:
            # grabbed: the wheels stop at once; engaged motors stall with them
            self.x[3] = self.x[4] = 0.0
            if self.contact[0]:
                self.x[7] = 0.0
            if self.contact[1]:
                self.x[8] = 0.0
        self.held = held
        self._external = (f_body, f_x, f_y, torque)
        self._next_event_s = nxt

    # -- integration -------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> int:
        """Integrate up to time ``t_s`` (s) in whole steps; returns the number of steps taken.

        Steps with both gears engaged, the robot free and no disturbance change due take
        :meth:`_exact_steps` (the closed-form solution, where the model is linear) or else the
        specialised :meth:`_engaged_steps` path (the same RK4, unrolled); every other step
        takes :meth:`step`.
        """
        dt = self.dt_s
        target = int(math.floor((t_s + 0.5 * dt) / dt))
        start = self.steps
        while self.steps < target:
            if self.actuation == "duty" and self.contact[0] and self.contact[1] and not self.held:
                last = target
                if self._next_event_s < math.inf:
                    # stop before the step that starts a disturbance change
                    last = min(last, int(math.ceil(self._next_event_s / dt - 0.5)))
                if last > self.steps:
                    if self.exact and self._exact_steps(last):
                        continue
                    if self._engaged_steps(last):
                        continue
            self.step()
        return self.steps - start

    def _exact_steps(self, last: int) -> bool:
        """Advance to step index ``last`` by the closed-form solution, if the model is linear.

        Both gears engaged, the robot free, no centre-of-mass offset or external force, and
        both wheels turning faster than ``SATURATED * friction_smoothing_radps`` in a fixed
        direction: then ``tanh`` is exactly +-1 in floating point and the wheel dynamics are
        linear with a constant input, ``omega_dot = A (omega - omega_ss)``, ``A = -G D``
        (``G`` the inverse engaged inertia, ``D`` the motor damping).  The wheel speeds and
        angles follow in closed form from the two real modes of ``A`` (exact: the same
        values at each 1 ms step that the ODE itself has there, where RK4 is accurate to
        ~1e-9); the pose is the integral of ``v cos(theta)``, ``v sin(theta)`` over speeds
        and heading known exactly as functions of time, taken by 4-point Gauss-Legendre
        quadrature per span of at most :data:`EXACT_SPAN_STEPS` steps (error below 1e-10 m
        for EV3 parameters, see tests/sim/test_plant_exact.py).

        Before stepping, rigorous lower bounds (each mode term lies between its values at
        the ends of the span) prove that each wheel stays above the friction band and that
        each gear keeps transmitting torque into its contact side for the whole span.
        Returns False without stepping if that cannot be proven (or the modes are
        degenerate): the RK4 paths then take these steps, one at a time.
        """
        if self._external != (0.0, 0.0, 0.0, 0.0):
            return False
        c = self._c
        if c[4] != 0.0:  # centre-of-mass offset: Coriolis terms, not linear
            return False
        rl, rr, b = c[0], c[1], c[2]
        jm, fric, roll, inv_s = c[8], c[13], c[14], c[15]
        state = self.x
        wl, wr = state[3], state[4]
        thr = SATURATED / inv_s
        if not (abs(wl) >= thr and abs(wr) >= thr):
            return False
        du_l, du_r = self.duty_pct
        dl = c[10] if du_l == 0.0 else c[9]
        dr = c[10] if du_r == 0.0 else c[9]
        n = self.steps
        count = min(last - n, EXACT_SPAN_STEPS)
        key = (count, dl, dr)
        table = self._spans.get(key)
        if table is None:
            table = self._spans[key] = _span_table(c, count * self.dt_s, dl, dr)
        if table is False:
            return False
        (span_s, l1, l2, v11, v12, v21, v22, w11, w12, w21, w22, e1, e2, i1, i2, nodes) = table
        ql = 1.0 if wl > 0.0 else -1.0
        qr = 1.0 if wr > 0.0 else -1.0
        fr = fric + roll
        ss_l = (c[11] * du_l - fr * ql) / dl
        ss_r = (c[12] * du_r - fr * qr) / dr
        el, er = wl - ss_l, wr - ss_r
        z1 = w11 * el + w12 * er
        z2 = w21 * el + w22 * er
        # the wheels stay out of the friction band: sigma_i omega_i(t) >= thr on the span
        if (
            _span_min(ql * ss_l, ql * v11 * z1, ql * v12 * z2, e1, e2) < thr
            or _span_min(qr * ss_r, qr * v21 * z1, qr * v22 * z2, e1, e2) < thr
        ):
            return False
        if not self._rigid:
            # transmitted torque u - fric sigma - d omega - J_m omega_dot keeps its side s:
            # = roll sigma - sum_k (d + J_m lambda_k) V_ik z_k e^{lambda_k t}
            sl, sr = self.contact
            if (
                _span_min(
                    sl * roll * ql,
                    -sl * (dl + jm * l1) * v11 * z1,
                    -sl * (dl + jm * l2) * v12 * z2,
                    e1,
                    e2,
                )
                <= 0.0
                or _span_min(
                    sr * roll * qr,
                    -sr * (dr + jm * l1) * v21 * z1,
                    -sr * (dr + jm * l2) * v22 * z2,
                    e1,
                    e2,
                )
                <= 0.0
            ):
                return False
        hrl, hrr, rlb, rrb = 0.5 * rl, 0.5 * rr, rl / b, rr / b
        v_ss = hrl * ss_l + hrr * ss_r
        w_ss = rrb * ss_r - rlb * ss_l
        pv1, pv2 = (hrl * v11 + hrr * v21) * z1, (hrl * v12 + hrr * v22) * z2
        pw1, pw2 = (rrb * v21 - rlb * v11) * z1, (rrb * v22 - rlb * v12) * z2
        x, y, q = state[0], state[1], state[2]
        cos, sin = math.cos, math.sin
        for t_j, weight, x1, x2, j1, j2 in nodes:
            v = v_ss + pv1 * x1 + pv2 * x2
            heading = q + w_ss * t_j + pw1 * j1 + pw2 * j2
            x += weight * v * cos(heading)
            y += weight * v * sin(heading)
        dal = ss_l * span_s + v11 * z1 * i1 + v12 * z2 * i2
        dar = ss_r * span_s + v21 * z1 * i1 + v22 * z2 * i2
        wl = ss_l + v11 * z1 * e1 + v12 * z2 * e2
        wr = ss_r + v21 * z1 * e1 + v22 * z2 * e2
        state[0], state[1], state[2] = x, y, q + rrb * dar - rlb * dal
        state[3], state[4] = wl, wr
        state[5] += dal
        state[6] += dar
        state[7], state[8] = wl, wr
        n += count
        self.steps = n
        self.t_s = n * self.dt_s
        return True

    def _engaged_steps(self, last: int) -> bool:
        """RK4 steps up to step index ``last`` while both gears stay engaged and the robot free.

        The same equations as :func:`plant_rhs` with ``contact`` engaged on both sides,
        written out with scalar locals (the simulator's hot loop).  Returns False without
        stepping if a gear must separate first (the general :meth:`step` handles it).
        """
        rl, rr, b, m, d, h11, h22, h12, jm, damp, brake, kl, kr, fric, roll, inv_s = self._c
        du_l, du_r = self.duty_pct
        sl, sr = self.contact
        rigid = self._rigid  # no play: the gears never separate
        dl = brake if du_l == 0.0 else damp
        dr = brake if du_r == 0.0 else damp
        f_body, f_x, f_y, t_ext = self._external
        a11, a22 = h11 + jm, h22 + jm
        det = a11 * a22 - h12 * h12
        g11, g22, g12 = a22 / det, a11 / det, -h12 / det  # inverse inertia
        ul, ur = kl * du_l, kr * du_r
        fr = fric + roll
        hrl, hrr, rlb, rrb = 0.5 * rl, 0.5 * rr, rl / b, rr / b
        mdd = m * d
        world = f_x != 0.0 or f_y != 0.0
        # generalised forces beyond the motors and friction (centre-of-mass offset, pushes)
        forced = mdd != 0.0 or world or f_body != 0.0 or t_ext != 0.0
        cos, sin, tanh = math.cos, math.sin, math.tanh
        dt = self.dt_s
        hdt = 0.5 * dt
        sdt = dt / 6.0
        x, y, q, wl, wr, al, ar = self.x[:7]
        n = self.steps
        took = False
        while n < last:
            # stage 1 (also decides whether the gears stay in contact)
            th_l, th_r = tanh(wl * inv_s), tanh(wr * inv_s)
            tl = ul - dl * wl - fric * th_l
            tr = ur - dr * wr - fric * th_r
            v = hrl * wl + hrr * wr
            w = rrb * wr - rlb * wl
            ql = tl - roll * th_l
            qr = tr - roll * th_r
            if forced:
                fe = f_body + (f_x * cos(q) + f_y * sin(q) if world else 0.0) + mdd * w * w
                te = t_ext - mdd * v * w
                ql += hrl * fe - rlb * te
                qr += hrr * fe + rrb * te
            k1l = g11 * ql + g12 * qr
            k1r = g12 * ql + g22 * qr
            if not rigid and (sl * (tl - jm * k1l) < 0.0 or sr * (tr - jm * k1r) < 0.0):
                break
            k1x, k1y, k1q = v * cos(q), v * sin(q), w
            # stage 2
            wl2, wr2, q2 = wl + hdt * k1l, wr + hdt * k1r, q + hdt * k1q
            v = hrl * wl2 + hrr * wr2
            w = rrb * wr2 - rlb * wl2
            ql = ul - dl * wl2 - fr * tanh(wl2 * inv_s)
            qr = ur - dr * wr2 - fr * tanh(wr2 * inv_s)
            if forced:
                fe = f_body + (f_x * cos(q2) + f_y * sin(q2) if world else 0.0) + mdd * w * w
                te = t_ext - mdd * v * w
                ql += hrl * fe - rlb * te
                qr += hrr * fe + rrb * te
            k2l = g11 * ql + g12 * qr
            k2r = g12 * ql + g22 * qr
            k2x, k2y, k2q = v * cos(q2), v * sin(q2), w
            # stage 3
            wl3, wr3, q3 = wl + hdt * k2l, wr + hdt * k2r, q + hdt * k2q
            v = hrl * wl3 + hrr * wr3
            w = rrb * wr3 - rlb * wl3
            ql = ul - dl * wl3 - fr * tanh(wl3 * inv_s)
            qr = ur - dr * wr3 - fr * tanh(wr3 * inv_s)
            if forced:
                fe = f_body + (f_x * cos(q3) + f_y * sin(q3) if world else 0.0) + mdd * w * w
                te = t_ext - mdd * v * w
                ql += hrl * fe - rlb * te
                qr += hrr * fe + rrb * te
            k3l = g11 * ql + g12 * qr
            k3r = g12 * ql + g22 * qr
            k3x, k3y, k3q = v * cos(q3), v * sin(q3), w
            # stage 4
            wl4, wr4, q4 = wl + dt * k3l, wr + dt * k3r, q + dt * k3q
            v = hrl * wl4 + hrr * wr4
            w = rrb * wr4 - rlb * wl4
            ql = ul - dl * wl4 - fr * tanh(wl4 * inv_s)
            qr = ur - dr * wr4 - fr * tanh(wr4 * inv_s)
            if forced:
                fe = f_body + (f_x * cos(q4) + f_y * sin(q4) if world else 0.0) + mdd * w * w
                te = t_ext - mdd * v * w
                ql += hrl * fe - rlb * te
                qr += hrr * fe + rrb * te
            k4l = g11 * ql + g12 * qr
            k4r = g12 * ql + g22 * qr
            # combine (wheel angles: their derivatives are the stage wheel speeds)
            x += sdt * (k1x + 2.0 * (k2x + k3x) + v * cos(q4))
            y += sdt * (k1y + 2.0 * (k2y + k3y) + v * sin(q4))
            q += sdt * (k1q + 2.0 * (k2q + k3q) + w)
            al += sdt * (wl + 2.0 * (wl2 + wl3) + wl4)
            ar += sdt * (wr + 2.0 * (wr2 + wr3) + wr4)
            wl += sdt * (k1l + 2.0 * (k2l + k3l) + k4l)
            wr += sdt * (k1r + 2.0 * (k2r + k3r) + k4r)
            n += 1
            took = True
        if took:
            state = self.x
            state[0], state[1], state[2], state[3], state[4], state[5], state[6] = (
                x,
                y,
                q,
                wl,
                wr,
                al,
                ar,
            )
            state[7], state[8] = wl, wr
            self.steps = n
            self.t_s = n * dt
        return took

    def step(self) -> None:
        """One RK4 step of ``dt_s`` with the current duty, contacts and disturbances."""
        if self.t_s + 0.5 * self.dt_s >= self._next_event_s:
            self._update_disturbances()
        if self.actuation == "torque":
            self._torque_step()
            return
        c = self._c
        x = self.x
        u = self.duty_pct
        ext = self._external
        held = self.held
        dt = self.dt_s
        if not self._rigid:
            self._check_separation(c, x, u, ext, held)
        contact = self.contact
        k1 = plant_rhs(0.0, x, u, c, contact, ext, held)
        h = 0.5 * dt
        x2 = [a + h * b for a, b in zip(x, k1)]
        k2 = plant_rhs(0.0, x2, u, c, contact, ext, held)
        x3 = [a + h * b for a, b in zip(x, k2)]
        k3 = plant_rhs(0.0, x3, u, c, contact, ext, held)
        x4 = [a + dt * b for a, b in zip(x, k3)]
        k4 = plant_rhs(0.0, x4, u, c, contact, ext, held)
        s = dt / 6.0
        self.x = [
            a + s * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)
        ]
        self.steps += 1
        self.t_s = self.steps * dt
        if not self._rigid:
            self._check_engagement()

    def _torque_step(self) -> None:
        c, x, tau, ext, held, dt = (
            self._c,
            self.x,
            self.torque_nm,
            self._external,
            self.held,
            self.dt_s,
        )
        k1 = torque_rhs(0.0, x, tau, c, ext, held)
        h = 0.5 * dt
        k2 = torque_rhs(0.0, [a + h * b for a, b in zip(x, k1)], tau, c, ext, held)
        k3 = torque_rhs(0.0, [a + h * b for a, b in zip(x, k2)], tau, c, ext, held)
        k4 = torque_rhs(0.0, [a + dt * b for a, b in zip(x, k3)], tau, c, ext, held)
        s = dt / 6.0
        self.x = [
            a + s * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)
        ]
        self.steps += 1
        self.t_s = self.steps * dt

    def _check_separation(self, c, x, u, ext, held) -> None:
        """Open an engaged gear whose transmitted torque has turned against its contact side."""
        if not (self.contact[0] or self.contact[1]):
            return
        rl, rr, b, m, d, h11, h22, h12, jm, damp, brake, kl, kr, fric, roll, inv_s = c
        k = plant_rhs(0.0, x, u, c, self.contact, ext, held)
        for i, (gain, du) in enumerate(((kl, u[0]), (kr, u[1]))):
            side = self.contact[i]
            if not side:
                continue
            wi = x[3 + i]
            d_i = brake if du == 0.0 else damp
            transmitted = gain * du - d_i * wi - fric * math.tanh(wi * inv_s) - jm * k[3 + i]
            if side * transmitted < 0.0:
                self.contact[i] = 0
                self.x[7 + i] = wi  # the motor leaves contact at the wheel's speed

    def _check_engagement(self) -> None:
        """Close the play with a plastic impact when a free motor reaches a contact side."""
        x = self.x
        h = self.half_play_rad
        for i in (0, 1):
            if self.contact[i]:
                continue
            gap = x[9 + i]
            if -h < gap < h:
                continue
            side = 1 if gap >= h else -1
            x[9 + i] = side * h
            self.contact[i] = side
            self._impact(i)

    def _impact(self, i: int) -> None:
        """Motor ``i`` reaches contact: conserve the generalised momentum of body and motors.

        Before: body ``H omega`` plus every motor, motor ``i`` at its own speed; after: all
        engaged motors turn with their wheels, ``(H + J_engaged) omega+ = p``.
        """
        x = self.x
        if self.held:  # the wheels are blocked: the motor stops against them
            x[7 + i] = 0.0
            return
        c = self._c
        h11, h22, h12, jm = c[5], c[6], c[7], c[8]
        wl, wr = x[3], x[4]
        eng_l, eng_r = self.contact[0] != 0, self.contact[1] != 0
        p_l = h11 * wl + h12 * wr + (jm * (x[7] if i == 0 else wl) if eng_l else 0.0)
        p_r = h12 * wl + h22 * wr + (jm * (x[8] if i == 1 else wr) if eng_r else 0.0)
        a11 = h11 + (jm if eng_l else 0.0)
        a22 = h22 + (jm if eng_r else 0.0)
        det = a11 * a22 - h12 * h12
        wl = (a22 * p_l - h12 * p_r) / det
        wr = (a11 * p_r - h12 * p_l) / det
        x[3], x[4] = wl, wr
        if eng_l:
            x[7] = wl
        if eng_r:
            x[8] = wr

    # -- outputs -----------------------------------------------------------------------------
    @property
    def pose(self) -> tuple[float, float, float]:
        """Ground-truth pose ``(x_m, y_m, theta_rad)`` (theta not wrapped)."""
        return (self.x[0], self.x[1], self.x[2])

    @property
    def twist(self) -> tuple[float, float]:
        """Ground-truth body twist ``(v_mps, w_radps)``."""
        rl, rr, b = self._c[0], self._c[1], self._c[2]
        wl, wr = self.x[3], self.x[4]
        return 0.5 * (rl * wl + rr * wr), (rr * wr - rl * wl) / b

    def motor_angles(self) -> tuple[float, float]:
        """True motor-side (encoder shaft) angles, rad: wheel angle + gear gap."""
        return (self.x[5] + self.x[9], self.x[6] + self.x[10])

    def encoders(self) -> tuple[float, float]:
        """Encoder angles (rad), quantised to whole counts (floor, like a counter)."""
        res = self.params.encoder_resolution_rad
        left, right = self.motor_angles()
        if res > 0.0:
            return (math.floor(left / res + 1e-9) * res, math.floor(right / res + 1e-9) * res)
        return (left, right)

    def speeds(self) -> tuple[float, float]:
        """Speed readings (rad/s): motor speed + noise, quantised like ev3dev's counts/s."""
        p = self.params
        out = []
        for i in (0, 1):
            value = self.x[3 + i] if self.contact[i] else self.x[7 + i]
            if p.speed_noise_radps > 0.0:
                value += self._rng.gauss(0.0, p.speed_noise_radps)
            if p.speed_resolution_radps > 0.0:
                value = round(value / p.speed_resolution_radps) * p.speed_resolution_radps
            out.append(value + 0.0)
        return (out[0], out[1])
