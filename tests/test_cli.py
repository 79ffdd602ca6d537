"""The command line: JSON shape, one-line errors with exit status 2."""
import json
import subprocess
import sys

import numpy as np
import pytest

from quadmpc.cli import main


def test_scenarios_lists_every_scenario(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("attitude", "attitude-disturbed", "aggressive", "lemniscate", "acrobatic", "aggressive-disturbed"):
        assert name in out


def test_run_plan_only_json_shape(capsys):
    assert main(["run", "aggressive", "--plan-only", "--json", "--quiet"]) == 0
    out = capsys.readouterr().out
    obj = json.loads(out)
    assert obj["scenario"] == "aggressive" and obj["seed"] == 0
    c = obj["controllers"]["proposed"]
    assert c["status"] == "ok"
    assert set(c["mse"]) == {"0-10", "10-20", "0-20"}
    assert all(len(v) == 3 for v in c["mse"].values())
    assert len(c["rmse"]) == 3 and len(c["max_error"]) == 3
    assert c["mse"]["10-20"][0] < 1e-4  # the plan-only floor of Eq. (45)


@pytest.mark.parametrize("argv, word", [
    (["run", "nope"], "unknown scenario 'nope'"),
    (["run", "aggressive", "--controller", "bogus"], "unknown controller 'bogus'"),
    (["run", "aggressive", "--windows", "9-3"], "window '9-3'"),
    (["run", "aggressive", "--bogus-option"], "unknown option '--bogus-option'"),
    (["run", "aggressive", "extra"], "unrecognized arguments: extra"),
    (["frobnicate"], "invalid choice"),
    (["run", "aggressive", "--wind", "breeze:3"], "--wind 'breeze:3'"),
    (["run", "aggressive", "--wind", "constant:1,x,0"], "expected numbers"),
    (["run", "aggressive", "--wind", "dryden:0,0,0"], "airspeed"),
    (["run", "aggressive", "--aero", "maybe"], "invalid choice"),
    (["run", "aggressive", "--wind", "constant:1,0,0", "--plan-only"], "closed-loop"),
])
def test_bad_input_is_one_line_exit_2(capsys, argv, word):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert word in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_vehicle_file_names_the_key(tmp_path, capsys):
    f = tmp_path / "v.toml"
    f.write_text("mass = 1.0\nwheels = 4\n")
    assert main(["run", "aggressive", "--vehicle", str(f), "--plan-only"]) == 2
    err = capsys.readouterr().err
    assert "wheels" in err and str(f) in err


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    assert main(["run", "aggressive", "--plan-only", "--out", str(blocker / "sub")]) == 2
    assert "cannot be written" in capsys.readouterr().err
    assert blocker.read_text() == "keep me"


def test_console_entry_point_runs():
    r = subprocess.run([sys.executable, "-m", "quadmpc.cli", "run", "nope"], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown scenario" in r.stderr and "Traceback" not in r.stderr


def _waypoints_csv(tmp_path, rows=None):
    f = tmp_path / "wp.csv"
    rows = rows or ["t,x,y,z,yaw"] + [f"{t},{np.cos(t / 2)},{np.sin(t / 2)},{1 + 0.1 * t},0" for t in range(0, 9)]
    f.write_text("\n".join(rows) + "\n")
    return f


def test_run_waypoints_json_halves_and_start(tmp_path, capsys):
    f = _waypoints_csv(tmp_path)
    assert main(["run", "--waypoints", str(f), "--json", "--quiet", "--start", "0,0,0.5", "--out",
                 str(tmp_path / "out")]) == 0
    obj = json.loads(capsys.readouterr().out)
    c = obj["controllers"]["proposed"]
    assert c["status"] == "ok" and set(c["mse"]) == {"0-4", "4-8"}
    assert c["mse"]["4-8"][2] < 1e-2            # tracks the climb after the start offset
    assert (tmp_path / "out" / "wp_proposed.csv").exists() and (tmp_path / "out" / "wp.png").exists()


@pytest.mark.parametrize("rows, word", [
    (["t,x,y,z", "0,0,0,1", "1,1,0,nan"], "not finite"),
    (["t,x,y,z", "0,0,0,1", "0,1,0,1"], "is not greater than"),
    (["t,x,y", "0,0,0"], "line"),
])
def test_bad_waypoint_file_is_one_line_exit_2(tmp_path, capsys, rows, word):
    f = _waypoints_csv(tmp_path, rows)
    assert main(["run", "--waypoints", str(f)]) == 2
    err = capsys.readouterr().err
    assert word in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("argv, word", [
    (["run"], "either a SCENARIO or --waypoints"),
    (["run", "aggressive", "--start", "1,2,3"], "--start applies"),
    (["run", "aggressive", "--windows", "0-30"], "lasts 20 s"),
])
def test_run_argument_combinations_are_checked(capsys, argv, word):
    assert main(argv) == 2
    assert word in capsys.readouterr().err


def test_run_baseline_json_shape(capsys):
    assert main(["run", "lemniscate", "--controller", "pid-ff", "--json", "--quiet"]) == 0
    obj = json.loads(capsys.readouterr().out)
    c = obj["controllers"]["pid-ff"]
    assert c["status"] == "ok" and set(c) == {"status", "mse", "rmse", "max_error", "mpc_solve_ms", "mpc_failures"}
    assert c["mpc_solve_ms"] is None and c["mpc_failures"] == 0   # no MPC in pid-ff


def _subcommands():
    """(name, parser) of every subcommand of the CLI, read from the parser itself."""
    import argparse
    from quadmpc.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sorted(sub.choices.items())


def _required(parser):
    """Placeholder values of a parser's required arguments (they parse; nothing runs)."""
    out = []
    for a in parser._actions:
        if not a.option_strings and a.nargs is None:
            out.append(str(a.choices[0]) if a.choices else "1")
        elif a.option_strings and a.required:
            out += [a.option_strings[-1], "1"]
    return out


def test_every_subcommand_is_covered():
    _, subs = _subcommands()
    assert {"scenarios", "vehicles", "run", "reproduce", "bench", "campaign"} <= {n for n, _ in subs}


@pytest.mark.parametrize("name", [n for n, _ in _subcommands()[1]])
def test_abbreviated_options_are_unknown_options(name):
    """Every long option of every subcommand, shortened by one letter, is refused and named,
    not taken for the option it abbreviates (--win is neither --wind nor --windows)."""
    from quadmpc.cli import UsageError
    parser, subs = _subcommands()
    sub = dict(subs)[name]
    known = {s for a in sub._actions for s in a.option_strings}
    options = sorted(s for s in known if s.startswith("--"))
    assert "--help" in options
    for option in options:
        short = option[:-1]
        if short in known or len(short) < 3:
            continue
        with pytest.raises(UsageError, match=f"unknown option '{short}' of 'quadmpc {name}'"):
            parser.parse_args([name, *_required(sub), short])


@pytest.mark.parametrize("name", [n for n, _ in _subcommands()[1]])
def test_an_unknown_option_is_one_line_exit_2(capsys, name):
    sub = dict(_subcommands()[1])[name]
    assert main([name, *_required(sub), "--hel"]) == 2
    err = capsys.readouterr().err
    assert err == f"quadmpc: error: unknown option '--hel' of 'quadmpc {name}' (see 'quadmpc {name} --help')\n"


@pytest.mark.parametrize("argv, option, command", [
    (["run", "aggressive", "--win", "2,1,0"], "--win", "quadmpc run"),       # --wind's and --windows' prefix
    (["run", "--win=2,1,0", "aggressive"], "--win", "quadmpc run"),
    (["campaign", "nope", "--run", "3"], "--run", "quadmpc campaign"),   # named before the missing --runs
    (["--hel"], "--hel", "quadmpc"),
])
def test_unknown_option_is_named(capsys, argv, option, command):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"unknown option '{option}' of '{command}'" in err and err.count("\n") == 1
@pytest.mark.parametrize("extra, why", [([], "no aerodynamic coefficients"),
                                        (["--vehicle", "hummingbird", "--aero", "off"], "--aero off")])
def test_a_wind_that_cannot_act_gets_one_warning_line(capsys, extra, why):
    """The paper's vehicle has no aerodynamics (nor one with --aero off): --wind warns in one
    line, and the flight is the windless one."""
    argv = ["run", "aggressive", "--controller", "pid-ff", "--json", "--quiet", "--windows", "0-2"] + extra
    assert main(argv + ["--wind", "constant:3,0,0"]) == 0
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if "--wind" in ln]
    assert len(lines) == 1 and why in lines[0] and "Traceback" not in err
    assert main(argv) == 0
    calm = capsys.readouterr().out
    assert json.loads(out)["controllers"]["pid-ff"]["mse"] == json.loads(calm)["controllers"]["pid-ff"]["mse"]


def test_version_prints_the_package_version(capsys):
    import quadmpc
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out == f"quadmpc {quadmpc.__version__}\n"
