"""Vehicle presets: RotorPy's published airframes, by name and from a TOML file.

The Crazyflie and Hummingbird presets are stored in quadmpc (``quadmpc/data``) and built
through ``vehicle_from_rotorpy``; when RotorPy is installed they must equal what its own
parameter modules give, in every field. Those comparisons are skipped only when RotorPy is
not installed.
"""
import importlib
import importlib.util
from dataclasses import fields

import numpy as np
import pytest

from quadmpc.vehicle import (CRAZYFLIE, HUMMINGBIRD, PAPER, PRESET_SOURCES, PRESETS, G, Vehicle, VehicleError,
                             get_vehicle, load_vehicle, rotorpy_params, vehicle_from_rotorpy)

HAVE_ROTORPY = importlib.util.find_spec("rotorpy") is not None
needs_rotorpy = pytest.mark.skipif(not HAVE_ROTORPY, reason="RotorPy is not installed: pip install 'quadmpc[rotorpy]'")
ROTORPY_MODULES = {"crazyflie": "rotorpy.vehicles.crazyflie_params",
                   "hummingbird": "rotorpy.vehicles.hummingbird_params"}


def _rotorpys_own(name):
    return importlib.import_module(ROTORPY_MODULES[name]).quad_params


def _same_value(a, b):
    """Equal value and kind: arrays of the same dtype and shape, numbers of the same type."""
    if isinstance(b, dict):
        return isinstance(a, dict) and a.keys() == b.keys() and all(_same_value(a[k], b[k]) for k in b)
    if isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    return type(a) is type(b) and a == b




@needs_rotorpy
@pytest.mark.parametrize("name", ROTORPY_MODULES)
def test_stored_parameters_are_rotorpys_published_dict(name):
    ours, theirs = rotorpy_params(name), _rotorpys_own(name)
    assert ours.keys() == theirs.keys()
    for key in theirs:
        assert _same_value(ours[key], theirs[key]), (key, ours[key], theirs[key])


@needs_rotorpy
@pytest.mark.parametrize("name", ROTORPY_MODULES)
def test_preset_equals_vehicle_from_rotorpys_dict_in_every_field(name):
    want = vehicle_from_rotorpy(_rotorpys_own(name), name=name)
    got = PRESETS[name]
    for f in fields(Vehicle):
        if f.name.startswith("_"):
            continue
        assert getattr(got, f.name) == getattr(want, f.name), f.name   # exact: the same floats
    np.testing.assert_array_equal(got.mixer, want.mixer)
    np.testing.assert_array_equal(got.inertia, want.inertia)


def test_rotorpy_presets_figures():
    """Hand-computed from RotorPy's numbers: hover omega = sqrt(m g / (4 k_eta)) rad/s,
    T/W = 4 k_eta omega_max^2 / (m g), tau = tau_m."""
    for v, m, k_eta, w_max, tau, d in ((CRAZYFLIE, 0.03, 2.3e-8, 2500.0, 0.072, 0.043),
                                       (HUMMINGBIRD, 0.5, 5.57e-6, 1500.0, 0.005, 0.17)):
        w_hover = np.sqrt(m * G / (4 * k_eta))
        assert v.hover_rpm == pytest.approx(w_hover * 60 / (2 * np.pi), rel=1e-12)
        assert v.thrust_to_weight == pytest.approx(4 * k_eta * w_max ** 2 / (m * G), rel=1e-12)
        assert v.motor_time_constant == pytest.approx(tau, rel=1e-12)
        assert v.omega_min == 0.0
        np.testing.assert_allclose(np.hypot(*np.array(v.rotor_positions)[:, :2].T), d, rtol=1e-9)
    assert CRAZYFLIE.thrust_to_weight == pytest.approx(1.954, abs=1e-3)
    assert HUMMINGBIRD.thrust_to_weight == pytest.approx(10.220, abs=1e-3)


def test_rotorpy_params_is_a_fresh_copy():
    a = rotorpy_params("crazyflie")
    a["mass"] = 1.0
    a["rotor_pos"]["r1"][0] = 9.0
    assert rotorpy_params("crazyflie")["mass"] == 0.03
    assert rotorpy_params("crazyflie")["rotor_pos"]["r1"][0] != 9.0
    with pytest.raises(VehicleError, match="unknown RotorPy preset 'paper'"):
        rotorpy_params("paper")


def test_every_preset_names_its_source():
    assert PRESET_SOURCES.keys() == PRESETS.keys()
    assert "crazyflie_params.py" in PRESET_SOURCES["crazyflie"]
    assert "hummingbird_params.py" in PRESET_SOURCES["hummingbird"]
    for name, v in PRESETS.items():
        assert v.name == name


def test_toml_preset_starts_from_the_named_vehicle(tmp_path):
    f = tmp_path / "heavy_cf.toml"
    f.write_text('preset = "crazyflie"\nmass = 0.035\nname = "cf-with-deck"\n')
    v = load_vehicle(f)
    assert v.mass == 0.035 and v.name == "cf-with-deck"
    for name in ("J", "k_f", "k_n", "k_m", "omega_min", "omega_max", "rotor_positions", "rotor_spins"):
        assert getattr(v, name) == getattr(CRAZYFLIE, name), name
    f.write_text('preset = "hummingbird"\narm = 0.34\n')   # the layout scales with the arm
    v = load_vehicle(f)
    # RotorPy's arm is d * 0.70710678118 * sqrt(2) = d (1 - 9.3e-12): 0.34 is 2 (1 + 9.3e-12) times it
    np.testing.assert_allclose(np.array(v.rotor_positions), 2 * np.array(HUMMINGBIRD.rotor_positions), rtol=2e-11)


def test_get_vehicle_takes_a_name_a_file_or_a_vehicle(tmp_path):
    assert get_vehicle("crazyflie") is CRAZYFLIE
    assert get_vehicle(PAPER) is PAPER
    f = tmp_path / "mine.toml"
    f.write_text('preset = "paper"\nmass = 1.1\n')
    assert get_vehicle(str(f)).mass == 1.1
    with pytest.raises(VehicleError, match="unknown vehicle 'crazyfly'.*crazyflie.*FILE.toml"):
        get_vehicle("crazyfly")
    with pytest.raises(VehicleError, match="cannot read"):
        get_vehicle(tmp_path / "missing.toml")
