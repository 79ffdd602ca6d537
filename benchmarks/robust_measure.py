"""The measurements of docs/design/robust.md "The robust controller" that no CLI command gives.

* ``bandwidths``: robust's vehicle-relative settings per vehicle (thrust-to-weight, angular jerk
  authority, omega_a, omega_p, the thrust ball's share, the snap weight);
* ``floors``: plan-only floors of robust's MPC (feed-forward cost) against the same MPC with
  Eq. (15)'s cost and Table 2's G1, G2, on Eqs. (45)-(47);
* ``airframes``: robust, proposed and proposed-tuned on the TOML vehicles of benchmarks/vehicles/
  and the presets crazyflie, hummingbird, on Eq. (46) 6-12 s, Eq. (45) 10-20 s and Sec. 4.2.4
  12-20 s (its force scaled by the vehicle's mass, :func:`tune_robust.scaled`);
* ``acrobatic K=V ...``: Table 5 (Eq. 47) closed loop with :class:`RobustSettings` fields
  ``K=V`` (Python literals), and the cells above the paper's.

Run: ``python benchmarks/robust_measure.py {bandwidths,floors,airframes,acrobatic} [K=V ...]``.
Prints Markdown table rows.
"""
from __future__ import annotations

import ast
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def _vehicles(presets=("crazyflie", "hummingbird")):
    import quadmpc
    from quadmpc.vehicle import load_vehicle
    out = {f"{n}.toml": load_vehicle(HERE / "vehicles" / f"{n}.toml") for n in ("crazyflie", "paper-tw195", "x-frame-1.5kg")}
    out.update({f"preset {n}": quadmpc.get_vehicle(n) for n in presets})
    return out


def bandwidths():
    from quadmpc.control.robust import (angular_jerk_authority, attitude_bandwidth, planned_thrust_fraction,
                                        position_bandwidth, robust_mpc_settings)
    from quadmpc.vehicle import G, PAPER
    vs = {"Table 1": PAPER}
    vs.update(_vehicles(presets=("hummingbird",)))
    print("| vehicle | mass kg | T/W | k_m 1/s | angular jerk rad/s^3 | omega_a rad/s | omega_p rad/s | ball share | w_snap |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, v in vs.items():
        print(f"| {n} | {v.mass:g} | {v.thrust_max / (v.mass * G):.3g} | {v.k_m:g} | {angular_jerk_authority(v, 5e-3):.4g} "
              f"| {attitude_bandwidth(v, 5e-3):.3g} | {position_bandwidth(v, 5e-3):.3g} | {planned_thrust_fraction(v):.3g} "
              f"| {robust_mpc_settings(v).w_snap:.3g} |")


def floors():
    from quadmpc.control.mpc import LinearMPC, simulate_plan_only
    from quadmpc.control.robust import RobustSettings, robust_mpc_settings
    from quadmpc.metrics import tracking_metrics
    from quadmpc.scenarios import get_scenario
    from quadmpc.vehicle import PAPER
    for name in ("aggressive", "lemniscate", "acrobatic"):
        sc = get_scenario(name)
        ref = sc.make_reference()
        st = robust_mpc_settings(PAPER, RobustSettings(), sc.mpc_overrides)
        variants = {"robust (feed-forward)": st,
                    "robust, no thrust-rate rows": replace(st, thrust_rate_share=0.0),
                    "robust's box, Eq. (15), Table 2 G1 G2, N = 50": replace(st, cost="increment", terminal="g1", N=50,
                                                                              g1=20.0, g2_first=0.01, g2=0.005)}
        for label, s in variants.items():
            out = simulate_plan_only(LinearMPC(PAPER, s), ref, sc.t_final, p0=np.array(sc.p0, float))
            m = tracking_metrics(out[0], out[1], ref.positions(out[0]), sc.windows)
            cells = "  ".join(f"{w}: [" + ", ".join(f"{x:.3g}" for x in v) + "]" for w, v in m.mse.items())
            print(f"| {name} | {label} | {cells} |", flush=True)


def airframes():
    from quadmpc.scenarios import SCENARIOS, run_scenario
    from quadmpc.vehicle import G
    from tune_robust import scaled
    print("| vehicle | T/W | scenario, window | controller | MSE [x, y, z] m^2 | status |")
    print("|---|---|---|---|---|---|")
    for vn, v in _vehicles().items():
        for sc, w in (("lemniscate", "6-12"), ("aggressive", "10-20"), ("aggressive-disturbed", "12-20")):
            for c in ("robust", "proposed", "proposed-tuned"):
                try:
                    r = run_scenario(scaled(SCENARIOS[sc], v), c, vehicle=v)
                    cell, st = "[" + ", ".join(f"{x:.3g}" for x in r.mse[w]) + "]", r.status
                except ValueError as e:
                    cell, st = "-", f"refused: {e}"
                print(f"| {vn} | {v.thrust_max / (v.mass * G):.2f} | {sc}, {w} s | {c} | {cell} | {st} |", flush=True)


def acrobatic(args):
    from quadmpc.control import registry
    from quadmpc.control.robust import RobustController, RobustSettings
    from quadmpc.scenarios import SCENARIOS, run_scenario
    kw = {}
    for a in args:
        k, v = a.split("=", 1)
        kw[k] = ast.literal_eval(v)
    st = RobustSettings(**kw)
    spec = registry.REGISTRY["robust"]
    registry.REGISTRY["robust"] = replace(spec, factory=lambda vehicle, mpc_overrides=None, **o: RobustController(
        vehicle, mpc_overrides=mpc_overrides, settings=st, **o))
    try:
        r = run_scenario("acrobatic", "robust")
    finally:
        registry.REGISTRY["robust"] = spec
    paper = SCENARIOS["acrobatic"].paper["proposed"]
    above = [f"{w} s {'xyz'[i]}" for w, p in paper.items() for i, pp in enumerate(p)
             if r.mse[w] is None or r.mse[w][i] > max(pp, 1e-6 if pp == 0 else pp)]
    cells = "  ".join(f"{w}: " + ("-" if m is None else "[" + ", ".join(f"{x:.3g}" for x in m) + "]")
                      for w, m in r.mse.items())   # None: a window the flight did not fly
    print(f"| {' '.join(args) or 'robust'} | {r.status} | {cells} | above the paper: {', '.join(above) or 'none'} |")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in ("bandwidths", "floors", "airframes", "acrobatic"):
        print(__doc__.split("\n\n")[-2], file=sys.stderr)
        return 2
    if argv[0] == "acrobatic":
        acrobatic(argv[1:])
    else:
        globals()[argv[0]]()
    return 0


if __name__ == "__main__":
    sys.exit(main())
