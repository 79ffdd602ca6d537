"""How ``nmpc``'s weights were tuned (docs/design/nmpc.md "Tuning"): the baselines' procedure and budget.

The same procedure ``quadmpc.tuning`` gives the paper's baselines (docs/design/tuning-and-baselines.md "Tuning"):

* **flight**: ``HelixReference()`` (not one of the paper's trajectories), 10 s, Table 1's vehicle
  from rest, level, 1 m off its start on every axis, with Table 6's observation errors (seed 0);
* **objective**: the total position MSE over the flight (m^2), the divergence penalty for a flight
  that does not finish (``quadmpc.tuning.flight_objective``);
* **search**: ``quadmpc.tuning.compass_search`` in log-weight space from the published weights
  (Sun et al. 2022: Q_p (200, 200, 500), Q_v 1, Q_q (5, 5, 200), Q_w 1, R 6), each weight within
  [1/100, 100] x its start, rounded to 4 digits, coordinates in an order drawn from the seed;
* **budget**: 80 closed-loop flights, the start included.

Searched: Q_p horizontal and vertical, Q_v, Q_q tilt (x, y) and yaw (z), Q_w, R (7 coordinates).
The replanning period is not searched here (``benchmarks/nmpc_measure.py rates`` measures it).

Run: ``python benchmarks/tune_nmpc.py [--budget 80] [--seed 0] [--controller nmpc]``; prints one
line per flight and the best weights.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from quadmpc.control.registry import make_controller
from quadmpc.plant import make_state
from quadmpc.references import HelixReference
from quadmpc.sim import SimConfig, simulate
from quadmpc.tuning import TUNING_NOISE, TUNING_OFFSET, TUNING_T_FINAL, compass_search, flight_objective
from quadmpc.vehicle import PAPER

COORDS = ("Q_p_xy", "Q_p_z", "Q_v", "Q_q_xy", "Q_q_z", "Q_w", "R")
START = np.array([200.0, 500.0, 1.0, 5.0, 200.0, 1.0, 6.0])


def settings_of(values, base=None):
    """NMPCSettings with the seven searched weights ``values`` (in the order of COORDS)."""
    from quadmpc.control.nmpc import NMPCSettings
    pxy, pz, qv, qxy, qz, qw, r = (float(v) for v in values)
    return (base or NMPCSettings()).replace(Q_p=(pxy, pxy, pz), Q_v=qv, Q_q=(qxy, qxy, qz), Q_w=qw, R=r)


def objective(values, controller="nmpc", t_final=TUNING_T_FINAL, seed=0):
    ref = HelixReference()
    ctrl = make_controller(controller, PAPER, settings=settings_of(values))
    x0 = make_state(p=ref.sample(0.0).p + np.asarray(TUNING_OFFSET), vehicle=PAPER)
    res = simulate(PAPER, ctrl, ref, x0, SimConfig(t_final=t_final), noise=TUNING_NOISE, seed=seed)
    return flight_objective(res, t_final)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=80)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--controller", default="nmpc")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()

    def f(logx):
        return objective(np.exp(logx), args.controller, seed=args.seed)

    def progress(n, x, fy, fx):
        print(f"{n:3d} {' '.join(f'{c}={v:.4g}' for c, v in zip(COORDS, x))}  J={fy:.5g} (best {min(fy, fx):.5g})"
              f"  {time.perf_counter() - t0:.0f} s", flush=True)
    x0 = np.log(START)
    lo, hi = x0 - math.log(100.0), x0 + math.log(100.0)
    x, fx, hist = compass_search(f, x0, args.budget, np.random.default_rng(args.seed), lo=lo, hi=hi,
                                 progress=progress)
    print(f"start J={hist[0][1]:.5g}; best J={fx:.5g} after {len(hist)} flights:")
    print("  " + ", ".join(f"{c}={v:.4g}" for c, v in zip(COORDS, np.exp(x))))


if __name__ == "__main__":
    main()
