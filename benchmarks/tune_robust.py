"""How ``robust``'s two vehicle-relative shares were chosen (docs/design/robust.md "Vehicle-aware bandwidths; refusing a box that cannot hold the vehicle up").

``robust`` takes its attitude bandwidth from the motors (omega_a^3 = jerk_share x the angular jerk
the rotors give from hover, :func:`quadmpc.control.robust.attitude_bandwidth`) and its position
bandwidth from that (omega_p = position_share x min(omega_a, 1 / Ts)). This script flies, for
each pair of a small grid, what the choice must serve:

* the paper's Tables 3, 4, 5 and 7 (seed 0, closed loop): cells above the paper's;
* vehicles it was not tuned on, from the TOML files in benchmarks/vehicles/ (RotorPy's
  Crazyflie, Table 1's body with thrust-to-weight 1.95, a 1.5 kg X frame), on Eqs. (45), (46)
  and Sec. 4.2.4 with the scenario's noise and its force scaled by the vehicle's mass: the
  flight must stay ok and the steady window (the one after the start, and after the force) under
  1e-3 m^2 per axis;
* RotorPy (when installed): Crazyflie and Hummingbird on ``ThreeDCircularTraj`` and
  ``TwoDLissajous``, aerodynamics on, 100 Hz, 10 s, RMS of the second half against SE3Control's.

Run: ``python benchmarks/tune_robust.py [--quick]`` (about 2 minutes per pair). Prints one line
per pair; the chosen pair is the one with the most requirements met, ties to the larger shares.
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import quadmpc.control.robust as robust
from quadmpc.control import registry
from quadmpc.scenarios import SCENARIOS, run_scenario
from quadmpc.vehicle import load_vehicle

HERE = Path(__file__).resolve().parent
TABLES = ("aggressive", "lemniscate", "acrobatic", "aggressive-disturbed")
VEHICLES = ("crazyflie", "paper-tw195", "x-frame-1.5kg")
VEHICLE_SCENARIOS = {"aggressive": "10-20", "lemniscate": "6-12", "aggressive-disturbed": "12-20"}
"""The scenarios flown on the other vehicles and their steady window (after the force)."""
STEADY_LIMIT = 1e-3   # m^2 per axis, the steady window of a vehicle not tuned for


def scaled(sc, vehicle):
    """``sc`` with its force scaled by the vehicle's mass over Table 1's: Sec. 4.2.4's 3.5 N is
    a third of Table 1's weight and twelve times the Crazyflie's."""
    if sc.force is None:
        return sc
    from quadmpc.vehicle import PAPER
    f, t0, t1 = sc.force
    return replace(sc, force=(tuple(np.asarray(f) * vehicle.mass / PAPER.mass), t0, t1))


def cells_above(scenario, result):
    """The table cells of ``result`` above the paper's (paper 0: above 1e-6)."""
    paper = SCENARIOS[scenario].paper.get("proposed", {})
    bad = []
    for w, ours in result.mse.items():
        for i, p in enumerate(paper.get(w, ())):
            o = ours[i]
            if not (o <= p or (p == 0 and o <= 1e-6)):
                bad.append(f"{w}{'xyz'[i]}")
    return bad


def evaluate(jerk_share, position_share, rotorpy=True):
    robust.ATTITUDE_JERK_SHARE, robust.POSITION_SHARE = jerk_share, position_share
    out = {"tables": {}, "vehicles": {}, "rotorpy": {}}
    for sc in TABLES:
        r = run_scenario(sc, "robust")
        out["tables"][sc] = cells_above(sc, r) if r.status == "ok" else ["status"]
    for name in VEHICLES:
        v = load_vehicle(HERE / "vehicles" / f"{name}.toml")
        for sc, window in VEHICLE_SCENARIOS.items():
            r = run_scenario(scaled(SCENARIOS[sc], v), "robust", vehicle=v)
            steady = r.mse[window]
            ok = r.status == "ok" and bool(np.all(np.asarray(steady) <= STEADY_LIMIT))
            out["vehicles"][name, sc] = (ok, r.status, np.asarray(steady))
    if rotorpy:
        from rotorpy_compare import compare
        out["rotorpy"] = compare(["robust"], t_final=10.0)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip RotorPy")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    grid = list(itertools.product((1.0, 0.85, 0.7), (0.35, 0.3)))
    for js, ps in grid:
        t0 = time.perf_counter()
        res = evaluate(js, ps, rotorpy=not args.quick)
        above = sum(len(v) for v in res["tables"].values())
        veh_ok = sum(ok for ok, _, _ in res["vehicles"].values())
        rp = res["rotorpy"]
        rp_ok = sum(row["ratio"]["robust"] <= 0.5 for row in rp.values()) if rp else 0
        print(f"jerk_share {js:4.2f} position_share {ps:4.2f}: table cells above the paper {above} "
              f"({res['tables']}); vehicles ok {veh_ok}/{len(res['vehicles'])}; RotorPy <= 0.5 x SE3 "
              f"{rp_ok}/{len(rp)} ({ {k: round(v['ratio']['robust'], 3) for k, v in rp.items()} }) "
              f"[{time.perf_counter() - t0:.0f} s]", flush=True)
        for key, (ok, status, steady) in res["vehicles"].items():
            if not ok:
                print(f"    {key}: {status[:60]} steady [{', '.join(f'{x:.2g}' for x in steady)}]")


if __name__ == "__main__":
    main()
