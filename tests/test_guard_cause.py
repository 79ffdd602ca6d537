"""The measurement guard names the first cause of a stop (control/guard.py, docs/design/robust.md "A
flight lost in its first second"): a channel rejected after the motors had long been saturated
stops as ``lost tracking: motors saturated since T s``, a channel rejected otherwise as the
sensor fault it looks like.

The guard is fed a synthetic flight whose measurements are exactly what its predictions integrate
(the trapezoid rules of its module docstring, level and at rest in rotation), so that only the
velocity's jump at 1.5 s is rejected; the motor speeds are the test's (the guard reads the speeds
the controller's motor model predicts, whatever brought them there).
"""
import math

import numpy as np
import pytest

from quadmpc.control.guard import GuardSettings, MeasurementGuard
from quadmpc.interfaces import ControllerStop, Measurement, status_kind
from quadmpc.vehicle import G, PAPER

DT = 5e-3            # s
T_JUMP = 1.5         # s: the velocity measurement jumps by 5 m/s (beyond its gate) and stays off
JUMP = 5.0           # m/s


def _fly(speeds, t_final=4.5, vehicle=PAPER, settings=GuardSettings()):
    """The guard's status at the end of the synthetic flight (``"ok"`` if it did not stop);
    ``speeds(t)`` the four motor speeds (RPM) at ``t``."""
    guard = MeasurementGuard(vehicle, DT, settings)
    p, v = np.array([0.0, 0.0, 1.0]), np.zeros(3)
    a_prev = None
    for k in range(int(round(t_final / DT)) + 1):
        t = k * DT
        rpm = speeds(t)
        a = vehicle.mixer[3] @ (rpm * rpm) / vehicle.mass * np.array([0.0, 0.0, 1.0]) - G * np.array([0.0, 0.0, 1.0])
        if a_prev is not None:   # the guard's own trapezoid rules
            v_new = v + 0.5 * DT * (a_prev + a)
            p = p + 0.5 * DT * (v + v_new)
            v = v_new
        a_prev = a
        v_meas = v + (np.array([JUMP, 0.0, 0.0]) if t >= T_JUMP else 0.0)
        try:
            guard(t, Measurement(t, p.copy(), v_meas, a.copy(), np.eye(3), np.zeros(3)), rpm)
        except ControllerStop as stop:
            return stop.status
    return "ok"


def _hover(t):
    return np.full(4, PAPER.hover_rpm)


def _saturated_from(t0, t1=math.inf):
    """All four motors at their largest speed on [t0, t1), at hover speed otherwise."""
    return lambda t: np.full(4, PAPER.omega_max) if t0 - 1e-9 <= t < t1 else _hover(t)


def test_a_rejection_after_a_long_saturation_is_named_lost_tracking():
    status = _fly(_saturated_from(0.15))
    assert status == "lost tracking: motors saturated since 0.15 s (then the velocity left its prediction)", status
    assert status_kind(status) == "lost tracking"


def test_a_rejection_without_saturation_is_the_sensor_fault():
    status = _fly(_hover)
    assert status == f"sensor fault: velocity garbage since {T_JUMP:.1f} s", status


def test_a_motor_near_but_not_within_saturation_share_of_its_limit_is_not_saturated():
    share = GuardSettings().saturation_share
    near = PAPER.omega_max - 2.0 * share * (PAPER.omega_max - PAPER.omega_min)
    status = _fly(lambda t: np.full(4, near) if t >= 0.15 - 1e-9 else _hover(t))
    assert status.startswith("sensor fault: velocity garbage"), status
    low = PAPER.omega_min + 0.5 * share * (PAPER.omega_max - PAPER.omega_min)   # at the bottom: falling
    status = _fly(lambda t: np.full(4, low) if t >= 0.15 - 1e-9 else _hover(t))
    assert status.startswith("lost tracking: motors saturated since 0.15 s"), status


def test_a_saturation_that_ended_before_the_rejection_is_not_its_cause():
    status = _fly(_saturated_from(0.15, 0.6))   # over 0.4 s before the jump
    assert status == f"sensor fault: velocity garbage since {T_JUMP:.1f} s", status


def test_a_saturation_shorter_than_saturation_lost_is_not_the_cause():
    lost = GuardSettings().saturation_lost
    status = _fly(_saturated_from(T_JUMP - 0.5 * lost))
    assert status.startswith("sensor fault: velocity garbage"), status
    status = _fly(_saturated_from(T_JUMP - 1.5 * lost))
    assert status.startswith("lost tracking: motors saturated since"), status


def test_brief_gaps_do_not_end_a_saturation():
    gap = GuardSettings().saturation_gap

    def pulsed(t):   # saturated from 0.15 s, with a pause of half a gap at the end of every 0.2 s
        on = t >= 0.15 - 1e-9 and ((t - 0.15 + 1e-9) % 0.2) < 0.2 - 0.5 * gap
        return np.full(4, PAPER.omega_max) if on else _hover(t)

    assert _fly(pulsed).startswith("lost tracking: motors saturated since 0.15 s"), _fly(pulsed)


def test_the_saturation_settings_are_checked():
    with pytest.raises(ValueError, match="saturation_lost"):
        GuardSettings(saturation_lost=0.0)
    with pytest.raises(ValueError, match="saturation_gap"):
        GuardSettings(saturation_gap=-1.0)
    with pytest.raises(ValueError, match="saturation_share"):
        GuardSettings(saturation_share=float("nan"))
