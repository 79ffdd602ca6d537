"""The contract every registered controller keeps, whatever it is.

For each name of the registry: it flies the same flight in the compiled loop and in the
Python loop with its readable Python path (the same log within LOOP_RTOL, the ties of the
saturated flag aside; test_loop.py states the bound and why), it flies a two-flight
campaign, and it flies inside RotorPy through RotorPyController. A controller added to
the registry is covered here without a line of test code.
"""
import importlib.util

import numpy as np
import pytest
from test_loop import _assert_same_log, perturbed_start

from quadmpc.control.registry import CONTROLLER_NAMES, REGISTRY, make_controller
from quadmpc.interfaces import Controller
from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state
from quadmpc.sim import LOG_COLUMNS, SimConfig, simulate
from quadmpc.vehicle import PAPER

T_CONTRACT = 3.0
"""s: long enough for the 2 m start error's saturated transient and a 1 s force window."""


def _flight(name, fast, perturbation=None):
    """Eq. (45) with Table 6's observation errors and a force from 1 to 2 s (the start moved
    by 4 ulp with a ``perturbation`` seed)."""
    sc = SCENARIOS["aggressive-disturbed"]
    ref = sc.make_reference()
    dist = _disturbance(sc.__class__(**{**sc.__dict__, "force": ((2.5, 2.0, 1.5), 1.0, 2.0)}), PAPER, ref, 0)
    ctrl = make_controller(name, PAPER, compiled=fast)
    x0 = _initial_state(sc, PAPER, ref)
    if perturbation is not None:
        x0 = perturbed_start(x0, perturbation)
    res = simulate(PAPER, ctrl, ref, x0, SimConfig(t_final=T_CONTRACT, fast_loop=fast),
                   noise=sc.noise, disturbance=dist, seed=2)
    return res, ctrl


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_every_controller_flies_the_same_flight_in_both_loops(name, monkeypatch):
    import quadmpc.sim.compiled as compiled
    calls = []
    real = compiled.simulate_compiled
    monkeypatch.setattr(compiled, "simulate_compiled", lambda *a: calls.append(1) or real(*a))
    fast, ctrl = _flight(name, True)
    if not REGISTRY[name].compiled:   # a Python controller: both configurations fly the Python loop
        assert not calls, f"{name} has no compiled step but took the compiled loop"
        calls.append(1)
    assert calls, f"{name} did not take the compiled loop"
    slow, slow_ctrl = _flight(name, False)
    assert len(calls) == 1, f"{name}'s Python path took the compiled loop"
    assert isinstance(ctrl, Controller) and ctrl.name == name
    assert fast.status == slow.status == "ok", (fast.status, slow.status)
    perturbed = [_flight(name, True, k)[0] for k in range(2)]   # the loop's own round-off amplification
    _assert_same_log(fast, slow, reachable=ctrl.motors.reachable_allocation, perturbed=perturbed)
    np.testing.assert_allclose(ctrl.motors.rpm, slow_ctrl.motors.rpm, rtol=1e-8)


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
@pytest.mark.parametrize("fast", [True, False], ids=["compiled", "python"])
def test_a_reset_controller_flies_as_a_fresh_one(name, fast):
    """simulate resets its controller, so one controller flies flight after flight (the campaign
    workers keep one per controller): after a different flight, with other noise, another
    force and faults, its flight is the fresh controller's bit for bit."""
    from quadmpc.faults import parse_faults
    sc = SCENARIOS["aggressive-disturbed"]
    ref = sc.make_reference()
    x0 = _initial_state(sc, PAPER, ref)
    cfg = SimConfig(t_final=1.5, fast_loop=fast)

    def fly(ctrl, seed, faults=()):
        dist = _disturbance(sc.__class__(**{**sc.__dict__, "force": ((2.0 + seed, -1.0, 0.5), 0.5, 1.0)}), PAPER,
                            ref, seed)
        return simulate(PAPER, ctrl, ref, x0, cfg, noise=sc.noise, disturbance=dist, seed=seed, faults=faults)

    fresh = fly(make_controller(name, PAPER, compiled=fast), 3)
    used = make_controller(name, PAPER, compiled=fast)
    fly(used, 7, parse_faults(["velocity:off@0.2-0.5", "motor3:weak@0.6"]))
    again = fly(used, 3)
    assert again.status == fresh.status
    flown = [c for c in LOG_COLUMNS if c != "solve_ms"]      # the solver's wall-clock time differs
    assert np.array_equal(again.log[flown], fresh.log[flown], equal_nan=True)


def test_the_registry_describes_every_controller():
    for name, spec in REGISTRY.items():
        ctrl = make_controller(name, PAPER)
        assert spec.name == name and spec.summary and spec.origin in ("paper", "baseline", "ours", "peer")
        assert spec.has_mpc == hasattr(ctrl, "mpc"), name
        assert spec.compiled == (ctrl.compiled_step() is not None), name
        assert (ctrl.plan_period is not None) == spec.has_mpc, name
    with pytest.raises(ValueError, match="unknown controller 'nope' .*known: proposed"):
        make_controller("nope", PAPER)


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                    reason="Dask is the campaign extra: pip install 'quadmpc[campaign]'")
def test_every_controller_flies_a_two_flight_campaign(tmp_path):
    from quadmpc.campaign import run_campaign
    res = run_campaign("aggressive-disturbed", 2, controllers=CONTROLLER_NAMES, workers=2, out=tmp_path,
                       t_final=T_CONTRACT, plots=False, progress=False)
    for name in CONTROLLER_NAMES:
        s = res.summary[name]
        assert s["flights"] == 2 and s["success_rate"] == 1.0, (name, s)


rotorpy = pytest.importorskip("rotorpy", reason="RotorPy is an extra: pip install 'quadmpc[rotorpy]'")


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_every_controller_flies_in_rotorpy(name):
    from rotorpy.environments import Environment
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.hummingbird_params import quad_params as hummingbird
    from rotorpy.vehicles.multirotor import Multirotor

    from quadmpc.integrations.rotorpy import RotorPyController
    traj = ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]), radius=np.array([0.5, 0.5, 0.0]),
                              freq=np.array([0.2, 0.2, 0.0]))
    try:
        ctrl = RotorPyController(quad_params, controller=name, trajectory=traj)
    except ValueError as e:
        # settings that cannot hold the Crazyflie up (thrust-to-weight 1.95) are refused with one
        # line naming the setting; such a controller flies the Hummingbird here instead
        assert "below g" in str(e) and "thrust_fraction" in str(e) and "\n" not in str(e), (name, e)
        quad_params = hummingbird
        ctrl = RotorPyController(quad_params, controller=name, trajectory=traj)
    f0 = traj.update(0.0)
    hover = np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    x0 = {"x": f0["x"], "v": f0["x_dot"], "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
          "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    env = Environment(vehicle=Multirotor(quad_params, initial_state=x0), controller=ctrl, trajectory=traj,
                      sim_rate=100)
    out = env.run(t_final=3.0, terminate=False, plot=False, animate_bool=False, verbose=False)
    # the interface works for every name (RotorPy's command dict, a plan where there is an MPC);
    # how well each tracks there is measured in test_rotorpy.py and docs/design/rotorpy.md
    # "Closed loop against SE3Control"
    assert np.all(np.isfinite(out["control"]["cmd_motor_speeds"])), name
    assert (ctrl.n_plans > 0) == REGISTRY[name].has_mpc, name
    assert ctrl.last_command is not None and ctrl.name == name
