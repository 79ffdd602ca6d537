"""Tuning of the Sec. 4.2 baselines, ``pid-ff`` and ``mpc-pid``.

The paper gives no gains for its baselines. To compare against baselines that were
tuned with equal effort, and not against ones detuned by accident, each gets:

* the same **tuning flight**: :class:`~quadmpc.references.HelixReference` with its
  defaults (radius 2 m, 1 rad/s, climbing 0.5 m/s, yawing 0.5 rad/s; not one of the
  paper's trajectories), 10 s, from rest, level, ``TUNING_OFFSET`` = (-1, -1, -1) m from
  its start point: like the paper's scenarios (Eq. 45 starts 3.6 m off), the flight opens
  with a large error and a velocity step, so the gains must handle saturation (tuned from
  the start point itself, pid-ff overshot Eq. (45) by 8 m and never recovered);
* the same **objective**: the total position MSE, sum over x, y, z of the mean squared
  error of the true position over the whole flight (m^2), flown with the paper's own
  observation errors (Table 6, one fixed seed); a run that diverges or stops scores
  ``DIVERGED_PENALTY * (2 - t_stop / t_final)``, above any flight that lands (without the
  observation errors the search ran to gains at the edge of the 5 ms loop's stability,
  which fly away once the sensors have Table 6's errors);
* the same **search**: a compass (coordinate) search in log-gain space, step x2 halved
  after a sweep without improvement, coordinates visited in an order drawn from ``seed``,
  every candidate rounded to 4 significant digits (the file holds the gains evaluated),
  each gain kept within [1/100, 100] x its start;
* the same **budget** of closed-loop evaluations (``budget``, the start included) and the
  same **start** for the gains they share (the attitude PID's roll/pitch gains).

Searched: the attitude PID's roll/pitch gains (angle P, rate P, rate D), and for
``pid-ff`` the position loop's P and D (horizontal and vertical). Not searched, fixed
at their documented starting values: the yaw gains (yaw does not move the thrust axis,
so the position objective cannot see them), the integrators and their clamps (they act
on biases the nominal tuning flight does not have), the D filter, the rate limit and the
thrust and tilt limits.

``python -m quadmpc.tuning --write`` reruns the search and rewrites
``quadmpc/data/baseline_gains.toml``; docs/design/tuning-and-baselines.md "Baselines" has the procedure's
history, the gains and the figures.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import math
import sys
import time
from dataclasses import asdict, replace
from importlib import resources
from pathlib import Path

import numpy as np

from .control.pid import (BASELINE_NAMES, GAINS_RESOURCE, PIDGains, PositionPIDGains,
                          make_mpc_pid, make_pid_ff)
from .metrics import tracking_metrics
from .plant import make_state
from .references import HelixReference
from .sensors import TABLE6
from .sim import SimConfig, simulate
from .vehicle import PAPER

__all__ = ["START", "SEARCH_SPACE", "DIVERGED_PENALTY", "TUNING_T_FINAL", "TUNING_NOISE", "TUNING_OFFSET",
           "tuning_objective",
           "tuning_flight", "flight_objective",
           "compass_search", "tune_baselines", "gains_toml", "main"]

TUNING_T_FINAL = 10.0
"""Length of the tuning flight, s (the helix's own duration)."""

TUNING_OFFSET = (-1.0, -1.0, -1.0)
"""Initial position minus the helix's start point, m (the vehicle starts at rest, level)."""

TUNING_NOISE = TABLE6
"""Observation errors of the tuning flight: Table 6 (Sec. 4.2.4)."""

DIVERGED_PENALTY = 1e3
"""m^2; a diverged run scores between 1 and 2 times this, later failures lower."""

_START_ATT = PIDGains(k_angle=(10.0, 10.0, 5.0), kp_rate=(60.0, 60.0, 30.0),
                      ki_rate=(20.0, 20.0, 10.0), kd_rate=(0.02, 0.02, 0.0),
                      i_limit=(5.0, 5.0, 2.0), d_tau=0.01, max_rate=10.0)
START = {
    "pid-ff": {"position": PositionPIDGains(kp=(6.0, 6.0, 8.0), kd=(4.0, 4.0, 5.0),
                                            ki=(0.5, 0.5, 1.0), i_limit=(2.0, 2.0, 2.0)),
               "attitude": _START_ATT},
    "mpc-pid": {"attitude": _START_ATT},
}
"""Starting gains. Attitude: a rate loop at 60 1/s (kp dt = 0.3 at 200 Hz: fast against
the 5 ms step, well inside its stability limit), an angle loop at 10 1/s (a sixth of it),
rate D 0.02, rate I 20 1/s^2 (integral time kp/ki = 3 s), angle-loop rate limit 10 rad/s
(573 deg/s, an agile-flight value; PX4's default roll-rate limit is 220 deg/s). Position:
poles near 2.4 1/s horizontally (kp 6, kd 4, damping 0.8), a quarter of the angle loop,
slightly stiffer in z; integral times kp/ki of 8-12 s. Yaw at half the roll/pitch gains."""

SEARCH_SPACE = {
    "pid-ff": (("position", "kp", (0, 1)), ("position", "kp", (2,)),
               ("position", "kd", (0, 1)), ("position", "kd", (2,)),
               ("attitude", "k_angle", (0, 1)), ("attitude", "kp_rate", (0, 1)),
               ("attitude", "kd_rate", (0, 1))),
    "mpc-pid": (("attitude", "k_angle", (0, 1)), ("attitude", "kp_rate", (0, 1)),
                ("attitude", "kd_rate", (0, 1))),
}
"""Searched coordinates: (section, field, axes set together)."""

_FACTORIES = {"pid-ff": make_pid_ff, "mpc-pid": make_mpc_pid}


def _round_sig(x, digits=4):
    if x == 0.0 or not math.isfinite(x):
        return x
    return round(x, digits - 1 - int(math.floor(math.log10(abs(x)))))


def _get(gains, coord):
    sec, name, axes = coord
    return getattr(gains[sec], name)[axes[0]]


def _with(gains, coord, value):
    sec, name, axes = coord
    vec = list(getattr(gains[sec], name))
    for i in axes:
        vec[i] = value
    out = dict(gains)
    out[sec] = replace(gains[sec], **{name: tuple(vec)})
    return out


def tuning_flight(name, gains, t_final=TUNING_T_FINAL, vehicle=PAPER, reference=None,
                  noise=TUNING_NOISE, seed=0):
    """Fly baseline ``name`` with ``gains`` on the tuning flight; a FlightResult."""
    reference = reference or HelixReference()
    ctrl = _FACTORIES[name](vehicle, gains=gains)
    x0 = make_state(p=reference.sample(0.0).p + np.asarray(TUNING_OFFSET), vehicle=vehicle)
    return simulate(vehicle, ctrl, reference, x0, SimConfig(t_final=t_final), noise=noise, seed=seed)


def flight_objective(res, t_final):
    """Total position MSE of a flight (m^2, summed over axes), or the divergence penalty."""
    log = res.log
    if not res.ok:
        t_stop = float(log.t[-1]) if len(log) else 0.0
        return DIVERGED_PENALTY * (2.0 - t_stop / t_final)
    m = tracking_metrics(log.t, log.position(), log.reference_position(), [(0.0, t_final)])
    val = float(np.sum(next(iter(m.mse.values()))))
    return val if math.isfinite(val) else 2.0 * DIVERGED_PENALTY


def tuning_objective(name, gains, t_final=TUNING_T_FINAL, vehicle=PAPER, reference=None,
                     noise=TUNING_NOISE, seed=0):
    """The tuning objective of baseline ``name`` with ``gains``: the total position MSE
    (m^2, summed over x, y, z) of the tuning flight, or the divergence penalty.

    Parameters
    ----------
    name : "pid-ff" or "mpc-pid"
    gains : dict of sections ({"position": ..., "attitude": ...}), as in the gains file
    t_final : float, s
    reference : a position reference; the helix by default
    noise : ObservationNoise (Table 6 by default); seed : int, seeds it
    """
    res = tuning_flight(name, gains, t_final, vehicle, reference, noise, seed)
    return flight_objective(res, t_final)


def compass_search(f, x0, budget, rng, step=math.log(2.0), lo=None, hi=None, digits=4,
                   progress=None):
    """Minimise ``f`` over log-gains by compass search within ``budget`` evaluations.

    Each candidate is rounded to ``digits`` significant digits in gain space before it
    is evaluated; a sweep visits the coordinates in an order drawn from ``rng``, trying
    +step then -step, moving on the first improvement; a sweep without improvement
    halves the step.

    Returns
    -------
    x_best (log-gains), f_best, history : list of (log-gains, value)
    """
    def rounded(x):
        return np.log([_round_sig(float(v), digits) for v in np.exp(x)])

    x = rounded(np.asarray(x0, dtype=float))
    lo = np.full_like(x, -np.inf) if lo is None else np.asarray(lo, float)
    hi = np.full_like(x, np.inf) if hi is None else np.asarray(hi, float)
    fx = f(x)
    history = [(x.copy(), fx)]
    seen = {tuple(np.round(x, 12)): fx}
    while len(history) < budget:
        improved = False
        for i in rng.permutation(len(x)):
            for sign in (1.0, -1.0):
                if len(history) >= budget:
                    break
                y = x.copy()
                y[i] = min(max(y[i] + sign * step, lo[i]), hi[i])
                y = rounded(y)
                key = tuple(np.round(y, 12))
                if key in seen:
                    continue
                fy = f(y)
                seen[key] = fy
                history.append((y.copy(), fy))
                if progress:
                    progress(len(history), np.exp(y), fy, fx)
                if fy < fx:
                    x, fx, improved = y, fy, True
                    break
        if not improved:
            step *= 0.5
            if step < 1e-3:
                break
    return x, fx, history


def tune_baselines(budget=80, seed=0, t_final=TUNING_T_FINAL, names=BASELINE_NAMES,
                   vehicle=PAPER, progress=None):
    """Tune each baseline with the same budget, search, objective and flight; ``seed``
    draws the coordinate order and the observation errors.

    Returns
    -------
    dict name -> {"gains": dict of sections, "objective": float (m^2),
    "start_objective": float, "evaluations": int, "history": list, "wall_time": float}
    """
    out = {}
    for name in names:
        start = START[name]
        space = SEARCH_SPACE[name]
        x0 = np.log([_get(start, c) for c in space])

        def gains_of(x, start=start, space=space):
            g = dict(start)
            for c, v in zip(space, np.exp(x)):
                g = _with(g, c, _round_sig(float(v)))
            return g

        def f(x, name=name, gains_of=gains_of):
            return tuning_objective(name, gains_of(x), t_final, vehicle, seed=seed)

        def report(k, gains, fy, fx, name=name):
            if progress:
                progress(f"{name} {k:3d}/{budget}: J = {fy:.5g} (best {min(fx, fy):.5g}) at "
                         + ", ".join(f"{v:.4g}" for v in gains))

        wall0 = time.perf_counter()
        x, fx, hist = compass_search(f, x0, budget, np.random.default_rng(seed),
                                     lo=x0 - math.log(100.0), hi=x0 + math.log(100.0), progress=report)
        out[name] = {"gains": gains_of(x), "objective": fx, "start_objective": hist[0][1],
                     "evaluations": len(hist), "history": hist,
                     "wall_time": time.perf_counter() - wall0}
    return out


def _toml_value(v):
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    return repr(float(v))


def gains_toml(results, budget, seed, t_final, command):
    """The text of the gains file for the results of :func:`tune_baselines`."""
    date = _dt.date.today().isoformat()
    lines = [
        "# Gains of the Sec. 4.2 baselines (mpc-pid, pid-ff), read by quadmpc.control.pid.",
        "#",
        "# Found by quadmpc.tuning (docs/design/tuning-and-baselines.md \"Baselines\"): compass search in log-gain",
        f"# space, {budget} closed-loop evaluations per baseline (start included), seed {seed},",
        f"# objective = total position MSE (m^2, sum over x, y, z) of a {t_final:g} s flight of",
        "# HelixReference() (r 2 m, 1 rad/s, climb 0.5 m/s, yaw 0.5 rad/s), from rest at its start",
        f"# point + {list(TUNING_OFFSET)} m, Table 1 vehicle, Table 6 observation errors (seed {seed}).",
        "# Searched: roll/pitch angle P, rate P and rate D (both baselines), position P and D",
        "# (pid-ff); every other value is the documented start, quadmpc.tuning.START.",
        f"# Written {date} by: {command}",
        "#",
        "# Units: position kp 1/s^2, kd 1/s, ki 1/s^3, i_limit m/s^2; attitude k_angle 1/s,",
        "# kp_rate 1/s, ki_rate 1/s^2, kd_rate -, i_limit rad/s^2, d_tau s, max_rate rad/s.",
        "# Vectors are [x, y, z].",
    ]
    for name, r in results.items():
        for sec, g in r["gains"].items():
            lines += ["", f"[{name}.{sec}]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in asdict(g).items()]
        lines += ["", f"[{name}.tuning]",
                  f"objective = {_toml_value(r['objective'])}",
                  f"start_objective = {_toml_value(r['start_objective'])}",
                  f"evaluations = {int(r['evaluations'])}",
                  f"t_final = {_toml_value(t_final)}",
                  'trajectory = "HelixReference()"',
                  'noise = "TABLE6"',
                  f"start_offset = {_toml_value(TUNING_OFFSET)}",
                  f"seed = {int(seed)}"]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m quadmpc.tuning", description=__doc__.split("\n")[0],
                                 allow_abbrev=False)
    ap.add_argument("--budget", type=int, default=80, help="closed-loop evaluations per baseline")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-final", type=float, default=TUNING_T_FINAL, help="tuning flight, s")
    ap.add_argument("--write", action="store_true", help=f"rewrite quadmpc/{GAINS_RESOURCE}")
    ap.add_argument("--out", type=Path, help="write the gains file here instead")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    if args.budget < 1:
        ap.error("--budget must be >= 1")
    progress = None if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    res = tune_baselines(args.budget, args.seed, args.t_final, progress=progress)
    command = "python -m quadmpc.tuning " + " ".join(argv if argv is not None else sys.argv[1:])
    text = gains_toml(res, args.budget, args.seed, args.t_final, command.strip())
    for name, r in res.items():
        print(f"{name}: J = {r['objective']:.6g} m^2 (start {r['start_objective']:.6g}), "
              f"{r['evaluations']} evaluations, {r['wall_time']:.0f} s")
    if args.out or args.write:
        path = args.out or Path(str(resources.files("quadmpc").joinpath(GAINS_RESOURCE)))
        path.write_text(text, encoding="utf-8")
        print(f"wrote {path}")
    else:
        print(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
