"""The controllers' compiled attitude-rate path flies the same flight as the Python chain."""
import numpy as np
import pytest

from quadmpc.control.controllers import MPCController, make_controller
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


def test_only_eq27_upright_takes_the_compiled_path():
    assert make_controller("proposed", PAPER).compiled
    assert make_controller("paper-literal", PAPER).compiled
    assert not make_controller("mpc-pid", PAPER).compiled   # a cascaded PID attitude law
    assert make_controller("proposed", PAPER, mpc_overrides={"inverted": True}).compiled
