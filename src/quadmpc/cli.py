"""The ``quadmpc`` command: a thin layer over the library.

Every error a user can cause (a bad file, an unknown name, an impossible value) ends
with one line on stderr naming the problem and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

# numpy and the library are imported by the commands that need them, so 'quadmpc --help'
# imports neither (docs/design/packaging-and-layers.md "Packaging and imports").

from .extras import MissingExtraError
from .jsonout import dumps

__all__ = ["main"]


class UsageError(Exception):
    """A problem with what the user asked for; printed as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    """Errors as UsageError; options only by their full names (an abbreviation such as
    ``--wind`` is an unknown option, not ``--windows``)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise UsageError(message)

    def parse_args(self, args=None, namespace=None):
        argv = list(sys.argv[1:] if args is None else args)
        try:
            ns, extra = self.parse_known_args(argv, namespace)
        except UsageError:
            unknown = self._unknown_option(argv)   # name it, not what its absence left unparsed
            if unknown:
                raise UsageError(unknown) from None
            raise
        if extra:
            raise UsageError(self._unknown_option(argv) or f"unrecognized arguments: {' '.join(extra)}")
        return ns

    def _unknown_option(self, argv):
        """The error naming the first ``--option`` of ``argv`` that neither this parser nor the
        subcommand it names knows, or None."""
        parser, command = self, self.prog
        subcommands = {}
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                subcommands = action.choices
        for token in argv:
            if token == "--":
                break
            if parser is self and token in subcommands:
                parser, command = subcommands[token], f"{self.prog} {token}"
                continue
            if token.startswith("--"):
                name = token.split("=", 1)[0]
                if not any(name in a.option_strings for a in parser._actions):
                    return f"unknown option '{name}' of '{command}' (see '{command} --help')"
        return None


QUICK_REPRODUCE_S = 1.0
"""``reproduce --quick``: the length of every flight, s."""


class _HelpFormatter(argparse.HelpFormatter):
    """Help with every default shown (an option's help that does not name its default gets
    ``(default: X)`` when X is a value); a text of several lines (the list of controllers)
    keeps its lines, a one-line text is wrapped."""

    def _fill_text(self, text, width, indent):
        if "\n" in text:
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, [], argparse.SUPPRESS) or not action.option_strings:
            return text
        return f"{text} (default: {action.default})"


def _progress(quiet, text):
    if not quiet:
        print(text, file=sys.stderr, flush=True)


class Progress:
    """A one-line progress display on stderr: ``[k/n] what ... elapsed, ETA``.

    The ETA comes from flights during which numba compiled nothing, plus a compile's extra time
    for each kind of flight still to come (``kinds``, one per flight) that has not flown yet; while
    flights compile (a first run), the line says so instead (:mod:`quadmpc.compilewatch`). ``clock``
    (s) and ``compiles`` (a count of compilations so far) default to the wall clock and numba's events.
    """

    def __init__(self, total, quiet=False, clock=None, compiles=None, stream=None, kinds=None):
        import time

        from .compilewatch import CompileCounter, FlightEta
        self.total, self.quiet, self.done = max(int(total), 1), quiet, 0
        self._clock = clock if clock is not None else time.perf_counter
        self._compiles = compiles if compiles is not None else (CompileCounter() if not quiet else (lambda: 0))
        self._stream = stream
        self._eta = FlightEta(self.total, kinds)
        self.t0 = self._last = self._clock()
        self._last_compiles = self._compiles()

    def __call__(self, text):
        if self.quiet:
            return
        now, compiles = self._clock(), self._compiles()
        if self.done:
            self._eta.record(now - self._last, compiles > self._last_compiles)
        self._last, self._last_compiles = now, compiles
        print(f"[{self.done + 1}/{self.total}] {text} ({now - self.t0:.0f} s elapsed{self._eta.text()})",
              file=self._stream if self._stream is not None else sys.stderr, flush=True)
        self.done += 1


def _use_agg():
    """Draw without a display: the CLI only writes PNG files."""
    import matplotlib
    matplotlib.use("Agg")


def _save_figure(fig, path):
    import matplotlib.pyplot as plt

    from .plots import FIGURE_DPI
    fig.savefig(path, dpi=FIGURE_DPI)
    plt.close(fig)


def _out_dir(path):
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".quadmpc-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"output folder '{out}' cannot be written ({e.strerror or e})") from None
    return out


def _controllers(args, scenario=None):
    """The names of ``--controller NAME [NAME ...]`` (default ``proposed``), with ``all``: the
    scenario's own comparison first, then every other registered controller (the attitude
    tests fly Eq. (27) only: ``proposed`` and ``paper-literal``)."""
    from .control.names import CONTROLLER_NAMES
    names = []
    for arg in args or ["proposed"]:
        if arg == "all":
            if scenario is not None and scenario.attitude_only:
                names += ["proposed", "paper-literal"]
            else:
                names += list(scenario.controllers if scenario is not None else ()) + list(CONTROLLER_NAMES)
        elif arg in CONTROLLER_NAMES:
            names.append(arg)
        else:
            raise UsageError(f"unknown controller '{arg}' (known: {', '.join(sorted(CONTROLLER_NAMES))}, all)")
    return list(dict.fromkeys(names))


def _scenario_after_controller(args):
    """``run --controller robust aggressive``: ``--controller`` takes every word after it, so a
    scenario written after the names lands among them; give it back to ``args.scenario``."""
    from .control.names import CONTROLLER_NAMES
    names = args.controller or []
    if args.scenario is None and not getattr(args, "waypoints", None) and names \
            and names[-1] not in (*CONTROLLER_NAMES, "all"):
        args.scenario, args.controller = names[-1], names[:-1] or None
    if args.scenario is None and not getattr(args, "waypoints", None) and args.command == "campaign":
        raise UsageError("the following arguments are required: scenario")


def _controller_help(what):
    """The ``--controller`` help line of ``run`` and ``campaign``."""
    return (f"one or several controllers to {what} (listed below), or 'all' for every one "
            "(default: proposed)")


def _controller_epilog():
    """The registered controllers with their summaries, read from the registry's table."""
    from .control.names import CONTROLLERS
    width = max(len(name) for name, _, _ in CONTROLLERS)
    lines = ["controllers (--controller):"]
    import textwrap
    for name, _, summary in CONTROLLERS:
        lines += textwrap.wrap(summary, 79, initial_indent=f"  {name:<{width}}  ",
                               subsequent_indent=" " * (width + 4))
    lines.append(f"  {'all':<{width}}  every one of them (in 'run': the scenario's own comparison first)")
    return "\n".join(lines)


def _result_json(r):
    """One controller's entry of ``run --json``: null where there is no number, and the
    reason in ``null_reasons`` (field name -> why)."""
    import numpy as np

    from .metrics import EMPTY_WINDOW_REASON, NO_SAMPLE_REASON
    out = {"status": r.status, "mse": dict(r.mse), "rmse": r.rmse, "max_error": r.max_error,
           "mpc_solve_ms": None if r.mpc_solve_ms is None else
           {"median": r.mpc_solve_ms[0], "p99": r.mpc_solve_ms[1]}, "mpc_failures": r.mpc_failures}
    reasons = {}
    if any(v is None for v in r.mse.values()):
        reasons["mse"] = EMPTY_WINDOW_REASON
    for key in ("rmse", "max_error"):
        if not np.all(np.isfinite(out[key])):
            reasons[key] = NO_SAMPLE_REASON if r.log is not None and len(r.log) == 0 else r.status
    if reasons:
        out["null_reasons"] = reasons
    return out


def _table(results, windows, paper=None):
    """The MSE table of ``quadmpc run``; ``-`` where a window has no MSE, with a footnote.

    ``paper`` (controller -> {window: [x, y, z]}, a scenario's table) adds the paper's row
    under each controller the paper reports, in the windows it reports."""
    from .metrics import EMPTY_WINDOW_NOTE
    paper = paper or {}
    width = max([16] + [len(r.controller) + (8 if r.controller in paper else 0) for r in results])

    def cell(v):
        return f"{'[' + ', '.join(f'{x:.3g}' for x in v) + ']':>34}" if v is not None else f"{'-':>34}"
    lines = [f"{'controller':<{width}} " + " ".join(f"{w + ' s':>34}" for w in windows)]
    empty = False
    for r in results:
        cells = []
        for w in windows:
            v = r.mse.get(w)
            empty |= w in r.mse and v is None
            cells.append(cell(v))
        lines.append(f"{r.controller:<{width}} " + " ".join(cells) + ("" if r.status == "ok" else f"  ({r.status})"))
        rows = paper.get(r.controller)
        if rows and any(w in rows for w in windows):
            lines.append(f"{r.controller + ' (paper)':<{width}} "
                         + " ".join(cell(rows[w]) if w in rows else f"{'':>34}" for w in windows))
    if empty:
        lines.append(EMPTY_WINDOW_NOTE)
    return "\n".join(lines)


def cmd_scenarios(args):
    from .scenarios import SCENARIOS
    for s in SCENARIOS.values():
        print(f"{s.name:<22} Sec. {s.section:<6} {s.title}")
    return 0


def _run_one(sc, name, args, vehicle, windows, out, config=None, faults=(), wind=None):
    import numpy as np

    from .scenarios import run_scenario
    if args.plan_only and name in ("pid-ff", "paper-literal", "mpc-pid"):
        from .scenarios import RunResult
        floor = {"paper-literal": "proposed", "mpc-pid": "proposed"}.get(name)
        if floor is None:
            return RunResult(sc.name, name, "no plan-only floor (pid-ff has no MPC)", {},
                             np.full(3, np.nan), np.full(3, np.nan), None)
        r = run_scenario(sc, floor, seed=args.seed, vehicle=vehicle, windows=windows, plan_only=True)
        r.controller = name   # the same MPC and weights as proposed: the same floor
        return r
    r = run_scenario(sc, name, seed=args.seed, vehicle=vehicle, windows=windows, plan_only=args.plan_only,
                     config=config, faults=faults, wind=wind)
    if out is not None and r.log is not None:
        r.log.to_csv(out / f"{sc.name}_{name}.csv")
    return r


def _parse_start(text):
    import numpy as np
    try:
        start = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise UsageError(f"--start '{text}': expected x,y,z in metres") from None
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise UsageError(f"--start '{text}': expected three finite numbers x,y,z")
    return tuple(start)


def _waypoint_scenario(args):
    """A scenario from the user's CSV: at rest at the first waypoint (or --start), windows
    the first and second half of the flight."""
    from .references import load_waypoints_csv
    from .scenarios import Scenario
    ref = load_waypoints_csv(args.waypoints, speed=args.speed)
    if ref.duration <= 0.0:
        raise UsageError(f"{args.waypoints}: the waypoints span no time (last t = {ref.duration:g} s)")
    start = _parse_start(args.start) if args.start else tuple(ref.positions([0.0])[0])
    half = ref.duration / 2.0
    name = Path(args.waypoints).stem
    return Scenario(name, f"Waypoints from {args.waypoints}", "user", lambda: ref, start, ref.duration,
                    ((0.0, half), (half, ref.duration)), ("proposed",))


def cmd_run(args):
    from .metrics import format_window, parse_windows
    from .scenarios import get_scenario
    from .vehicle import PAPER, get_vehicle
    _scenario_after_controller(args)
    if (args.scenario is None) == (args.waypoints is None):
        raise UsageError("give either a SCENARIO or --waypoints FILE.csv (see 'quadmpc scenarios')")
    if args.start and not args.waypoints:
        raise UsageError("--start applies to --waypoints flights only")
    if args.speed is not None and not args.waypoints:
        raise UsageError("--speed applies to --waypoints paths only (a CSV without a t column)")
    if args.animate and not args.out:
        raise UsageError("--animate writes into the output folder: give --out DIR")
    if args.animate and args.plan_only:
        raise UsageError("--animate needs a flight; --plan-only flies none")
    if args.waypoints:
        sc = _waypoint_scenario(args)
    else:
        try:
            sc = get_scenario(args.scenario)
        except ValueError as e:
            raise UsageError(str(e)) from None
    vehicle = get_vehicle(args.vehicle) if args.vehicle else PAPER
    vehicle, wind = _aero_and_wind(args, vehicle)
    windows = parse_windows(args.windows) if args.windows else None
    if windows and any(b > sc.t_final + 1e-9 for _, b in windows):
        raise UsageError(f"--windows: the flight lasts {sc.t_final:g} s")
    names = _controllers(args.controller, sc)
    faults, config = _faults_and_config(args, sc)
    if args.plan_only and faults:
        raise UsageError("--fault needs a closed-loop flight, not --plan-only")
    out = _out_dir(args.out) if args.out else None
    _reference_warning(sc, vehicle)
    results = []
    progress = Progress(len(names), args.quiet or args.json)
    for name in names:
        progress(f"flying {name} on {sc.name}")
        results.append(_run_one(sc, name, args, vehicle, windows, out, config, faults, wind))
    if out is not None and not args.plan_only:
        flown = {r.controller: r for r in results if r.log is not None and len(r.log)}
        if flown:
            _use_agg()
            from .plots import attitude_figure, trajectory_figure
            figure = attitude_figure if sc.attitude_only else trajectory_figure
            _save_figure(figure(sc, flown), out / f"{sc.name}.png")
    if out is not None and args.animate:
        _animate(sc, results, vehicle, out, args.quiet or args.json)
    labels = [format_window(w) for w in (windows or sc.windows)]
    if args.json:
        print(dumps({"scenario": sc.name, "seed": args.seed,
                     "controllers": {r.controller: _result_json(r) for r in results}}))
    else:
        quantity = "attitude error in rad^2" if sc.attitude_only else "position error in m^2"
        print(f"{sc.title}: MSE per axis [x, y, z] of the {quantity}, windows in s of flight time; "
              "lower is better" + (" (plan only)" if args.plan_only else ""))
        print(_table(results, labels, paper=None if args.plan_only else sc.paper))
        from .control.registry import controller_spec
        for r in results:   # the planner's failed solves and compute: the Python planners, and any failure
            if r.mpc_solve_ms is not None and (r.mpc_failures or not controller_spec(r.controller).compiled):
                print(f"solves of {r.controller}: {r.mpc_failures or 0} failed, compute per plan "
                      f"{r.mpc_solve_ms[0]:.3g} ms (median), {r.mpc_solve_ms[1]:.3g} ms (p99)")
    return 0


def _aero_and_wind(args, vehicle):
    """The vehicle with its aerodynamics on or off (``--aero``) and the wind of ``--wind``
    (seeded by ``--seed``), or None; one line on stderr when the wind can have no effect."""
    from .vehicle import AERO_FIELDS
    from .wind import wind_from_spec
    if args.aero == "off" and vehicle.has_aero:
        vehicle = vehicle.with_(**{f: 0.0 for f in AERO_FIELDS})
    if args.wind is None:
        return vehicle, None
    if args.plan_only:
        raise UsageError("--wind needs a closed-loop flight, not --plan-only")
    try:
        wind = wind_from_spec(args.wind, seed=args.seed)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if not vehicle.has_aero:
        why = "its aerodynamics are off (--aero off)" if args.aero == "off" else "it has no aerodynamic coefficients"
        print(f"quadmpc: warning: --wind has no effect on vehicle '{vehicle.name}': {why}", file=sys.stderr,
              flush=True)
        return vehicle, None
    return vehicle, wind


def _animate(sc, results, vehicle, out, quiet):
    """An animation of each flight into ``out`` (``SCENARIO_CONTROLLER.gif`` or ``.mp4``)."""
    _use_agg()
    from .animation import write_flight_animation
    for r in results:
        if r.log is None:
            continue
        _progress(quiet, f"animating {r.controller} on {sc.name}")
        path, timing = write_flight_animation(r.log, vehicle, out / f"{sc.name}_{r.controller}",
                                              title=f"{sc.title}\n{r.controller}, vehicle {vehicle.name}")
        slow = "real time" if timing.slowdown == 1.0 else f"{timing.slowdown:.2g}x slower than real time"
        _progress(quiet, f"animation written to {path} ({timing.n_frames} frames, {slow})")


def _envelope(text):
    """``--envelope METRES``: a positive number (``inf``: no envelope)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}': expected a distance in metres, e.g. 10") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"'{text}': must be a positive distance in metres (inf: none)")
    return value


def _add_fault_options(p):
    """``--fault`` (repeatable) and ``--envelope`` on a subcommand."""
    p.add_argument("--fault", action="append", default=[], metavar="UNIT:TYPE[=VALUE]@START[-END]",
                   help="inject a fault (repeatable): position|velocity|acceleration|attitude|rate with "
                        "stuck|garbage|delayed[=S]|off, or motor1-motor4 with weak[=SHARE]|off; "
                        "e.g. position:stuck@8-8.5, rate:delayed=0.02@10, motor2:weak=0.8@5")
    p.add_argument("--envelope", type=_envelope, default=10.0, metavar="METRES",
                   help="a flight whose position leaves this tube around the reference is lost (default 10 m)")


def _faults_and_config(args, sc):
    """The parsed faults and the SimConfig of a ``run`` (its envelope)."""
    from .faults import parse_faults
    from .sim import SimConfig
    faults = parse_faults(args.fault, sc.t_final)     # FaultError: one line, exit 2
    envelope = None if args.envelope == float("inf") else args.envelope
    return faults, SimConfig(t_final=sc.t_final, envelope=envelope)


def _reference_warning(sc, vehicle):
    """One line on stderr, before the flight, if ``vehicle`` cannot fly the reference."""
    if sc.attitude_only:
        return
    from .references import reference_warning
    line = reference_warning(sc.make_reference(), vehicle, sc.t_final)
    if line:
        print(f"quadmpc: {line}", file=sys.stderr, flush=True)


def cmd_vehicles(args):
    """``quadmpc vehicles``: the presets, one line each."""
    from .vehicle import PRESET_SOURCES, PRESETS
    for name, v in PRESETS.items():
        print(f"{name:<12} mass {v.mass:6.3f} kg  thrust/weight {v.thrust_to_weight:5.2f}  "
              f"hover {v.hover_rpm:7.0f} RPM  motor time constant {1e3 * v.motor_time_constant:5.1f} ms  "
              f"({PRESET_SOURCES[name]})")
    return 0


def cmd_reproduce(args):
    from .report import reproduce
    out = _out_dir(args.out)
    _use_agg()
    path = reproduce(out, progress=lambda total, kinds=None: Progress(total, args.quiet, kinds=kinds),
                     t_final=QUICK_REPRODUCE_S if args.quick else None)
    print(f"report written to {path}")
    return 0


def cmd_bench(args):
    if args.mcu and (args.aero or args.campaign or args.gym):
        raise UsageError("--mcu, --campaign, --aero and --gym each run one part of the benchmark; give one")
    if args.mcu:
        return _bench_mcu(args)
    from .bench import format_bench, run_aero_bench, run_bench, run_campaign_bench, run_gym_bench
    say = lambda s: _progress(args.quiet or args.json, s)  # noqa: E731
    if sum((args.campaign, args.aero, args.gym)) > 1:
        raise UsageError("--campaign, --aero and --gym each run one part of the benchmark; give one")
    result = (run_gym_bench(quick=args.quick, progress=say) if args.gym else
              run_campaign_bench(quick=args.quick, progress=say) if args.campaign else
              run_aero_bench(quick=args.quick, progress=say) if args.aero else
              run_bench(quick=args.quick, progress=say))
    print(dumps(result) if args.json else format_bench(result))
    return 0


def _bench_mcu(args):
    from .export import EXPORTABLE
    from .export.mcu import MCUToolchainMissing, format_mcu, measure_mcu
    seconds = 2.0 if args.quick else 20.0
    results = []
    for name in ("proposed", "robust"):
        if name == "robust" and name in EXPORTABLE:   # its plan is exported in double; the M4F build is float32
            if not (args.quiet or args.json):
                print("robust: its whole step is exported in double only; the Cortex-M4F build is float32 (not measured)")
            continue
        if name not in EXPORTABLE:
            if not (args.quiet or args.json):
                print(f"{name}: not exported to C yet (quadmpc export-c takes {', '.join(EXPORTABLE)})")
            continue
        _progress(args.quiet or args.json, f"{name}: cross-building and replaying {seconds:g} s of aggressive on qemu")
        try:
            results.append(measure_mcu(name, "aggressive", seconds))
        except MCUToolchainMissing as e:
            raise UsageError(f"bench --mcu: {e}") from None
    print(dumps(results) if args.json else "\n".join(format_mcu(m) for m in results))
    return 0


def add_campaign_parser(subparsers):
    """Register ``quadmpc campaign`` on the CLI's subparsers."""
    p = subparsers.add_parser(
        "campaign", help="many seeded flights around a scenario, on a Dask cluster",
        description="Randomised flights (seeds 0..N-1) around one of the paper's scenarios, on a local "
                    "Dask cluster or a running one; results in DIR/campaign.sqlite as each flight "
                    "finishes, so the same command resumes after a crash. Needs quadmpc[campaign].",
        epilog=_controller_epilog(), formatter_class=_HelpFormatter)
    p.add_argument("scenario", nargs="?", help="a scenario of 'quadmpc scenarios'")
    p.add_argument("--runs", type=int, required=True, help="flights per controller (seeds 0..N-1)")
    p.add_argument("--controller", nargs="+", action="extend", metavar="NAME", help=_controller_help("fly"))
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="processes of the local cluster (default: the machine's cores)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://HOST:8786, or tls://HOST:8786 with the certificates "
                        "in Dask's configuration (distributed.comm.tls.*)")
    p.add_argument("--out", metavar="DIR", help="folder of the store (campaign.sqlite) and the figures (default: campaign-SCENARIO)")
    p.add_argument("--vehicle", metavar="NAME|FILE.toml",
                   help="nominal vehicle: a preset of 'quadmpc vehicles' or a TOML file (default: paper)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no cluster warnings")
    _add_fault_options(p)
    _add_campaign_wind_options(p)
    p.set_defaults(func=cmd_campaign)
    return p


def _range(text, what):
    """``LOW:HIGH`` (or one number) as (low, high) floats; UsageError naming ``what``."""
    parts = str(text).split(":")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        vals = []
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2:
        raise UsageError(f"{what} '{text}': expected LOW:HIGH, e.g. 0:6")
    return tuple(vals)


def _add_campaign_wind_options(p):
    """``--wind``, ``--aero`` and the wind draws of ``quadmpc campaign``."""
    p.add_argument("--wind", metavar="SPEC",
                   help="wind of every flight, as 'quadmpc run --wind' (its Dryden seeded by each flight's seed)")
    p.add_argument("--aero", choices=("on", "off"), default="on",
                   help="the vehicle's aerodynamic terms (default on; the paper's vehicle has none)")
    p.add_argument("--wind-speed", metavar="LOW:HIGH",
                   help="draw a horizontal mean wind per flight, speed U(LOW, HIGH) m/s (added to --wind)")
    p.add_argument("--wind-direction", metavar="LOW:HIGH", default="0:360",
                   help="direction the drawn wind blows towards, U(LOW, HIGH) degrees from x towards y "
                        "(default 0:360)")
    p.add_argument("--wind-turbulence", action="store_true",
                   help="Dryden turbulence over the drawn mean wind (MIL-F-8785C low altitude at 20 ft, "
                        "W20 the drawn speed)")


def _campaign_wind(args):
    """(the --wind text or None, a WindDraw or None) of ``quadmpc campaign``."""
    from .campaign.draws import WindDraw
    from .wind import wind_from_spec
    if args.wind is not None:
        try:
            wind_from_spec(args.wind)
        except ValueError as e:
            raise UsageError(str(e)) from None
    if args.wind_speed is None:
        if args.wind_turbulence or args.wind_direction != "0:360":
            raise UsageError("--wind-direction and --wind-turbulence need --wind-speed LOW:HIGH")
        return args.wind, None
    try:
        draw = WindDraw(_range(args.wind_speed, "--wind-speed"), _range(args.wind_direction, "--wind-direction"),
                        bool(args.wind_turbulence))
    except ValueError as e:
        raise UsageError(f"--{e}") from None
    return args.wind, draw


def cmd_campaign(args):
    """``quadmpc campaign``: run (or resume) a campaign and print its summary."""
    from .campaign import ProgressBar, format_summary, run_campaign
    from .scenarios import get_scenario
    from .vehicle import get_vehicle
    _scenario_after_controller(args)
    sc = get_scenario(args.scenario)  # ValueError -> one line, exit 2
    vehicle = get_vehicle(args.vehicle) if args.vehicle else None
    _use_agg()
    out = args.out or f"campaign-{sc.name}"
    quiet = args.quiet
    note = None if quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    from .faults import parse_faults
    faults = parse_faults(args.fault, sc.t_final)     # FaultError: one line, exit 2
    envelope = None if args.envelope == float("inf") else args.envelope
    wind, wind_draw = _campaign_wind(args)
    result = run_campaign(sc, args.runs, tuple(_controllers(args.controller)), workers=args.workers,
                          wind=wind, wind_draw=wind_draw, aero=args.aero == "on",
                          scheduler=args.scheduler, out=out, progress=None if quiet else ProgressBar(),
                          log=note, quiet=quiet, vehicle=vehicle, faults=faults, envelope=envelope,
                          warn=lambda text: print(f"quadmpc: {text}", file=sys.stderr, flush=True))
    if args.json:
        print(dumps(result.to_json()))
    else:
        print(format_summary(result))
    if result.n_lost:
        print(f"quadmpc: {result.n_lost} flights could not be run; run the same command again to retry them",
              file=sys.stderr)
        return 1
    return 0


def _export_controller(name, vehicle_spec, scenario=None):
    """The Python controller an export transcribes: ``name`` for the vehicle (a scenario's
    MPC settings with ``scenario``)."""
    from .export import EXPORTABLE
    from .vehicle import PAPER, get_vehicle
    if name not in EXPORTABLE:
        raise UsageError(f"--controller '{name}': not exportable (exportable: {', '.join(EXPORTABLE)})")
    vehicle = get_vehicle(vehicle_spec) if vehicle_spec else PAPER
    if scenario is not None:
        from .scenarios import scenario_controller
        return scenario_controller(scenario, name, vehicle), vehicle
    from .control.registry import make_controller
    return make_controller(name, vehicle), vehicle


def cmd_export_c(args):
    from .export import export_c
    from .export.robust_plan import export_robust
    ctrl, vehicle = _export_controller(args.controller, args.vehicle)
    out = _out_dir(args.out)
    robust = args.controller == "robust"
    files = (export_robust if robust else export_c)(ctrl, out, float32=args.float32)
    print(f"wrote {len(files)} files of {ctrl.name} for {vehicle.name} "
          f"({'float' if args.float32 else 'double'}) into {out}; API: "
          f"{out / ('quadmpc_robust.h' if robust else 'quadmpc_proposed.h')}")
    return 0


def _position_scenario(name, why):
    """The scenario ``name`` for a command that flies positions; UsageError for an unknown name,
    or for a scenario that tracks an attitude (the message ends with ``why``)."""
    from .scenarios import get_scenario
    try:
        sc = get_scenario(name)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if sc.attitude_only:
        raise UsageError(f"scenario '{sc.name}' tracks an attitude; {why}")
    return sc


def cmd_sil(args):
    from .export.sil import software_in_the_loop
    sc = _position_scenario(args.scenario, "the exported controller flies positions")
    ctrl, vehicle = _export_controller(args.controller, args.vehicle)
    _progress(args.quiet or args.json, f"building the C export and flying {args.controller} on {sc.name} twice")
    r = software_in_the_loop(sc, args.controller, vehicle, float32=args.float32, seed=args.seed)
    if args.json:
        print(dumps(r.to_json()))
        return 0
    from .metrics import format_window
    r.c.controller = f"{args.controller} (C{', float32' if args.float32 else ''})"
    print(f"{sc.title}: MSE per axis [x, y, z], the Python controller and its C export")
    print(_table([r.python, r.c], [format_window(w) for w in sc.windows]))
    print(f"largest difference in commanded motor speeds: {r.max_rpm_cmd_diff:.3g} RPM")
    return 0


_CF_URI_SCHEMES = ("radio://", "usb://", "udp://", "tcp://", "serial://")


def cmd_fly_crazyflie(args):
    import math

    from .integrations.crazyflie import ON_END, fly
    if not args.uri.startswith(_CF_URI_SCHEMES):
        raise UsageError(f"--uri {args.uri!r}: expected a cflib URI ({', '.join(_CF_URI_SCHEMES)}...)")
    sc = _position_scenario(args.scenario, "full-state setpoints fly positions")
    if args.t_final is not None and not (math.isfinite(args.t_final) and args.t_final >= 0.0):
        raise UsageError(f"--t-final {args.t_final}: expected a time >= 0 s")
    if args.on_end not in ON_END:
        raise UsageError(f"--on-end {args.on_end!r}: expected one of {', '.join(ON_END)}")
    reference = sc.make_reference()
    _progress(args.quiet, f"streaming {sc.name} to {args.uri} at 100 Hz (Ctrl-C stops the motors)")
    try:
        res = fly(args.uri, reference, t_final=args.t_final if args.t_final is not None else sc.t_final,
                  on_end=args.on_end)
    except ConnectionError as e:
        print(f"quadmpc: error: {e}", file=sys.stderr)
        return 1
    print(f"sent {res.sent} setpoints up to t = {res.t_last:.2f} s ({res.skipped} periods skipped); "
          f"ended by {res.reason}")
    return 0


def build_parser():
    from . import __version__
    p = _Parser(prog="quadmpc", description="Xu et al. (Drones 2023) quadrotor LMPC: run and reproduce.")
    p.add_argument("--version", action="version", version=f"quadmpc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("scenarios", help="list the paper's scenarios").set_defaults(func=cmd_scenarios)
    sub.add_parser("vehicles", help="list the vehicle presets").set_defaults(func=cmd_vehicles)
    r = sub.add_parser(
        "run", help="fly a scenario, or your own waypoints or path",
        description="Fly one of the paper's scenarios ('quadmpc scenarios'), or your own waypoints: "
                    "--waypoints FILE.csv with columns t,x,y,z[,yaw] (timed waypoints, s, m, rad) or "
                    "x,y,z[,yaw] (a path: flown as a minimum-snap trajectory through every point at the "
                    "mean speed --speed). A waypoint flight starts at rest at the first waypoint (or "
                    "--start); its MSE windows are the first and second half of the flight. Prints the "
                    "MSE per axis [x, y, z] of the position error in m^2 over each window (in seconds), "
                    "lower is better, with the paper's row under ours where the paper has one.",
        epilog=_controller_epilog(), formatter_class=_HelpFormatter)
    r.add_argument("scenario", nargs="?", help="a scenario of 'quadmpc scenarios' (or give --waypoints)")
    r.add_argument("--waypoints", metavar="FILE.csv",
                   help="CSV of t,x,y,z[,yaw] waypoints, or x,y,z[,yaw] path points, instead of a scenario")
    r.add_argument("--speed", type=float, metavar="M_S",
                   help="mean speed of a --waypoints path without t, m/s (default: 1)")
    r.add_argument("--start", metavar="X,Y,Z",
                   help="start position (m) of a --waypoints flight (default: the first waypoint)")
    r.add_argument("--controller", nargs="+", action="extend", metavar="NAME", help=_controller_help("fly"))
    r.add_argument("--seed", type=int, default=0, help="seed of the observation noise and random disturbances "
                   "(default: 0)")
    r.add_argument("--vehicle", metavar="NAME|FILE.toml",
                   help="a preset of 'quadmpc vehicles' or a vehicle TOML file (default: paper)")
    r.add_argument("--windows", metavar="T0-T1,...",
                   help="MSE windows in seconds, e.g. 0-10,10-20 (default: the paper's table's)")
    r.add_argument("--plan-only", action="store_true", help="the MPC's own model instead of the vehicle")
    r.add_argument("--wind", metavar="SPEC",
                   help="wind (m/s, s, m; several joined by '+'): WX,WY,WZ (constant), "
                        "gust=AMPLITUDE@START-END (1-cosine along +x), dryden=SPEED (turbulence over a mean "
                        "wind of SPEED along +x at 20 ft), or the long forms constant:WX,WY,WZ, "
                        "gust:AMPLITUDE,DX,DY,DZ,START,LENGTH, dryden:WX,WY,WZ[,ALTITUDE[,W20]] "
                        "(seeded by --seed); it acts through the vehicle's aerodynamic terms only")
    r.add_argument("--aero", choices=("on", "off"), default="on",
                   help="the vehicle's aerodynamic terms (default on; the paper's vehicle has none)")
    r.add_argument("--out", metavar="DIR",
                   help="folder for each flight's log (SCENARIO_CONTROLLER.csv) and a figure (SCENARIO.png)")
    r.add_argument("--animate", action="store_true",
                   help="also write an animation of each flight into --out (GIF, or MP4 with ffmpeg)")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout instead of the table")
    r.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    _add_fault_options(r)
    r.set_defaults(func=cmd_run)
    rp = sub.add_parser("reproduce", help="every scenario, every controller, a report",
                        description="Every scenario of the paper's Sec. 4 with every controller the paper "
                                    "compares there, plus ours, into DIR/report.md with the paper's numbers "
                                    "beside ours, figures and flight logs.", formatter_class=_HelpFormatter)
    rp.add_argument("--out", default="out", metavar="DIR", help="folder for report.md, figures (PNG) and flight logs (CSV)")
    rp.add_argument("--quick", action="store_true",
                    help=f"every flight cut to its first {QUICK_REPRODUCE_S:g} s: checks the whole pipeline in "
                         "seconds, reproduces nothing")
    rp.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    rp.set_defaults(func=cmd_reproduce)
    b = sub.add_parser("bench", help="speed of the MPC, the attitude step and the closed loop",
                       formatter_class=_HelpFormatter)
    b.add_argument("--json", action="store_true", help="one JSON object on stdout")
    b.add_argument("--quick", action="store_true", help="shorter flights (about 15 s in all)")
    b.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    b.add_argument("--aero", action="store_true",
                   help="only the air's cost: the compiled loop with the aerodynamics on against off, per controller")
    b.add_argument("--campaign", action="store_true",
                   help="only the campaign engine: one flight against a 2-worker campaign of the same flights")
    b.add_argument("--gym", action="store_true",
                   help="only the gymnasium environments: the single env's step breakdown, the vector env's "
                        "env-steps/s at 1, 64 and 1024 envs, the batched expert, crazyflow if installed")
    b.add_argument("--mcu", action="store_true",
                   help="instructions per attitude step and per plan of the C export on a Cortex-M4F (qemu), "
                        "20 s of aggressive (2 s with --quick); needs gcc-arm-none-eabi and qemu-system-arm")
    b.set_defaults(func=cmd_bench)
    ex = sub.add_parser("export-c", help="write a controller as a self-contained C99 library",
                        formatter_class=_HelpFormatter)
    ex.add_argument("--controller", default="proposed", metavar="NAME",
                    help="the controller to export; only proposed is exportable")
    ex.add_argument("--vehicle", metavar="NAME|FILE.toml",
                    help="a preset of 'quadmpc vehicles' or a vehicle TOML file (default: paper)")
    ex.add_argument("--out", required=True, metavar="DIR", help="folder for the C sources")
    ex.add_argument("--float32", action="store_true", help="real_t float instead of double")
    ex.set_defaults(func=cmd_export_c)
    si = sub.add_parser("sil", help="software in the loop: the C export flown beside the Python controller",
                        formatter_class=_HelpFormatter)
    si.add_argument("scenario", help="a position scenario of 'quadmpc scenarios'")
    si.add_argument("--controller", default="proposed", metavar="NAME",
                    help="the controller to export and fly; only proposed is exportable")
    si.add_argument("--vehicle", metavar="NAME|FILE.toml", help="a preset or a vehicle TOML file (default: paper)")
    si.add_argument("--seed", type=int, default=0, help="seed of the observation noise and random disturbances "
                    "(default: 0)")
    si.add_argument("--float32", action="store_true", help="build the C library with real_t float")
    si.add_argument("--json", action="store_true", help="one JSON object on stdout")
    si.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    si.set_defaults(func=cmd_sil)
    fc = sub.add_parser("fly-crazyflie", help="stream a scenario's reference to a Crazyflie as full-state setpoints",
                        formatter_class=_HelpFormatter)
    fc.add_argument("scenario", help="a position scenario of 'quadmpc scenarios'")
    fc.add_argument("--uri", required=True, help="the Crazyflie's cflib URI, e.g. radio://0/80/2M/E7E7E7E7E7")
    fc.add_argument("--t-final", type=float, help="last reference time to send, s (default: the scenario's)")
    fc.add_argument("--on-end", default="notify",
                    help="at the end: notify (hand over to another commander) or stop (motors off)")
    fc.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    fc.set_defaults(func=cmd_fly_crazyflie)
    add_campaign_parser(sub)
    add_arena_parser(sub)
    return p


def add_arena_parser(subparsers):
    """Register ``quadmpc arena`` on the CLI's subparsers."""
    a = subparsers.add_parser("arena", help="the controllers against each other on an experiment matrix, "
                                            "with failure and delay-margin searches (docs/guide/arena.md)")
    a.add_argument("--out", required=True, help="folder of the stores, arena.json and arena.md")
    a.add_argument("--quick", action="store_true", help="the small matrix (minutes)")
    a.add_argument("--controllers", nargs="+", metavar="NAME", help="registered controllers, one or several "
                   "as run's --controller but without 'all': the arena's default is its own set (default: "
                   "robust, proposed, proposed-dob, pid-ff, mpc-pid and the peers the registry holds; --quick: "
                   "robust, proposed, pid-ff and the peers)")
    a.add_argument("--experiments", nargs="+", metavar="KIND", help="experiment kinds (default: all)")
    a.add_argument("--vehicles", nargs="+", metavar="NAME", help="paper, crazyflie, hummingbird (default: all "
                   "three; --quick: paper, crazyflie; --world rotorpy: crazyflie, hummingbird)")
    a.add_argument("--trajectories", nargs="+", metavar="NAME", help="aggressive, lemniscate, acrobatic, "
                   "aggressive-disturbed, random, hover (default: all; --quick: hover, random)")
    a.add_argument("--trials", type=int, help="seeded trials per cell (default: 10; --quick: 2; --world rotorpy: 1)")
    a.add_argument("--world", default="quadmpc", help="quadmpc (default) or rotorpy (the small RotorPy matrix)")
    a.add_argument("--no-search", action="store_true", help="skip the failure and delay-margin searches")
    g = a.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="processes of the local cluster (default: the machine's cores)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://HOST:8786")
    a.add_argument("--quiet", action="store_true", help="no progress lines")
    a.set_defaults(func=cmd_arena)


def cmd_arena(args):
    """``quadmpc arena``: fly (or resume) the arena and print where its report is."""
    from .arena import run_arena
    _use_agg()
    note = None if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    result = run_arena(args.out, quick=args.quick, controllers=args.controllers, experiments=args.experiments,
                       vehicles=args.vehicles, trajectories=args.trajectories, trials=args.trials,
                       workers=args.workers, scheduler=args.scheduler, world=args.world,
                       search=not args.no_search, log=note)
    print(f"arena: {len(result['cells'])} cells, {result['flights_flown']} flights flown, "
          f"{result['flights_already_stored']} already stored; {Path(args.out) / 'arena.md'}")
    return 0


def main(argv=None):
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except (UsageError, ValueError, MissingExtraError) as e:  # VehicleError, InvalidReferenceError: ValueErrors
        print(f"quadmpc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("quadmpc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
