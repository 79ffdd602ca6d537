"""How ``indi``'s gains were chosen (docs/design/indi.md "Tuning"): the baselines' procedure.

The same flight, objective, search and budget as ``pid-ff`` and ``mpc-pid`` got
(:mod:`quadmpc.tuning`, docs/design/tuning-and-baselines.md "Tuning"): the helix (not one of the paper's
trajectories), 10 s, Table 1's vehicle starting at rest 1 m off on every axis, Table 6's
observation errors (seed 0); the objective is the total position MSE over 0-10 s (a flight
that stops scores the divergence penalty); compass search in log-gain space (x2, /2, the step
halved after a sweep without improvement, gains rounded to 4 digits, within [1/100, 100] x the
start), 80 flights.

Searched: horizontal and vertical k_p and k_v, roll/pitch k_R and k_w, the filter's f_cut.
Fixed: yaw gains (yaw does not move the thrust axis, so the position objective cannot see
them), k_a = 0, the filter's damping, the thrust and tilt limits. Start: :data:`START`.

Its best point is not the registered gains (:data:`quadmpc.control.indi.INDI_GAINS` = :data:`START`):
it sits next to two divergence cliffs and loses the acrobatic loop and Sec. 4.2.4's force
(docs/design/indi.md "Tuning").

Run: ``python benchmarks/tune_indi.py [--budget 80] [--seed 0]`` (a few seconds a flight after
the first compile). Prints one line per flight and the best gains as an IndiGains literal.
"""
from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from quadmpc.control.indi import IndiController, IndiGains
from quadmpc.plant import make_state
from quadmpc.references import HelixReference
from quadmpc.sim import SimConfig, simulate
from quadmpc.tuning import (TUNING_NOISE, TUNING_OFFSET, TUNING_T_FINAL, compass_search, flight_objective)
from quadmpc.vehicle import PAPER

START = IndiGains(k_p=(16.0, 16.0, 16.0), k_v=(8.0, 8.0, 8.0), k_R=(170.0, 170.0, 60.0), k_w=(26.0, 26.0, 16.0),
                  f_cut=25.0)
"""The start: the position loop's poles at -4 (double, k_p = 16, k_v = 8) and the attitude loop's
at about -13 (k_R = 170, k_w = 26, damping 1), the ratios Tal and Karaman's gains give (their
position loop near 4 rad/s, attitude near 13 rad/s; docs/design/indi.md "Tuning"); the filter at
25 Hz, a quarter of the 200 Hz loop's Nyquist frequency."""

COORDS = (("k_p", (0, 1)), ("k_p", (2,)), ("k_v", (0, 1)), ("k_v", (2,)), ("k_R", (0, 1)), ("k_w", (0, 1)),
          ("f_cut", None))
"""The searched coordinates: a field and the axes that share its value (None: a scalar)."""


def _get(g, coord):
    name, axes = coord
    v = getattr(g, name)
    return float(v if axes is None else v[axes[0]])


def _with(g, coord, value):
    name, axes = coord
    if axes is None:
        return replace(g, **{name: float(value)})
    v = list(getattr(g, name))
    for i in axes:
        v[i] = float(value)
    return replace(g, **{name: tuple(v)})


def gains_of(x, start=START):
    g = start
    for c, v in zip(COORDS, np.exp(x)):
        g = _with(g, c, v)
    return g


def objective(gains, seed=0, t_final=TUNING_T_FINAL):
    """The baselines' tuning objective for ``indi`` with ``gains`` (m^2)."""
    ref = HelixReference()
    x0 = make_state(p=ref.sample(0.0).p + np.asarray(TUNING_OFFSET), vehicle=PAPER)
    try:
        ctrl = IndiController(PAPER, gains)
    except ValueError:
        return 2e3
    res = simulate(PAPER, ctrl, ref, x0, SimConfig(t_final=t_final), noise=TUNING_NOISE, seed=seed)
    return flight_objective(res, t_final)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=80)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    x0 = np.log([_get(START, c) for c in COORDS])
    span = math.log(100.0)

    def progress(n, gains, fy, fx):
        print(f"{n:3d} J={fy:.5g} (best {min(fy, fx):.5g}) " + " ".join(f"{v:.4g}" for v in gains), flush=True)

    x, fx, hist = compass_search(lambda y: objective(gains_of(y), args.seed), x0, args.budget,
                                 np.random.default_rng(args.seed), lo=x0 - span, hi=x0 + span, progress=progress)
    print(f"start J={hist[0][1]:.5g}, best J={fx:.5g} after {len(hist)} flights")
    print(repr(gains_of(x)))


if __name__ == "__main__":
    main()
