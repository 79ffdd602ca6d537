"""The ``quadmpc`` command: a thin layer over the library.

Every error a user can cause (a bad file, an unknown name, an impossible value) ends
with one line on stderr naming the problem and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

__all__ = ["main"]


class UsageError(Exception):
    """A problem with what the user asked for; printed as one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _progress(quiet, text):
    if not quiet:
        print(text, file=sys.stderr, flush=True)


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


def _controllers(arg, scenario):
    from .control.controllers import CONTROLLER_NAMES
    if arg == "all":
        return list(dict.fromkeys(list(scenario.controllers) + ["proposed-tuned", "paper-literal"]))
    known = set(CONTROLLER_NAMES) | {"mpc-pid", "pid-ff"}
    if arg not in known:
        raise UsageError(f"unknown controller '{arg}' (known: {', '.join(sorted(known))}, all)")
    return [arg]


def _result_json(r):
    return {"status": r.status,
            "mse": {k: [float(x) for x in v] for k, v in r.mse.items()},
            "rmse": [float(x) for x in r.rmse], "max_error": [float(x) for x in r.max_error],
            "mpc_solve_ms": None if r.mpc_solve_ms is None else
            {"median": r.mpc_solve_ms[0], "p99": r.mpc_solve_ms[1]}}


def _table(results, windows):
    lines = [f"{'controller':<16} " + " ".join(f"{w:>34}" for w in windows)]
    for r in results:
        cells = []
        for w in windows:
            v = r.mse.get(w)
            cells.append(f"{'[' + ', '.join(f'{x:.3g}' for x in v) + ']':>34}" if v is not None else f"{'-':>34}")
        lines.append(f"{r.controller:<16} " + " ".join(cells) + ("" if r.status == "ok" else f"  ({r.status})"))
    return "\n".join(lines)


def cmd_scenarios(args):
    from .scenarios import SCENARIOS
    for s in SCENARIOS.values():
        print(f"{s.name:<22} Sec. {s.section:<6} {s.title}")
    return 0


def _run_one(sc, name, args, vehicle, windows, out):
    from .scenarios import run_scenario
    if name in ("mpc-pid", "pid-ff"):
        from .scenarios import RunResult
        return RunResult(sc.name, name, "not implemented yet (issue 4)", {}, np.full(3, np.nan),
                         np.full(3, np.nan), None)
    r = run_scenario(sc, name, seed=args.seed, vehicle=vehicle, windows=windows, plan_only=args.plan_only)
    if out is not None and r.log is not None:
        r.log.to_csv(out / f"{sc.name}_{name}.csv")
    return r


def cmd_run(args):
    from .metrics import format_window, parse_windows
    from .scenarios import get_scenario
    from .vehicle import PAPER, load_vehicle
    try:
        sc = get_scenario(args.scenario)
    except ValueError as e:
        raise UsageError(str(e)) from None
    vehicle = load_vehicle(args.vehicle) if args.vehicle else PAPER
    windows = parse_windows(args.windows) if args.windows else None
    names = _controllers(args.controller, sc)
    out = _out_dir(args.out) if args.out else None
    results = []
    for name in names:
        _progress(args.quiet or args.json, f"flying {name} on {sc.name} ...")
        results.append(_run_one(sc, name, args, vehicle, windows, out))
    labels = [format_window(w) for w in (windows or sc.windows)]
    if args.json:
        print(json.dumps({"scenario": sc.name, "seed": args.seed,
                          "controllers": {r.controller: _result_json(r) for r in results}}))
    else:
        print(f"{sc.title}: MSE per axis [x, y, z]" + (" (plan only)" if args.plan_only else ""))
        print(_table(results, labels))
    return 0


def cmd_reproduce(args):
    from .report import reproduce
    out = _out_dir(args.out)
    path = reproduce(out, progress=lambda s: _progress(args.quiet, s))
    print(f"report written to {path}")
    return 0


def cmd_bench(args):
    from .bench import format_bench, run_bench
    result = run_bench(quick=args.quick, progress=lambda s: _progress(args.quiet or args.json, s))
    print(json.dumps(result) if args.json else format_bench(result))
    return 0


def build_parser():
    p = _Parser(prog="quadmpc", description="Xu et al. (Drones 2023) quadrotor LMPC: run and reproduce.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("scenarios", help="list the paper's scenarios").set_defaults(func=cmd_scenarios)
    r = sub.add_parser("run", help="fly a scenario")
    r.add_argument("scenario")
    r.add_argument("--controller", default="proposed")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--vehicle", help="vehicle TOML file")
    r.add_argument("--windows", help="MSE windows, e.g. 0-10,10-20")
    r.add_argument("--plan-only", action="store_true", help="the MPC's own model instead of the vehicle")
    r.add_argument("--out", help="folder for flight logs (CSV)")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=cmd_run)
    rp = sub.add_parser("reproduce", help="every scenario, every controller, a report")
    rp.add_argument("--out", default="out")
    rp.add_argument("--quiet", action="store_true")
    rp.set_defaults(func=cmd_reproduce)
    b = sub.add_parser("bench", help="speed of the MPC, the attitude step and the closed loop")
    b.add_argument("--json", action="store_true", help="one JSON object on stdout")
    b.add_argument("--quick", action="store_true", help="shorter flights (about 15 s in all)")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=cmd_bench)
    from .campaign import add_campaign_parser
    add_campaign_parser(sub)
    return p


def main(argv=None):
    from .references import ReferenceError
    from .vehicle import VehicleError
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except (UsageError, VehicleError, ReferenceError, ValueError) as e:
        print(f"quadmpc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("quadmpc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
