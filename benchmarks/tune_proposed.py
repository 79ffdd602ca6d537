"""The procedure that chose `proposed-tuned` (docs/design/tuning-and-baselines.md "Tuned weights").

One closed-loop grid over G2's scale (Table 2's G2 times 1e-3 ... 1e-4), the acceleration
box's thrust fraction and the snap box's rotation share, each point flown on Eqs. (45), (46)
and (47) from the scenarios' starts, allocating within the motor speeds reachable by the
next step (``reachable_allocation=True``; with each lead command clipped instead the grid is
chaotic: neighbouring points swing between 1e-8 and 100 m^2). A point *meets* the targets when Eq. (45) is no worse than
`proposed` on every window and axis, Eq. (46) 6-12 s is at most 1e-4 per axis and Eq. (47)
4-8 s at most 5e-3 on x and z. Each meeting point is then flown again on vehicles 2 % and 4 %
lighter and heavier than Table 1 (the controller keeps Table 1's): it is *robust* when every
one of those flights keeps Eq. (45) 10-20 s and Eq. (46) 6-12 s under 1e-3 m^2 per axis and
Eq. (47) 4-8 s under 0.05 m^2 (a mass error without integral action leaves an offset, not a
lost flight). The choice is the robust point with the largest G2 scale, then the smallest
worst Eq. (47) 4-8 s MSE over the perturbed flights.

Run: ``python benchmarks/tune_proposed.py`` (about four minutes here).
"""
from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np

from quadmpc.control.controllers import MPCController
from quadmpc.control.mpc import MPCSettings
from quadmpc.metrics import tracking_metrics
from quadmpc.scenarios import SCENARIOS, _initial_state
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER

TABLE2 = MPCSettings()
GRID = {"g2_scale": (1e-3, 5e-4, 3e-4, 2e-4, 1e-4), "thrust_fraction": (0.45, 0.55, 0.7, 0.9),
        "rotation_share": (0.05, 0.1, 0.25)}
MASS_FACTORS = (0.96, 0.98, 1.02, 1.04)


def settings(g2_scale, thrust_fraction, rotation_share):
    return replace(TABLE2, g2_first=TABLE2.g2_first * g2_scale, g2=TABLE2.g2 * g2_scale,
                   thrust_fraction=thrust_fraction, rotation_share=rotation_share)


def fly(name, mpc_settings, vehicle=PAPER):
    sc = SCENARIOS[name]
    ref = sc.make_reference()
    ctrl = MPCController(PAPER, replace(mpc_settings, **sc.mpc_overrides), reachable_allocation=True)
    res = simulate(vehicle, ctrl, ref, _initial_state(sc, vehicle, ref), SimConfig(t_final=sc.t_final))
    return res.status, tracking_metrics(res.log.t, res.log.position(), res.log.reference_position(), sc.windows).mse


def meets(base, s):
    (sa, a), (sl, lem), (sx, acro) = fly("aggressive", s), fly("lemniscate", s), fly("acrobatic", s)
    ok = (sa == sl == sx == "ok" and all(np.all(a[w] <= base[w]) for w in base)
          and np.all(lem["6-12"] <= 1e-4) and acro["4-8"][0] <= 5e-3 and acro["4-8"][2] <= 5e-3)
    return ok, a, lem, acro


def robustness(s):
    """Worst MSE over the perturbed vehicles: (Eq. 45 10-20 s, Eq. 46 6-12 s, Eq. 47 4-8 s x/z)."""
    worst = np.zeros(3)
    for k in MASS_FACTORS:
        v = PAPER.with_(mass=PAPER.mass * k)
        (sa, a), (sl, lem), (sx, acro) = fly("aggressive", s, v), fly("lemniscate", s, v), fly("acrobatic", s, v)
        if not sa == sl == sx == "ok":
            return np.full(3, np.inf)
        worst = np.maximum(worst, [a["10-20"].max(), lem["6-12"].max(), max(acro["4-8"][0], acro["4-8"][2])])
    return worst


def main():
    _, base = fly("aggressive", TABLE2)
    candidates = []
    for point in itertools.product(*GRID.values()):
        s = settings(*point)
        ok, a, lem, acro = meets(base, s)
        print(f"G2 x {point[0]:.0e} thrust_fraction {point[1]:.2f} rotation_share {point[2]:.2f} | Eq. (45) "
              f"0-10 {np.round(a['0-10'], 3)} 10-20 {np.array2string(a['10-20'], precision=1)} | Eq. (46) "
              f"6-12 {np.array2string(lem['6-12'], precision=1)} | Eq. (47) 4-8 "
              f"{np.array2string(acro['4-8'], precision=2)} {'MEETS' if ok else ''}", flush=True)
        if ok:
            candidates.append(point)
    print("\nrobustness of the meeting points (worst Eq. 45 10-20, Eq. 46 6-12, Eq. 47 4-8 over mass x "
          f"{MASS_FACTORS}):")
    robust = []
    for point in candidates:
        w = robustness(settings(*point))
        good = w[0] < 1e-3 and w[1] < 1e-3 and w[2] < 0.05
        print(f"  {point}: {np.array2string(w, precision=2)} {'ROBUST' if good else ''}", flush=True)
        if good:
            robust.append((-point[0], w[2], point))
    if robust:
        print("chosen:", min(robust)[2])
    else:
        print("no robust point")


if __name__ == "__main__":
    main()
