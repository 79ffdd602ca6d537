"""Vehicle parameters: Table 1, presets, TOML loading and its errors."""
import math

import numpy as np
import pytest

from quadmpc.vehicle import EGO_PLANNER, PAPER, G, Vehicle, VehicleError, load_vehicle


def test_table1_values_and_derived_figures():
    v = PAPER
    assert (v.mass, v.k_f, v.k_n, v.k_m, v.arm, v.omega_max) == (0.98, 8.98132e-9, 1.1694e-10, 10.0, 0.26, 42000.0)
    np.testing.assert_allclose(np.diag(v.inertia), [2.64e-3, 2.64e-3, 4.96e-3])
    # 42,000 RPM gives about 15.8 N a motor and a thrust-to-weight ratio of about 6.6
    assert abs(v.k_f * 42000.0 ** 2 - 15.84) < 0.01
    assert abs(v.thrust_max / (v.mass * G) - 6.59) < 0.01
    assert abs(4 * v.k_f * v.hover_rpm ** 2 - v.mass * G) < 1e-12


def test_ego_planner_preset():
    assert EGO_PLANNER.k_m == 30.0 and EGO_PLANNER.omega_min == 1200.0 and EGO_PLANNER.omega_max == 35000.0
    assert EGO_PLANNER.mass == PAPER.mass and EGO_PLANNER.J == PAPER.J


def test_vehicle_is_frozen():
    with pytest.raises(Exception):
        PAPER.mass = 2.0


@pytest.mark.parametrize("kw, word", [
    (dict(mass=-1.0), "mass"), (dict(mass=0.0), "mass"), (dict(arm=0.0), "arm"),
    (dict(omega_min=50000.0), "omega_min"), (dict(J=((1, 0, 0), (0, -1, 0), (0, 0, 1))), "positive definite"),
    (dict(J=((1, 0.5, 0), (0, 1, 0), (0, 0, 1))), "symmetric"), (dict(k_f=math.nan), "k_f"),
])
def test_invalid_parameters_name_the_field(kw, word):
    with pytest.raises(VehicleError, match=word):
        Vehicle(**kw)


def test_toml_round_trip(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text('preset = "paper"\nmass = 1.2\nJ = [3e-3, 3e-3, 5e-3]\nlayout = "x"\narm = 0.2\n')
    v = load_vehicle(f)
    assert v.mass == 1.2 and v.arm == 0.2
    np.testing.assert_allclose(np.linalg.norm(np.array(v.rotor_positions)[:, :2], axis=1), 0.2)


@pytest.mark.parametrize("text, word", [
    ("mass = 1.0\nspeed = 3\n", "unknown key 'speed'"),
    ("mass = -1.0\n", "mass"),
    ("J = [[1e-3, 0, 0], [0, -1e-3, 0], [0, 0, 1e-3]]\n", "positive definite"),
    ("omega_min = 50000.0\n", "omega_min"),
    ("mass = nan\n", "mass"),
    ("mass = \n", "TOML"),
    ('mass = "heavy"\n', "mass"),
    ('preset = "nope"\n', "preset"),
])
def test_toml_errors_name_the_problem(tmp_path, text, word):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(VehicleError, match=word) as e:
        load_vehicle(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value)
