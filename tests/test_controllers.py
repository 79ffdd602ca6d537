"""The controllers' compiled attitude-rate path flies the same flight as the Python chain."""
import numpy as np
import pytest

from quadmpc.control.controllers import MPCController
from quadmpc.control.registry import make_controller
from quadmpc.control.mpc import MPCSettings
from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state
from quadmpc.sim import LOG_COLUMNS, SimConfig, simulate
from quadmpc.vehicle import PAPER

SAME_FLIGHT_RTOL = 1e-8   # relative to each column's scale, over the whole flight
WALL_CLOCK = {"solve_ms"}


@pytest.mark.parametrize("name, t_final, overrides", [
    ("aggressive-disturbed", 12.0, {}),            # Table 6 noise and the 9-11 s force
    ("lemniscate", 6.0, {"snap_box": "isotropic"}),
    ("acrobatic", 2.0, {"inverted": True}),         # the heading-transport flatness
])
def test_compiled_and_python_paths_fly_the_same_flight(name, t_final, overrides):
    sc = SCENARIOS[name]
    ref = sc.make_reference()
    logs = []
    for compiled in (True, False):
        ctrl = MPCController(PAPER, MPCSettings(**overrides), compiled=compiled)
        assert ctrl.compiled == compiled
        res = simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=t_final),
                       noise=sc.noise, disturbance=_disturbance(sc, PAPER, ref, 0), seed=0)
        logs.append(res.log)
    a, b = logs
    assert len(a) == len(b) == int(round(t_final / 5e-3)) + 1
    for k, col in enumerate(LOG_COLUMNS):
        if col in WALL_CLOCK:
            continue
        x, y = a.data[:, k], b.data[:, k]
        scale = max(1.0, float(np.nanmax(np.abs(y))))
        assert np.nanmax(np.abs(x - y)) <= SAME_FLIGHT_RTOL * scale, col


def test_every_registered_controller_takes_the_compiled_path():
    from quadmpc.control.registry import CONTROLLER_NAMES, REGISTRY
    for name in CONTROLLER_NAMES:
        if not REGISTRY[name].compiled:   # a Python controller (the NMPC peers): test_contract.py flies it
            assert make_controller(name, PAPER).compiled_step() is None, name
            continue
        ctrl = make_controller(name, PAPER)
        assert ctrl.compiled and ctrl.compiled_step().kernel is not None, name
        assert not make_controller(name, PAPER, compiled=False).compiled, name
    assert make_controller("proposed", PAPER, mpc_overrides={"inverted": True}).compiled


# --- the motor lead allocates within the speeds reachable by the next step -------------

def test_reachable_allocation_is_never_clipped_and_reaches_the_allocated_speeds():
    """With MotorLead.reachable, a saturated demand is allocated within what the motors can
    reach in one step: the lead's command needs no clipping and the motor model lands on the
    allocated speeds; clipping each command instead lands elsewhere (the old behaviour)."""
    from quadmpc.control.allocation import Allocator
    from quadmpc.control.controllers import MotorLead
    rng = np.random.default_rng(3)
    alloc = Allocator(PAPER)
    missed_by_clipping = 0
    for _ in range(200):
        start = rng.uniform(PAPER.omega_min, PAPER.omega_max, 4)
        torque, thrust = rng.uniform(-1.0, 1.0, 3) * [1, 1, 0.1], rng.uniform(0.0, 60.0)
        lead = MotorLead(PAPER, 5e-3)
        lead.reset(start)
        res = alloc.solve(torque, thrust, lead.reachable())
        raw = (res.omega - lead.rpm * lead.decay) / (1.0 - lead.decay)   # the unclipped command
        assert np.all(raw >= PAPER.omega_min * (1 - 1e-9)) and np.all(raw <= PAPER.omega_max * (1 + 1e-9))
        lead.command(res.omega)
        np.testing.assert_allclose(lead.rpm, res.omega, rtol=1e-9)
        old = MotorLead(PAPER, 5e-3)
        old.reset(start)
        old.command(alloc.solve(torque, thrust).omega)
        missed_by_clipping += not np.allclose(old.rpm, alloc.solve(torque, thrust).omega, rtol=1e-6)
    assert missed_by_clipping > 50, missed_by_clipping   # the sample exercises the lead's limits


def test_reachable_allocation_keeps_a_lighter_vehicle_flying_proposed_tuned():
    """docs/design/allocation-and-motors.md "Motor lag": with each motor's lead command clipped on its own, a 2 %
    lighter vehicle than the controller's model loses proposed-tuned on Eq. (46) (measured
    1.9 m^2 over 6-12 s: the clipped commands add torques nobody asked for and saturation
    feeds on itself); allocating within the reachable speeds keeps the flight (1.8e-4, the
    offset a mass error leaves without integral action)."""
    from dataclasses import replace
    from quadmpc.control.registry import TUNED_MPC
    sc = SCENARIOS["lemniscate"]
    ref = sc.make_reference()
    light = PAPER.with_(mass=0.98 * PAPER.mass)
    mse = {}
    for reach in (True, False):
        ctrl = MPCController(PAPER, replace(TUNED_MPC, **sc.mpc_overrides), reachable_allocation=reach)
        res = simulate(light, ctrl, ref, _initial_state(sc, light, ref), SimConfig(t_final=sc.t_final))
        t, e = res.log.t, res.log.position() - res.log.reference_position()
        mse[reach] = np.mean(e[t >= 6.0] ** 2, axis=0)
    assert np.all(mse[True] < 1e-3), mse[True]
    assert np.any(mse[False] > 0.1), mse[False]
