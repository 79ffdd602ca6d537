"""The command line for a user's own vehicle and path: presets, --vehicle, --speed, the warning."""
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from quadmpc.cli import main
from quadmpc.vehicle import PRESETS, G

SQUARE = "x,y,z\n0,0,1\n2,0,1\n2,2,1.5\n0,2,1\n0,0,1\n"


def _one_line_error(capsys, argv, word):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert word in err, err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_vehicles_lists_every_preset_with_its_figures(capsys):
    assert main(["vehicles"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(PRESETS)
    for line, (name, v) in zip(lines, PRESETS.items()):
        m = re.match(r"(\S+)\s+mass\s+([\d.]+) kg\s+thrust/weight\s+([\d.]+)\s+hover\s+(\d+) RPM\s+"
                     r"motor time constant\s+([\d.]+) ms", line)
        assert m, line
        assert m.group(1) == name
        assert float(m.group(2)) == pytest.approx(v.mass, abs=5e-4)
        # thrust-to-weight from first principles: 4 k_f omega_max^2 / (m g)
        assert float(m.group(3)) == pytest.approx(4 * v.k_f * v.omega_max ** 2 / (v.mass * G), abs=5e-3)
        assert float(m.group(4)) == pytest.approx(np.sqrt(v.mass * G / (4 * v.k_f)), abs=0.5)
        assert float(m.group(5)) == pytest.approx(1e3 / v.k_m, abs=0.05)


def test_run_a_path_on_a_preset(tmp_path, capsys):
    f = tmp_path / "square.csv"
    f.write_text(SQUARE)
    # the preset's rigid body (--aero off): the controllers model no drag, and RotorPy's rotor drag
    # on the Hummingbird leaves 0.29 m of lag on this path (docs/design/aerodynamics-and-wind.md "Aerodynamics and wind")
    assert main(["run", "--waypoints", str(f), "--vehicle", "hummingbird", "--aero", "off", "--speed", "1.5",
                 "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    c = obj["controllers"]["proposed"]
    assert c["status"] == "ok" and max(c["max_error"]) < 0.1


def test_run_with_a_toml_preset_file(tmp_path, capsys):
    v = tmp_path / "cf.toml"
    v.write_text('preset = "crazyflie"\nmass = 0.032\nname = "cf-deck"\n')
    f = tmp_path / "hop.csv"
    f.write_text("x,y,z\n0,0,1\n0.5,0,1\n")
    assert main(["run", "--waypoints", str(f), "--vehicle", str(v), "--json", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["controllers"]["proposed"]["status"] == "ok"


def test_a_path_too_fast_for_the_vehicle_warns_on_stderr_before_flying(tmp_path, capsys):
    f = tmp_path / "square.csv"
    f.write_text(SQUARE)
    assert main(["run", "--waypoints", str(f), "--vehicle", "crazyflie", "--speed", "6", "--json", "--quiet"]) == 0
    cap = capsys.readouterr()
    warnings = [line for line in cap.err.splitlines() if "warning:" in line]
    assert len(warnings) == 1 and "vehicle 'crazyflie' gives at most" in warnings[0]
    json.loads(cap.out)  # stdout stays one JSON object
    assert main(["run", "--waypoints", str(f), "--vehicle", "crazyflie", "--speed", "1", "--json", "--quiet"]) == 0
    assert "warning:" not in capsys.readouterr().err


@pytest.mark.parametrize("argv, word", [
    (["run", "aggressive", "--vehicle", "crazyfly"], "unknown vehicle 'crazyfly'"),
    (["run", "aggressive", "--vehicle", "missing.toml"], "missing.toml: cannot read"),
    (["run", "aggressive", "--speed", "2"], "--speed applies to --waypoints paths only"),
    (["campaign", "aggressive", "--runs", "1", "--vehicle", "crazyfly"], "unknown vehicle 'crazyfly'"),
])
def test_bad_vehicle_or_speed_is_one_line_exit_2(capsys, argv, word):
    _one_line_error(capsys, argv, word)


@pytest.mark.parametrize("text, speed, word", [
    ("t,x,y,z\n0,0,0,1\n1,1,0,1\n", "2", "has a t column"),
    ("x,y,z\n0,0,1\n1,0,1\n", "-1", "speed must be a positive"),
    ("x,y,z\n0,0,1\n1,0,1\n", "nan", "speed must be a positive"),
    ("x,y,z\n0,0,1\n0,0,1\n", "1", "repeats the previous one"),
])
def test_bad_path_speed_is_one_line_exit_2(tmp_path, capsys, text, speed, word):
    f = tmp_path / "w.csv"
    f.write_text(text)
    _one_line_error(capsys, ["run", "--waypoints", str(f), "--speed", speed], word)


def test_help_imports_neither_numpy_nor_the_library():
    code = ("import sys\nfrom quadmpc.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = {'numpy', 'scipy', 'numba', 'matplotlib', 'dask', 'osqp', 'daqp'}\n"
            "print(sorted(heavy & {m.split('.')[0] for m in sys.modules}))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"
