"""The plant's closed-form spans (RobotPlant._exact_steps) against independent references.

Where both gears are engaged, the robot is free and both wheels turn outside the friction
band, ``tanh`` is exactly +-1 and the wheel dynamics are linear: the plant then jumps up to
ten 1 ms steps at once by the closed-form solution.  Expected values here come from scipy's
DOP853 on the same right-hand side (``plant_rhs``), and from the RK4 path (``exact=False``)
for the regime checks: a span must never jump over a gear separation or a slow wheel.
"""

import copy
import math
import random

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim.plant import EXACT_SPAN_STEPS, PlantParams, RobotPlant, plant_rhs

DEG = math.pi / 180.0


def moving_plant(params, duty=(60.0, 80.0), run_s=0.5, exact=True):
    """A plant driven from rest at ``duty`` for ``run_s`` (both wheels well above 1 rad/s)."""
    plant = RobotPlant(params, pose=(0.1, 0.2, 0.3), exact=exact)
    plant.set_duty(*duty)
    plant.advance_to(run_s)
    return plant


def dop853(params, x0, duty, duration_s):
    """``plant_rhs`` with both gears engaged, from ``x0`` for ``duration_s``, DOP853."""
    sol = solve_ivp(
        lambda t, y: plant_rhs(t, y, duty, params, (1, 1)),
        (0.0, duration_s),
        np.array(x0, dtype=float),
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    )
    assert sol.success
    return sol.y[:, -1]


def count_calls(plant, name):
    calls = [0, 0]  # calls, calls that stepped
    inner = getattr(plant, name)

    def counting(*args):
        calls[0] += 1
        took = inner(*args)
        calls[1] += bool(took)
        return took

    setattr(plant, name, counting)
    return calls


@pytest.mark.parametrize("duty", [(40.0, 90.0), (0.0, 60.0), (-20.0, 100.0), (70.0, -10.0)])
def test_a_span_matches_dop853_on_the_linear_model(duty):
    """Rigid gears, wheels at ~9 and ~13 rad/s, then one 10 ms span at a new duty (a zero
    duty brakes: another damping, a faster mode): heading, speeds and angles, which are
    closed form, match DOP853 to 1e-12; the position, a 4-point Gauss-Legendre quadrature,
    to 1e-10 m (3e-11 m when braking).  The RK4 path's own error over the same span is
    ~1e-9 to 2e-5 rad/s."""
    p = PlantParams(backlash_rad=0.0)
    plant = moving_plant(p)
    x0 = list(plant.x)
    calls = count_calls(plant, "_exact_steps")
    plant.set_duty(*duty)
    plant.advance_to(plant.t_s + 0.010)
    assert calls == [1, 1]  # one closed-form span took all ten steps
    reference = dop853(p, x0, plant.duty_pct, 0.010)
    error = np.abs(np.array(plant.x) - reference)
    assert error[2:].max() < 1e-12
    assert error[:2].max() < 1e-10
    assert plant.steps == 510


def test_long_advances_are_cut_into_spans_and_stay_exact():
    """advance_to over 0.3 s takes spans of at most EXACT_SPAN_STEPS steps and ends where
    DOP853 over the whole 0.3 s does (pose to 1e-10 m)."""
    p = PlantParams(backlash_rad=0.0)
    plant = moving_plant(p)
    x0 = list(plant.x)
    calls = count_calls(plant, "_exact_steps")
    plant.set_duty(30.0, 90.0)  # turning
    plant.advance_to(plant.t_s + 0.3)
    assert calls == [300 // EXACT_SPAN_STEPS] * 2
    reference = dop853(p, x0, plant.duty_pct, 0.3)
    assert np.abs(np.array(plant.x) - reference).max() < 1e-10


def test_exact_off_takes_the_rk4_path():
    """exact=False: no closed-form span is ever tried."""
    plant = moving_plant(PlantParams(backlash_rad=0.0), exact=False)
    calls = count_calls(plant, "_exact_steps")
    plant.advance_to(plant.t_s + 0.05)
    assert calls == [0, 0]


def test_a_wheel_inside_the_friction_band_takes_the_rk4_path():
    """From rest (wheel speed 0, tanh not saturated) the span is refused; a wheel that will
    decelerate into the band within the span (the lower bound) is refused too."""
    p = PlantParams(backlash_rad=0.0)
    plant = RobotPlant(p)
    calls = count_calls(plant, "_exact_steps")
    plant.set_duty(50.0, 50.0)
    plant.advance_to(0.001)
    assert calls == [1, 0]
    slow = moving_plant(p, duty=(14.0, 60.0), run_s=0.5)  # left wheel ~1.4 rad/s
    assert 1.0 < slow.x[3] < 2.0
    calls = count_calls(slow, "_exact_steps")
    slow.set_duty(0.0, 60.0)  # the left wheel brakes through the band within the span
    slow.advance_to(slow.t_s + 0.010)
    assert calls[1] == 0


def test_forces_offsets_and_holds_take_the_rk4_path():
    """A centre-of-mass offset (Coriolis terms) or an external force is not linear."""
    for p in (PlantParams(backlash_rad=0.0, com_offset_m=0.02),):
        plant = moving_plant(p)
        calls = count_calls(plant, "_exact_steps")
        plant.advance_to(plant.t_s + 0.01)
        assert calls[1] == 0
    plant = moving_plant(PlantParams(backlash_rad=0.0))
    plant._external = (0.1, 0.0, 0.0, 0.0)
    calls = count_calls(plant, "_exact_steps")
    plant.advance_to(plant.t_s + 0.01)
    assert calls[1] == 0


def test_a_span_never_jumps_over_a_gear_separation():
    """With 3 degrees of play, a drop from 60/80 % to 40/90 % makes the left gear separate
    within the next 10 ms (the RK4 path, stepping 1 ms, finds it): the closed-form span
    must be refused, and the plant must end in the same contacts and state as RK4."""
    p = PlantParams(backlash_rad=3.0 * DEG)
    exact = moving_plant(p)
    rk4 = copy.deepcopy(exact)
    rk4.exact = False
    for plant in (exact, rk4):
        plant.set_duty(40.0, 90.0)
        plant.advance_to(plant.t_s + 0.010)
    assert rk4.contact[0] == 0  # it did separate
    assert exact.contact == rk4.contact
    assert np.abs(np.array(exact.x) - np.array(rk4.x)).max() < 1e-12


@pytest.mark.parametrize("backlash_deg", [0.0, 3.0])
def test_random_duty_sequences_follow_the_rk4_path(backlash_deg):
    """400 duty changes 10 ms apart, as a wheel PID makes them (random steps of up to 15 %,
    now and then a jump, a reversal or a brake), advanced in 10 ms and 5 ms slices as the
    lockstep runner does: the contacts after every slice are those of the RK4 path, and the
    states stay within 1e-5 over the 4 s: what is left is the RK4 path's own truncation
    error (up to 2e-5 rad/s in one braking span, see the DOP853 test above; 3e-6 rad in a
    wheel angle here).  The run must contain both closed-form spans and gear separations."""
    p = PlantParams(backlash_rad=backlash_deg * DEG)
    exact, rk4 = RobotPlant(p), RobotPlant(p, exact=False)
    calls = count_calls(exact, "_exact_steps")
    rng = random.Random(7)
    t = 0.0
    duty = [50.0, 50.0]
    separations = 0
    for _ in range(400):
        for i in (0, 1):
            if rng.random() < 0.03:
                duty[i] = rng.choice((0.0, -duty[i], rng.uniform(-100.0, 100.0)))
            else:
                duty[i] = max(-100.0, min(100.0, duty[i] + rng.uniform(-15.0, 15.0)))
        for plant in (exact, rk4):
            plant.set_duty(*duty)
        for slice_s in (0.005, 0.005) if rng.random() < 0.3 else (0.010,):
            t += slice_s
            engaged = list(rk4.contact)
            for plant in (exact, rk4):
                plant.advance_to(t)
            separations += sum(1 for a, b in zip(engaged, rk4.contact) if a and not b)
            assert exact.contact == rk4.contact
            assert exact.steps == rk4.steps
    assert np.abs(np.array(exact.x) - np.array(rk4.x)).max() < 1e-5
    assert calls[1] > 100  # the closed form took a good part of the run
    if backlash_deg:
        assert separations > 10
