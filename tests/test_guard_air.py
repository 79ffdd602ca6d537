"""The guard's motor check tells a weak motor from the air (control/guard.py, docs/design/air.md):
a weak motor loses its thrust and its torque together; the rotor drag of a flight at speed gives
a torque residual (mostly a damping of the body rates) whose thrust residual says something else.

The law is fed a synthetic hover of the paper's vehicle whose measurements are what a rigid
body under the given motor wrench does (the guard's own trapezoid rules), with the motor speeds
the controller's model predicts held at hover; then whole flights of the Hummingbird with its
aerodynamics, which the torque check alone stopped as "motor3 weak" within 1.5 s.
"""
import numpy as np
import pytest

from quadmpc.control.guard import GuardSettings, MeasurementGuard
from quadmpc.interfaces import ControllerStop, Measurement
from quadmpc.scenarios import run_scenario
from quadmpc.so3 import exp_so3
from quadmpc.vehicle import G, PAPER, get_vehicle

DT = 5e-3            # s
PROPOSED = GuardSettings(uses=(True, True, False, True, True), motor_stop_share=0.1)
"""The guard settings of ``proposed`` (control/controllers.py): a motor 10 % weak is a stop."""


def _fly(motor, thrust_kept, torque_kept, t_fault=0.5, t_final=1.2, mass_share=1.0, settings=PROPOSED):
    """The guard's status at the end of a synthetic flight: from ``t_fault`` motor ``motor``
    (0-3) gives ``thrust_kept`` of its thrust and ``torque_kept`` of its torques (roll, pitch and
    drag torque); the true mass is ``mass_share`` of the nominal one."""
    v_ = PAPER
    guard = MeasurementGuard(v_, DT, settings)
    D, J = np.array(v_.mixer), np.array(v_.inertia)
    hover = np.full(4, v_.hover_rpm)
    u = hover ** 2
    m_true = v_.mass * mass_share
    p, v, R, w = np.array([0.0, 0.0, 1.0]), np.zeros(3), np.eye(3), np.zeros(3)
    a_prev = w_prev = None
    for k in range(int(round(t_final / DT)) + 1):
        t = k * DT
        thrust_u, torque_u = u.copy(), u.copy()
        if t >= t_fault - 1e-9:
            thrust_u[motor] *= thrust_kept
            torque_u[motor] *= torque_kept
        tau = D[:3] @ torque_u
        T = D[3] @ thrust_u
        dw = np.linalg.solve(J, tau - np.cross(w, J @ w))
        if w_prev is not None:
            w = w_prev + DT * dw                          # the rates the torque drives
            R = R @ exp_so3(0.5 * DT * (w_prev + w))       # the guard's attitude rule
        a = T * R[:, 2] / m_true - G * np.array([0.0, 0.0, 1.0])
        if a_prev is not None:                             # the guard's trapezoid rules
            v_new = v + 0.5 * DT * (a_prev + a)
            p = p + 0.5 * DT * (v + v_new)
            v = v_new
        a_prev, w_prev = a, w.copy()
        try:
            guard(t, Measurement(t, p.copy(), v.copy(), a.copy(), R.copy(), w.copy()), hover)
        except ControllerStop as stop:
            return stop.status
    return "ok"


@pytest.mark.parametrize("motor", range(4))
def test_a_weak_motor_loses_thrust_and_torque_and_is_named(motor):
    status = _fly(motor, 0.8, 0.8)
    assert status.startswith(f"motor fault: motor{motor + 1} weak since 0.5"), status
    since = float(status.rsplit("since ", 1)[1].split(" s")[0])
    assert 0.5 <= since <= 0.6


def test_an_off_motor_is_named_off():
    assert _fly(2, 0.0, 0.0).startswith("motor fault: motor3 off since 0.5")


def test_a_torque_residual_without_the_thrust_loss_is_not_a_weak_motor():
    """Motor 1's torque 20 % short with its thrust intact (the pattern of the air's rate damping:
    a motor-like torque, no motor's thrust): no stop; the torque alone (motor_thrust_agree inf)
    would have stopped it as the weak motor."""
    assert _fly(0, 1.0, 0.8) == "ok"
    from dataclasses import replace
    torque_only = replace(PROPOSED, motor_thrust_agree=float("inf"))
    assert _fly(0, 1.0, 0.8, settings=torque_only).startswith("motor fault: motor1 weak")


def test_a_thrust_loss_several_times_the_torques_is_not_a_weak_motor():
    """Rotor drag at speed: the thrust residual of a whole motor while the torque says a fifth of
    one (the Hummingbird's aggressive flight at 1.45 s, docs/design/air.md)."""
    assert _fly(1, 0.0, 0.8) == "ok"


def test_a_lasting_thrust_model_error_is_learnt_and_a_weak_motor_still_named():
    """The true mass 8 % above the nominal one (a campaign draws up to 10 %): a thrust residual of
    a third of a motor from the start, absorbed by the baseline (1 s) before the fault at 3 s."""
    assert _fly(3, 0.8, 0.8, t_fault=3.0, t_final=3.6, mass_share=1.08).startswith(
        "motor fault: motor4 weak since 3.0")
    assert _fly(3, 1.0, 1.0, t_final=3.6, mass_share=1.08) == "ok"


def test_bad_thrust_check_settings_are_named():
    for name in ("motor_thrust_agree", "motor_thrust_baseline"):
        for bad in (0.0, -1.0, "x"):
            with pytest.raises(ValueError, match=name):
                GuardSettings(**{name: bad})


HB = get_vehicle("hummingbird")
GUARDED = ("proposed", "paper-literal", "proposed-tuned")
"""The controllers whose guard stops at a motor 10 % weak."""


@pytest.mark.parametrize("name", GUARDED)
@pytest.mark.parametrize("scenario", ("aggressive", "lemniscate"))
def test_the_hummingbirds_rotor_drag_is_not_a_weak_motor(name, scenario):
    r = run_scenario(scenario, name, vehicle=HB)
    assert r.status == "ok", r.status


@pytest.mark.parametrize("name", GUARDED)
def test_a_weak_motor_of_the_hummingbird_in_its_air_is_named(name):
    """Within 0.5 s of the fault (measured: 75 ms for proposed and paper-literal, 0.44 s for
    proposed-tuned, whose faster flight keeps the thrust residual off the motor's share longer)."""
    r = run_scenario("lemniscate", name, vehicle=HB, faults=["motor2:weak@1.5"])
    assert r.status.startswith("motor fault: motor2 weak since 1."), r.status
    since = float(r.status.rsplit("since ", 1)[1].split(" s")[0])
    assert 1.5 <= since <= 2.0
