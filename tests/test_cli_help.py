"""The command line's help: read from the registry, every option explained, light to print."""
import argparse
import subprocess
import sys
from types import SimpleNamespace

import pytest

from quadmpc.cli import UsageError, _controllers, _scenario_after_controller, _table, build_parser
from quadmpc.control.registry import CONTROLLER_NAMES, REGISTRY

HEAVY = ("numpy", "numba", "scipy", "matplotlib", "dask", "distributed", "osqp", "daqp", "pandas")


def _subparsers():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _help(name):
    return " ".join(_subparsers()[name].format_help().split())   # wrapped lines joined


@pytest.mark.parametrize("command", ["run", "campaign"])
def test_help_lists_every_registered_controller_with_its_summary(command):
    text = _help(command)
    for name, spec in REGISTRY.items():
        assert f"{name} {' '.join(spec.summary.split())}" in text, name
    assert "all every one of them" in text


def test_the_registry_reads_its_names_and_summaries_from_the_light_table():
    from quadmpc.control.names import CONTROLLER_NAMES as LIGHT, SUMMARIES
    assert LIGHT == CONTROLLER_NAMES
    assert {n: s.summary for n, s in REGISTRY.items()} == SUMMARIES


@pytest.mark.parametrize("name", sorted(_subparsers()))
def test_every_option_has_a_help_line_and_shows_its_default(name):
    sub = _subparsers()[name]
    for action in sub._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help and action.help.strip(), f"{name} {action.option_strings or action.dest}: no help"
        unset = action.default is None or action.default is False or action.default == [] \
            or action.default == argparse.SUPPRESS           # 0 is a default to show, not an unset one
        if action.option_strings and not unset:
            line = " ".join(sub.format_help().split())
            assert "default" in action.help or f"(default: {action.default})" in line, (name, action.dest)


def test_version_prints_the_package_version():
    from quadmpc import __version__
    done = subprocess.run([sys.executable, "-m", "quadmpc.cli", "--version"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"quadmpc {__version__}"


def test_arena_help_says_why_its_controllers_option_differs_from_runs():
    arena = next(a for a in _subparsers()["arena"]._actions if "--controllers" in a.option_strings)
    assert arena.nargs == "+" and "one or several" in arena.help and "own set" in arena.help


def test_run_help_covers_waypoints_paths_and_what_out_writes():
    text = _help("run")
    assert "t,x,y,z[,yaw]" in text and "x,y,z[,yaw] (a path" in text and "--speed" in text
    out = next(a for a in _subparsers()["run"]._actions if "--out" in a.option_strings)
    assert "log" in out.help and "figure" in out.help
    assert "m^2" in text and "lower is better" in text and "seconds" in text


def test_controller_takes_one_name_or_several_the_same_way_in_run_and_campaign():
    subs = _subparsers()
    run = next(a for a in subs["run"]._actions if "--controller" in a.option_strings)
    campaign = next(a for a in subs["campaign"]._actions if "--controller" in a.option_strings)
    assert (run.nargs, type(run), run.default) == (campaign.nargs, type(campaign), campaign.default)
    parser = build_parser()
    args = parser.parse_args(["run", "aggressive", "--controller", "pid-ff", "robust", "--controller", "mpc-pid"])
    assert _controllers(args.controller) == ["pid-ff", "robust", "mpc-pid"]
    assert _controllers(None) == ["proposed"]
    assert _controllers(["all"]) == list(CONTROLLER_NAMES)
    scenario = SimpleNamespace(attitude_only=False, controllers=("pid-ff", "proposed"))
    assert _controllers(["all"], scenario) == ["pid-ff", "proposed"] + [
        n for n in CONTROLLER_NAMES if n not in ("pid-ff", "proposed")]
    with pytest.raises(UsageError, match="unknown controller 'bogus'"):
        _controllers(["proposed", "bogus"])


@pytest.mark.parametrize("argv, scenario, names", [
    (["run", "--controller", "robust", "pid-ff", "aggressive"], "aggressive", ["robust", "pid-ff"]),
    (["run", "lemniscate", "--controller", "robust", "pid-ff"], "lemniscate", ["robust", "pid-ff"]),
    (["campaign", "--controller", "robust", "acrobatic", "--runs", "2"], "acrobatic", ["robust"]),
    (["run", "--controller", "bogus"], "bogus", None),      # then named as an unknown scenario
])
def test_a_scenario_written_after_the_controller_names_is_the_scenario(argv, scenario, names):
    args = build_parser().parse_args(argv)
    _scenario_after_controller(args)
    assert (args.scenario, args.controller) == (scenario, names)


def test_campaign_without_a_scenario_is_a_usage_error():
    args = build_parser().parse_args(["campaign", "--controller", "robust", "--runs", "2"])
    with pytest.raises(UsageError, match="required: scenario"):
        _scenario_after_controller(args)


def test_the_table_puts_the_paper_row_under_ours_in_the_windows_the_paper_reports():
    ours = SimpleNamespace(controller="proposed", status="ok", mse={"0-10": [0.5, 0.04, 0.3], "2-3": [1e-3] * 3})
    other = SimpleNamespace(controller="robust", status="ok", mse={"0-10": [0.1, 0.01, 0.2], "2-3": [1e-4] * 3})
    lines = _table([ours, other], ["0-10", "2-3"], paper={"proposed": {"0-10": [0.467, 0.0373, 0.2753]}}).splitlines()
    assert lines[0].split()[1:] == ["0-10", "s", "2-3", "s"]
    assert lines[1].startswith("proposed ") and "[0.5, 0.04, 0.3]" in lines[1]
    assert lines[2].startswith("proposed (paper) ") and "[0.467, 0.0373, 0.275]" in lines[2]
    assert lines[2].count("[") == 1               # no paper number in a window the paper has none for
    assert lines[3].startswith("robust ") and len(lines) == 4


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["campaign", "--help"]])
def test_help_imports_nothing_heavy(argv):
    probe = ("import sys\nfrom quadmpc.cli import main\n"
             "try:\n    main(" + repr(argv) + ")\nexcept SystemExit:\n    pass\n"
             f"print('HEAVY', ' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    heavy = done.stdout.rsplit("HEAVY", 1)[1].split()
    assert heavy == [], heavy
