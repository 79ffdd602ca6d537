"""The second stage of the `proposed-tuned` procedure (docs/design.md "Tuned weights").

G2 is Table 2's times 1e-3 (stage 1, plan-only). This script flies the closed loop of
Eqs. (45) and (46) over a grid of the acceleration box's thrust fraction, the snap box's
rotation share and the motor-lead timing, and prints every point with the criteria:
Eq. (45) no worse than `proposed` on every window and axis, Eq. (46) 6-12 s at most 1e-4
per axis. Run: ``python benchmarks/tune_proposed.py`` (about a minute).
"""
from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np

from quadmpc.control.controllers import MPCController, TUNED_MPC
from quadmpc.control.mpc import MPCSettings
from quadmpc.metrics import tracking_metrics
from quadmpc.scenarios import SCENARIOS, _initial_state
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER

STAGE1 = MPCSettings(g2_first=TUNED_MPC.g2_first, g2=TUNED_MPC.g2)
GRID = {"thrust_fraction": (0.4, 0.45, 0.5, 0.55, 0.6), "rotation_share": (0.05, 0.1, 0.15), "lead": (False, True)}


def fly(name, settings, lead=False):
    sc = SCENARIOS[name]
    ref = sc.make_reference()
    ctrl = MPCController(PAPER, replace(settings, **sc.mpc_overrides), lead=lead)
    res = simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=sc.t_final))
    return res.status, tracking_metrics(res.log.t, res.log.position(), res.log.reference_position(), sc.windows).mse


def main():
    _, base = fly("aggressive", MPCSettings())
    chosen = []
    for tf, rot, lead in itertools.product(*GRID.values()):
        s = replace(STAGE1, thrust_fraction=tf, rotation_share=rot)
        (sa, a), (sl, lem) = fly("aggressive", s, lead), fly("lemniscate", s, lead)
        ok = (sa == sl == "ok" and all(np.all(a[w] <= base[w]) for w in base) and np.all(lem["6-12"] <= 1e-4))
        print(f"thrust_fraction {tf:.2f} rotation_share {rot:.2f} lead {lead!s:5} | Eq. (45) 0-10 "
              f"{np.round(a['0-10'], 3)} 10-20 {np.array2string(a['10-20'], precision=2)} | Eq. (46) 6-12 "
              f"{np.array2string(lem['6-12'], precision=2)} {'MEETS' if ok else ''}", flush=True)
        if ok:
            chosen.append((tf, rot, lead))
    print("points meeting both:", chosen)


if __name__ == "__main__":
    main()
