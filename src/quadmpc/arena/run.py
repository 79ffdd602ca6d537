"""The arena's runner: the matrix, its flights through the campaign engine, the failure
searches, and the summary.

Every cell is a small campaign (:func:`quadmpc.campaign.run_campaign` with
:func:`~.cells.fly_cell` as its flight function) in its own store ``DIR/cells/CELL/``, so a
re-run skips every stored flight. One Dask cluster serves all the cells: a local one started
once (``workers``) or a running one (``scheduler``). ``inprocess=True`` flies in this process
(tests; no Dask). docs/design/arena.md has the definitions.
"""
from __future__ import annotations

import functools
import math
import sqlite3
import time
from pathlib import Path

import numpy as np

from .cells import (EXPERIMENTS, ROTORPY_TRAJECTORY, TRAJECTORIES, VEHICLES, Cell, cell_envelope, cell_scenario,
                    fly_cell, nominal_vehicle, skip_reason, steady_window)

__all__ = ["ArenaPlan", "plan_matrix", "bisect_threshold", "run_arena", "summarize_rows", "DEFAULT_CONTROLLERS",
           "QUICK_CONTROLLERS", "PEERS", "SUCCESS_LEVEL", "DEFAULT_ENVELOPE"]

PEERS = ("indi", "nmpc", "nmpc-offset")
"""The state-of-the-art peers: flown by default whenever the registry holds them."""
DEFAULT_CONTROLLERS = ("robust", "proposed", "proposed-dob", "pid-ff", "mpc-pid") + PEERS
QUICK_CONTROLLERS = ("robust", "proposed", "pid-ff") + PEERS
SUCCESS_LEVEL = 0.9
"""The failure intensity is where the success rate drops below this."""
DEFAULT_ENVELOPE = 2.0
"""m: a flight whose true position leaves a 2 m tube around the reference is lost."""
QUICK = {"trajectories": ("hover", "random"), "vehicles": ("paper", "crazyflie"), "trials": 2,
         "search_trajectory": "hover", "search_t_final": 4.0, "search_steps": 4, "search_trials": 2}
FULL = {"trajectories": TRAJECTORIES, "vehicles": VEHICLES, "trials": 10,
        "search_trajectory": "lemniscate", "search_t_final": None, "search_steps": 6, "search_trials": 5}
ROTORPY = {"vehicles": ("crazyflie", "hummingbird"), "experiments": {"nominal": (0.0,), "wind": (2.0,), "mass": (0.2,)},
           "trials": 1}


def registered(names):
    from ..control.registry import CONTROLLER_NAMES
    return tuple(n for n in names if n in CONTROLLER_NAMES)


def check_controllers(names):
    from ..control.registry import CONTROLLER_NAMES
    for n in names:
        if n not in CONTROLLER_NAMES:
            raise ValueError(f"--controllers: unknown controller '{n}' (known: {', '.join(CONTROLLER_NAMES)})")
    if not names:
        raise ValueError("--controllers: no controller given")
    return tuple(dict.fromkeys(names))


class ArenaPlan:
    """What an arena run flies: cells, controllers, trials and the searches."""

    def __init__(self, cells, skipped, controllers, trials, search, world):
        self.cells, self.skipped, self.controllers, self.trials = cells, skipped, controllers, trials
        self.search, self.world = search, world


def plan_matrix(quick=False, controllers=None, experiments=None, vehicles=None, trajectories=None, trials=None,
                world="quadmpc", search=True):
    """The arena's matrix.

    ``world="quadmpc"``: every experiment at its levels (``--quick``: its quick levels) x every
    trajectory x every vehicle; ``world="rotorpy"``: RotorPy's small matrix (both RotorPy
    presets, aerodynamics on, nominal, a 2 m/s wind and a 20 % mass error, on RotorPy's circle).
    Cells that would have no effect are listed in ``skipped`` with the reason. Unknown names
    raise ValueError with one line.
    """
    if controllers is None:
        controllers = registered(QUICK_CONTROLLERS if quick else DEFAULT_CONTROLLERS)
    controllers = check_controllers(tuple(controllers))
    if experiments is not None:
        for e in experiments:
            if e not in EXPERIMENTS:
                raise ValueError(f"--experiments: unknown experiment '{e}' (known: {', '.join(EXPERIMENTS)})")
    if vehicles is not None:
        for v in vehicles:
            if v not in VEHICLES:
                raise ValueError(f"--vehicles: unknown vehicle '{v}' (known: {', '.join(VEHICLES)})")
    if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int) or trials < 1):
        raise ValueError(f"--trials: must be an integer >= 1, got {trials!r}")
    cfg = QUICK if quick else FULL
    cells, skipped = [], []
    if world == "rotorpy":
        import importlib.util
        if importlib.util.find_spec("rotorpy") is None:
            from ..extras import MissingExtraError
            raise MissingExtraError("the RotorPy arena", "rotorpy", "rotorpy")
        vs = tuple(vehicles) if vehicles else ROTORPY["vehicles"]
        for v in vs:
            if v == "paper":
                raise ValueError("--vehicles: the RotorPy matrix flies RotorPy's presets (crazyflie, hummingbird)")
        for e, levels in ROTORPY["experiments"].items():
            if experiments is not None and e not in experiments:
                continue
            for v in vs:
                for I in levels:
                    cells.append(Cell(e, I, ROTORPY_TRAJECTORY, v, world="rotorpy"))
        return ArenaPlan(cells, skipped, controllers, trials or ROTORPY["trials"], None, world)
    if world != "quadmpc":
        raise ValueError(f"--world: unknown world '{world}' (known: quadmpc, rotorpy)")
    exps = tuple(experiments) if experiments else tuple(EXPERIMENTS)
    vs = tuple(vehicles) if vehicles else cfg["vehicles"]
    trajs = tuple(trajectories) if trajectories else cfg["trajectories"]
    for e in exps:
        levels = EXPERIMENTS[e].quick if quick else EXPERIMENTS[e].levels
        for v in vs:
            for tr in trajs:
                for I in levels:
                    c = Cell(e, I, tr, v)
                    why = skip_reason(c)
                    if why:
                        skipped.append({"cell": c.as_json(), "reason": why})
                    else:
                        cells.append(c)
    srch = None
    if search:
        srch = {"trajectory": cfg["search_trajectory"], "t_final": cfg["search_t_final"],
                "steps": cfg["search_steps"], "trials": cfg["search_trials"],
                "kinds": tuple(e for e in exps if EXPERIMENTS[e].search_max is not None), "vehicles": vs}
    return ArenaPlan(cells, skipped, controllers, trials or cfg["trials"], srch, world)


def bisect_threshold(success_at, lo, hi, steps, level=SUCCESS_LEVEL):
    """The intensity where the success rate drops below ``level``, by bisection on [lo, hi].

    ``success_at(x)`` gives the success rate (0-1) at intensity ``x``; it is assumed to fall
    with ``x`` (one crossing). The search evaluates ``hi`` first (if it still succeeds, the
    threshold is above the range: ``{"above": hi}``), then ``lo`` (if it already fails:
    ``{"below": lo}``), then ``steps`` midpoints: at most ``steps + 2`` evaluations, and the
    threshold is bracketed within ``(hi - lo) / 2**steps``.

    Returns
    -------
    dict
        ``lo`` (the largest intensity seen to succeed), ``hi`` (the smallest seen to fail),
        ``threshold`` (their midpoint, or None outside the range), ``evaluations`` [[x, rate], ...].
    """
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"bisection range: need lo < hi, got [{lo}, {hi}]")
    evals = []

    def at(x):
        r = float(success_at(x))
        evals.append([float(x), r])
        return r

    out = {"level": level, "range": [float(lo), float(hi)], "steps": int(steps), "evaluations": evals}
    if at(hi) >= level:
        return {**out, "lo": float(hi), "hi": None, "threshold": None, "above": float(hi)}
    if at(lo) < level:
        return {**out, "lo": None, "hi": float(lo), "threshold": None, "below": float(lo)}
    for _ in range(int(steps)):
        mid = 0.5 * (lo + hi)
        if at(mid) >= level:
            lo = mid
        else:
            hi = mid
    return {**out, "lo": float(lo), "hi": float(hi), "threshold": 0.5 * (lo + hi)}


# ----------------------------------------------------------------------------------------- flights

class _Runner:
    """Flies cells: through the campaign engine on one cluster, or in this process."""

    def __init__(self, out, workers=None, scheduler=None, inprocess=False, envelope=DEFAULT_ENVELOPE, log=None,
                 quiet=True):
        self.out, self.workers, self.scheduler, self.inprocess = Path(out), workers, scheduler, inprocess
        self.envelope, self.log, self.quiet = envelope, log or (lambda s: None), quiet
        self.cluster = None
        self.flown = 0
        self.stored = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None

    def _address(self):
        if self.scheduler:
            return self.scheduler
        if self.cluster is None:
            import logging

            import dask
            from dask.distributed import LocalCluster

            from ..campaign.cluster import default_workers
            k = self.workers or default_workers()
            with dask.config.set({"distributed.scheduler.allowed-failures": 3,
                                  "distributed.scheduler.worker-saturation": 1.0}):
                self.cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True,
                                            dashboard_address=":0",
                                            silence_logs=logging.ERROR if self.quiet else logging.WARNING)
        return self.cluster.scheduler_address

    def folder(self, cell):
        return self.out / "cells" / cell.id

    def rows(self, cell, controllers, trials):
        """The stored rows of ``cell`` (flying the missing ones first)."""
        sc = cell_scenario(cell)
        vehicle = nominal_vehicle(cell.vehicle)
        flight = functools.partial(fly_cell, cell=cell)
        envelope = cell_envelope(cell, self.envelope)
        if self.inprocess:
            from ..campaign.store import CampaignStore, campaign_config
            with CampaignStore(self.folder(cell), campaign_config(sc, vehicle=vehicle, envelope=envelope)) as st:
                todo = list(st.pending(sc.name, controllers, trials))
                for c, s in todo:
                    st.insert(flight(sc, c, s, faults=(), envelope=envelope, vehicle=vehicle))
                self.flown += len(todo)
                self.stored += len(controllers) * trials - len(todo)
        else:
            from ..campaign import run_campaign
            res = run_campaign(sc, trials, controllers, scheduler=self._address(), out=self.folder(cell),
                               flight=flight, plots=False, vehicle=vehicle, envelope=envelope, quiet=self.quiet,
                               warn=lambda s: None)
            self.flown += res.computed
            self.stored += len(controllers) * trials - res.computed
            if res.n_lost:
                self.log(f"{cell.id}: {res.n_lost} flights could not be run; run the same command again to retry")
        return _read_rows(self.folder(cell) / "campaign.sqlite", sc.name, controllers, trials)


def _read_rows(path, scenario, controllers, trials):
    db = sqlite3.connect(path)
    try:
        marks = ", ".join("?" for _ in controllers)
        cur = db.execute(f"SELECT * FROM flights WHERE scenario = ? AND controller IN ({marks}) AND seed < ? "
                         "ORDER BY controller, seed", (scenario, *controllers, trials))
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r)) for r in cur.fetchall()]
    finally:
        db.close()


# ----------------------------------------------------------------------------------------- summary

def _pct(vals, q):
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.percentile(vals, q)) if vals else None


def steady_rms(row, cell):
    """RMS of the position error norm over the steady part (m), from the row's per-axis MSE
    of that window: sqrt(mse_x + mse_y + mse_z); None if the flight did not fly it."""
    from ..campaign.store import mse_column
    from ..metrics import format_window
    lab = format_window(steady_window(cell))
    m = [row.get(mse_column(lab, a)) for a in "xyz"]
    return None if any(v is None for v in m) else math.sqrt(sum(m))


def summarize_rows(rows, cell, controllers):
    """Per controller: trials, successes, success rate, p50/p99 of the steady-part RMS over
    the successful trials, compute per plan (median over trials of each trial's median plan
    time; p99: the largest of the trials' 99th percentiles), compute per step (each trial's
    wall time over its steps, at 200 Hz, in RotorPy at 100 Hz; median and p99 over trials), solver failures (the
    sum of the log's ``mpc_failures``), and the failures by status kind."""
    from ..interfaces import status_kind
    rotorpy = cell.world == "rotorpy"
    dt = 0.01 if rotorpy else 0.005     # RotorPy's loop steps at its 100 Hz, ours at the attitude rate
    out = {}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        ok = [r for r in rs if r["success"]]
        rms = [steady_rms(r, cell) for r in ok]
        steps = [1e3 * r["wall_s"] / max(1, round((r["t_end"] or 0.0) / dt)) for r in rs
                 if r.get("wall_s") is not None and r.get("t_end")]
        kinds = {}
        for r in rs:
            if not r["success"]:
                k = status_kind(r["status"])
                kinds[k] = kinds.get(k, 0) + 1
        s = {"trials": len(rs), "ok": len(ok), "success_rate": len(ok) / len(rs) if rs else None,
             "rms_steady_m": {"p50": _pct(rms, 50), "p99": _pct(rms, 99)},
             "plan_ms": {"p50": _pct([r["solve_ms_p50"] for r in rs], 50),
                         "p99": max([r["solve_ms_p99"] for r in rs if r["solve_ms_p99"] is not None], default=None)},
             "step_ms": {"p50": _pct(steps, 50), "p99": _pct(steps, 99)},
             "solver_failures": int(sum(r["mpc_failures"] or 0 for r in rs)),
             "failures": kinds}
        reasons = {}
        if s["rms_steady_m"]["p50"] is None:
            reasons["rms_steady_m"] = "no successful trial"
        if s["plan_ms"]["p50"] is None:
            reasons["plan_ms"] = ("not measured in the RotorPy world" if rotorpy else
                                  "the controller reports no plan times (no MPC)") if rs else "no trial"
        if reasons:
            s["null_reasons"] = reasons
        out[c] = s
    return out


# ----------------------------------------------------------------------------------------- searches

def _search_vehicle(kind, vehicles):
    if not EXPERIMENTS[kind].needs_aero:
        return "paper" if "paper" in vehicles else vehicles[0]
    for v in vehicles:
        if nominal_vehicle(v).has_aero:
            return v
    return None


def _searches(plan, runner, log):
    srch = plan.search
    fails, margins = {}, {}
    for kind in srch["kinds"]:
        v = _search_vehicle(kind, srch["vehicles"])
        target = margins if kind == "delay" else fails
        level = 1.0 if kind == "delay" else SUCCESS_LEVEL
        target[kind] = {}
        for c in plan.controllers:
            if v is None:
                target[kind][c] = {"skipped": "no effect: no vehicle of the run has aerodynamic coefficients"}
                continue

            def rate(x, kind=kind, v=v, c=c):
                cell = Cell(kind, float(x), srch["trajectory"], v, t_final=srch["t_final"])
                rs = runner.rows(cell, (c,), srch["trials"])
                return sum(r["success"] for r in rs) / len(rs)

            r = bisect_threshold(rate, 0.0, EXPERIMENTS[kind].search_max, srch["steps"], level)
            r.update(vehicle=v, trajectory=srch["trajectory"], trials=srch["trials"])
            target[kind][c] = r
            log(f"search {kind} {c}: " + _bracket(r))
    return fails, margins


def _bracket(r):
    if "skipped" in r:
        return r["skipped"]
    if r.get("above") is not None:
        return f"> {r['above']:.4g} (never below the level in range)"
    if r.get("below") is not None:
        return f"< {r['below']:.4g} (fails undisturbed)"
    return f"[{r['lo']:.4g}, {r['hi']:.4g}]"


# ----------------------------------------------------------------------------------------- the run

def _check_out(out):
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out '{out}': exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".quadmpc-arena-probe"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"--out '{out}': cannot be written ({e.strerror or e})") from None
    return out


def run_arena(out, *, quick=False, controllers=None, experiments=None, vehicles=None, trajectories=None, trials=None,
              workers=None, scheduler=None, world="quadmpc", search=True, envelope=DEFAULT_ENVELOPE, inprocess=False,
              log=None, figures=True, quiet=True):
    """Fly the arena (:func:`plan_matrix`) and write ``out/arena.json`` and ``out/arena.md``.

    Parameters
    ----------
    out : path, the folder of the stores (``out/cells/CELL/``), arena.json, arena.md and figures
    quick : bool, the quick matrix (:data:`QUICK`) instead of the full one (:data:`FULL`)
    controllers, experiments, vehicles, trajectories : sequences of names, optional
        Default: every experiment, the matrix's vehicles and trajectories, and the
        controllers of :data:`DEFAULT_CONTROLLERS` (quick: :data:`QUICK_CONTROLLERS`) that
        the registry holds. Controllers are checked against the registry now.
    trials : int >= 1, optional, seeded trials per cell
    workers : int >= 1, optional, processes of one local Dask cluster for every cell
    scheduler : str, optional, address of a running Dask scheduler (exclusive with ``workers``)
    world : "quadmpc" or "rotorpy"
    search : bool, run the failure-intensity and delay-margin searches
    envelope : float, m, the tube of :data:`DEFAULT_ENVELOPE` (see :func:`~.cells.cell_envelope`)
    inprocess : bool, fly in this process without Dask (tests)
    log : callable ``(text)``, optional, one line per cell and per search
    figures : bool, draw the PNG figures of arena.md

    Returns
    -------
    dict
        What arena.json holds. Re-running with the same ``out`` flies only the flights its
        stores lack (``flights_flown``; ``flights_already_stored`` counts the others).

    Raises
    ------
    ValueError
        Unknown names, bad counts, an ``out`` that cannot be written (one line each).
    """
    say = log or (lambda s: None)
    if workers is not None and scheduler:
        raise ValueError("give either --workers or --scheduler, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"--workers: must be an integer >= 1, got {workers!r}")
    plan = plan_matrix(quick, controllers, experiments, vehicles, trajectories, trials, world, search)
    out = _check_out(out)
    t0 = time.perf_counter()
    cells = []
    with _Runner(out, workers, scheduler, inprocess, envelope, say, quiet) as runner:
        for i, cell in enumerate(plan.cells):
            rows = runner.rows(cell, plan.controllers, plan.trials)
            cells.append({**cell.as_json(), "steady_window_s": list(steady_window(cell)),
                          "envelope_m": cell_envelope(cell, envelope),
                          "controllers": summarize_rows(rows, cell, plan.controllers)})
            say(f"[{i + 1}/{len(plan.cells)}] {cell.id}: " + ", ".join(
                f"{c} {s['ok']}/{s['trials']}" for c, s in cells[-1]["controllers"].items()))
        fails, margins = _searches(plan, runner, say) if plan.search and plan.search["kinds"] else ({}, {})
        flown, stored = runner.flown, runner.stored
    result = {"schema": 1, "quick": bool(quick), "world": world, "controllers": list(plan.controllers),
              "trials": plan.trials, "envelope_m": envelope, "success_level": SUCCESS_LEVEL,
              "steady_part": "the second half of each flight, (T/2, T)",
              "experiments": {e.name: e.meaning for e in EXPERIMENTS.values()},
              "cells": cells, "skipped": plan.skipped,
              "failure_intensity": fails, "delay_margin_s": margins,
              "search": None if not plan.search else {k: (list(v) if isinstance(v, tuple) else v)
                                                      for k, v in plan.search.items()},
              "flights_flown": flown, "flights_already_stored": stored,
              "wall_s": time.perf_counter() - t0}
    from ..jsonout import dumps
    from .report import write_markdown
    (out / "arena.json").write_text(dumps(result, indent=1) + "\n")
    write_markdown(result, out, figures=figures)
    return result
