"""Bad input: one clear line naming the problem, exit status 2, no traceback,
nothing already written destroyed; and property-based tests of the file loaders."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadmpc.cli import main
from quadmpc.references import InvalidReferenceError, WaypointReference, load_waypoints_csv
from quadmpc.vehicle import Vehicle, VehicleError, load_vehicle


def _one_line_error(capsys, argv, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadmpc: error:") and err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    return err


@pytest.mark.parametrize("text, words", [
    ("", ("empty",)),
    ("t,x,y,z\n", ("at least 2 waypoint rows",)),
    ("t,x,y,z\n0,0,0,1\n1,2,0", ("line 3",)),                  # truncated last line
    ("t,x,y,z\n0,0,0,1\n1,abc,0,1\n", ("line 3", "abc")),       # non-numeric
    ("t,x,y,z\n0,0,0,1\n1,nan,0,1\n", ("line 3", "not finite")),
    ("t,x,y,z\n0,0,0,1\n2,1,0,1\n1,2,0,1\n", ("line 4", "not greater")),
])
def test_bad_waypoint_csv(tmp_path, capsys, text, words):
    f = tmp_path / "wp.csv"
    f.write_text(text)
    err = _one_line_error(capsys, ["run", "--waypoints", str(f)], *words)
    assert str(f) in err
    assert f.read_text() == text           # the input is never touched


@pytest.mark.parametrize("toml, words", [
    ("mass = 1.0\nwheels = 4\n", ("wheels",)),
    ("mass = -1.0\n", ("mass",)),
    ("J = [[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]\n", ("J",)),
    ("omega_min = 5000.0\nomega_max = 4000.0\n", ("omega_min",)),
    ("mass = [1.0\n", ("v.toml",)),                          # not TOML at all
])
def test_bad_vehicle_toml(tmp_path, capsys, toml, words):
    f = tmp_path / "v.toml"
    f.write_text(toml)
    _one_line_error(capsys, ["run", "aggressive", "--plan-only", "--vehicle", str(f)], *words)


@pytest.mark.parametrize("argv, words", [
    (["run", "nowhere"], ("unknown scenario 'nowhere'",)),
    (["run", "aggressive", "--controller", "lqr"], ("unknown controller 'lqr'",)),
    (["run", "aggressive", "--seed", "x"], ("--seed",)),
    (["reproduce", "--frobnicate"], ("unknown option '--frobnicate'",)),
    (["campaign", "aggressive", "--runs", "0"], ("runs", ">= 1")),
    (["campaign", "aggressive", "--runs", "-3"], ("runs", ">= 1")),
])
def test_bad_names_and_options(capsys, argv, words):
    _one_line_error(capsys, argv, *words)


def test_nothing_already_written_is_destroyed(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "aggressive_proposed.csv"
    keep.write_text("an earlier result\n")
    f = tmp_path / "v.toml"
    f.write_text("mass = -1.0\n")
    _one_line_error(capsys, ["run", "aggressive", "--vehicle", str(f), "--out", str(out)], "mass")
    assert keep.read_text() == "an earlier result\n"


# Property-based: the loaders accept a file or refuse it with their own clear error ----------------
_cell = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr),
                  st.integers(-5, 100).map(str), st.sampled_from(["", "x", "1e400", "-", " 3 ", "nan", "inf"]))
_row = st.lists(_cell, min_size=0, max_size=6).map(",".join)
_csv = st.tuples(st.sampled_from(["t,x,y,z", "t,x,y,z,yaw", "x,y,z", "", "t;x;y;z"]),
                 st.lists(_row, max_size=8)).map(lambda hr: "\n".join([hr[0], *hr[1]]))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=_csv)
def test_waypoint_loader_accepts_or_refuses_clearly(tmp_path, text):
    f = tmp_path / "wp.csv"
    f.write_text(text)
    try:
        ref = load_waypoints_csv(f)
    except InvalidReferenceError as e:
        msg = str(e)
        assert "\n" not in msg and str(f) in msg
        return
    assert isinstance(ref, WaypointReference)
    assert np.all(np.isfinite(ref.positions(np.linspace(0.0, ref.duration, 7))))


_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10 ** 6),
                   st.text(max_size=3), st.booleans(),
                   st.lists(st.floats(-1e3, 1e3), max_size=4),
                   st.lists(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), min_size=3, max_size=3))
_keys = st.sampled_from(["mass", "arm", "J", "k_f", "k_n", "k_m", "omega_min", "omega_max", "layout",
                         "name", "preset", "rotor_positions", "rotor_spins", "color"])


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
    if isinstance(v, str):
        return '"' + v.replace("\\", "").replace('"', "") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(entries=st.dictionaries(_keys, _value, max_size=5))
def test_vehicle_loader_accepts_or_refuses_clearly(tmp_path, entries):
    f = tmp_path / "v.toml"
    f.write_text("".join(f"{k} = {_toml_value(v)}\n" for k, v in entries.items()))
    try:
        v = load_vehicle(f)
    except VehicleError as e:
        assert "\n" not in str(e) and str(f) in str(e)
        return
    assert isinstance(v, Vehicle) and v.mass > 0 and v.omega_max > v.omega_min
