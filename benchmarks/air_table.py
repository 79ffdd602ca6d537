"""The table of docs/design/air.md "Measured in the new world": controllers on the two RotorPy
presets, on paths scaled to each vehicle, with the aerodynamics off, on, and on in Dryden
turbulence at 3 and 6 m/s; per-axis MSE of the steady window of one flight (seed 0), and the
p99 of that MSE over a campaign's seeded flights (quadmpc.campaign.fly: the campaign's draws of
sensors, force and vehicle errors, the Dryden realisation seeded by each flight's seed).

    nice -n 10 python benchmarks/air_table.py --runs 100 --out air_table.json
    nice -n 10 python benchmarks/air_table.py --runs 100 --campaign-controllers robust proposed \
        --campaign-air dryden3 dryden6 --vehicle hummingbird --out hb.json

Prints the table as markdown; ``--out`` also writes every number as JSON.
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from dataclasses import replace

import numpy as np

from quadmpc.campaign import fly
from quadmpc.references.closed_form import HelixReference, LemniscateReference
from quadmpc.scenarios import SCENARIOS, Scenario, run_scenario
from quadmpc.vehicle import AERO_FIELDS, PAPER, get_vehicle
from quadmpc.wind import wind_from_spec

CONTROLLERS = ("robust", "proposed", "proposed-dob", "pid-ff")
AIR = {"off": None, "on": None, "dryden3": "dryden:3,0,0,6.096,3", "dryden6": "dryden:6,0,0,6.096,6"}
"""Air conditions: the rigid body, the aerodynamics in still air, and Dryden turbulence
(MIL-F-8785C low altitude) over a mean wind of 3 or 6 m/s along x at 20 ft, W20 the same speed."""
PATHS = {   # vehicle -> path -> (reference factory, t_final, steady window)
    "crazyflie": {"circle": (functools.partial(HelixReference, radius=1.0, omega=1.0, climb=0.0, yaw_rate=0.0,
                                               z0=1.0), 10.0, (5.0, 10.0)),
                  "lemniscate": (functools.partial(LemniscateReference, R=1.5), 12.0, (6.0, 12.0))},
    "hummingbird": {"circle": (functools.partial(HelixReference, radius=2.0, omega=1.5, climb=0.0, yaw_rate=0.0,
                                                 z0=1.0), 10.0, (5.0, 10.0)),
                    "lemniscate": (functools.partial(LemniscateReference, R=4.0), 12.0, (6.0, 12.0))},
}
"""Circle: 1 m at 1 m/s (Crazyflie, thrust-to-weight 1.95), 2 m at 3 m/s (Hummingbird, 10.2);
lemniscate: Eq. (46) with R 1.5 m (Crazyflie) and the paper's 4 m (Hummingbird)."""


def scenarios(vehicle):
    """The three scenarios of a vehicle: its circle and lemniscate, and aggressive-disturbed with
    the force scaled by the vehicle's mass (the same acceleration as the paper's 0.98 kg)."""
    out = {}
    for name, (make, t_final, window) in PATHS[vehicle.name].items():
        p0 = tuple(float(c) for c in make().positions([0.0])[0])
        out[name] = Scenario(f"{name}-{vehicle.name}", f"{name} scaled to {vehicle.name}", "-", make, p0, t_final,
                             ((0.0, window[0]), window), ("proposed",))
    ad = SCENARIOS["aggressive-disturbed"]
    f, t_on, t_off = ad.force
    out["aggressive-disturbed"] = replace(ad, force=(tuple(c * vehicle.mass / PAPER.mass for c in f), t_on, t_off))
    return out


def _vehicle(preset, air):
    return preset.with_(**{f: 0.0 for f in AERO_FIELDS}) if air == "off" else preset


def single(sc, name, preset, air):
    """One flight (seed 0): status and the steady window's MSE per axis (m^2)."""
    spec = AIR[air]
    v = _vehicle(preset, air)
    r = run_scenario(sc, name, seed=0, vehicle=v, wind=None if spec is None else wind_from_spec(spec, seed=0))
    steady = r.mse[list(r.mse)[-1]]
    return {"status": r.status, "mse": None if steady is None else [float(x) for x in steady]}


def campaign_p99(sc, name, preset, air, runs):
    """p99 over ``runs`` campaign flights (seeds 0..runs-1) of the steady window's MSE per axis,
    over the successful flights, and how many succeeded."""
    spec = AIR[air]
    v = _vehicle(preset, air)
    rows = [fly(sc, name, s, vehicle=v, **({"wind": spec} if spec else {})) for s in range(runs)]
    lab = list(sc.windows)[-1]
    key = f"mse_{lab[0]:g}_{lab[1]:g}".replace(".", "p")
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return {"ok": 0, "runs": runs, "p99": None, "statuses": sorted({r["status"][:40] for r in rows})[:3]}
    m = np.array([[r[f"{key}_{a}"] for a in "xyz"] for r in ok], dtype=float)
    return {"ok": len(ok), "runs": runs, "p99": [float(x) for x in np.percentile(m, 99, axis=0)]}


def _fmt(m):
    return "-" if m is None else "[" + ", ".join(f"{x:.2g}" for x in m) + "]"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=100, help="campaign flights per cell (0: none)")
    p.add_argument("--vehicle", nargs="+", default=["crazyflie", "hummingbird"])
    p.add_argument("--controllers", nargs="+", default=list(CONTROLLERS))
    p.add_argument("--paths", nargs="+", default=["circle", "lemniscate", "aggressive-disturbed"])
    p.add_argument("--campaign-controllers", nargs="+", default=None, help="default: --controllers")
    p.add_argument("--campaign-air", nargs="+", default=list(AIR), choices=list(AIR))
    p.add_argument("--out", help="JSON file of every number")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    result = {"date": time.strftime("%Y-%m-%d"), "runs": args.runs, "cells": []}
    camp = args.campaign_controllers or args.controllers
    for vname in args.vehicle:
        preset = get_vehicle(vname)
        for path, sc in scenarios(preset).items():
            if path not in args.paths:
                continue
            for name in args.controllers:
                for air in AIR:
                    cell = {"vehicle": vname, "path": path, "controller": name, "air": air,
                            "window": list(sc.windows[-1]), **single(sc, name, preset, air)}
                    if args.runs and name in camp and air in args.campaign_air:
                        cell["campaign"] = campaign_p99(sc, name, preset, air, args.runs)
                    result["cells"].append(cell)
                    c = cell.get("campaign")
                    print(f"| {vname} | {path} | {name} | {air} | {cell['status'][:38]} | {_fmt(cell['mse'])} | "
                          + (f"{_fmt(c['p99'])} ({c['ok']}/{c['runs']} ok) |" if c else "- |"), flush=True)
                    if args.out:
                        with open(args.out, "w") as fh:
                            json.dump(result, fh, indent=1)
    result["wall_s"] = time.perf_counter() - t0
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(result, fh, indent=1)
    print(f"wall {result['wall_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
