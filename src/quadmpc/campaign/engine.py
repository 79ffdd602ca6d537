"""The campaign engine: fly every (controller, seed) of a campaign on a Dask cluster.

:func:`fly` flies one seed's perturbed world (:mod:`.draws`) and returns one plain row;
:func:`run_campaign` sends the flights to a Dask cluster (a local cluster of processes, or
a running one given by its address) and writes every row into the store (:mod:`.store`) as
soon as it arrives. ``dask`` is imported only when a campaign has flights to fly.
:func:`summarize` and :func:`format_summary` give the 50/90/99th MSE percentiles per
controller. The flight functions run in Dask worker processes: everything they need is
importable at module level.
"""
from __future__ import annotations

import functools
import math
import os
import socket
import time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .draws import AXES, as_scenario, draw_flight
from .progress import format_duration
from .store import CampaignStore, campaign_config, finite_or_none, mse_column, result_fields, row_columns, window_labels

__all__ = ["fly", "run_campaign", "CampaignResult", "summarize", "format_summary"]


def fly(scenario, controller, seed, vehicle=None):
    """Fly campaign flight ``seed`` of ``controller`` on ``scenario`` and return its row.

    Parameters
    ----------
    scenario : str or Scenario
    controller : str, a name of ``CONTROLLER_NAMES``
    seed : int >= 0
    vehicle : Vehicle, optional
        The nominal vehicle (default: the paper's Table 1); the flight's true vehicle is
        its draw around it (:meth:`FlightDraw.vehicle`), the controller keeps the nominal one.

    Returns
    -------
    dict
        One value per column of :func:`row_columns` (JSON-serialisable; NaN becomes None).
        Never raises: an exception becomes the status ``"error: Type: message"``; a flight
        that diverges has the simulator's status (``"diverged at t=... s: reason"``).
        ``mpc_failures`` is the final ``LinearMPC.n_failures`` (failed axis solves that used
        the fallback of :mod:`quadmpc.control.mpc`).
    """
    from ..sim import SimConfig
    from ..scenarios import run_scenario
    from ..vehicle import PAPER
    wall0 = time.perf_counter()
    row = None
    try:
        sc = as_scenario(scenario)
        row = dict.fromkeys(name for name, _ in row_columns(window_labels(sc)))
        row.update(scenario=sc.name, controller=str(controller), seed=int(seed), status="error: not flown",
                   success=0)
        draw = draw_flight(sc, seed)
        row.update(draw.as_row())
        cfg = SimConfig(t_final=sc.t_final)
        nominal = PAPER if vehicle is None else vehicle
        r = run_scenario(draw.apply(sc), controller, seed=int(seed), vehicle=draw.vehicle(nominal),
                         controller_vehicle=nominal, config=cfg)
        row.update(result_fields(r, cfg.dt_attitude))
    except Exception as e:  # a flight never takes the campaign down: its row says what happened
        if row is None:
            row = {"scenario": str(getattr(scenario, "name", scenario)), "controller": str(controller),
                   "seed": int(seed)}
        row.update(status=f"error: {type(e).__name__}: {e}", success=0)
    row.update(wall_s=time.perf_counter() - wall0, finished_at=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row



@dataclass
class CampaignResult:
    """The outcome of :func:`run_campaign`.

    Attributes
    ----------
    scenario : str
    runs : int
    controllers : tuple of str
    store : Path, the SQLite file
    labels : tuple of str, the MSE windows
    summary : dict, see :func:`summarize`
    computed : int, flights flown by this call (the others were already in the store)
    compute_s : float, s, from the first submission to the last result
    wall_s : float, s, the whole call (cluster start and plots included)
    workers : int or None, workers of the cluster (None if nothing had to be flown)
    lost : list of (controller, seed, reason), flights the cluster could not run (not stored)
    plots : dict name -> Path
    units : str, of the MSE: "m^2" (position), "rad^2" (attitude scenarios)
    """

    scenario: str
    runs: int
    controllers: tuple
    store: Path
    labels: tuple
    summary: dict
    computed: int = 0
    compute_s: float = 0.0
    wall_s: float = 0.0
    workers: int | None = None
    lost: list = field(default_factory=list)
    plots: dict = field(default_factory=dict)
    units: str = "m^2"

    @property
    def throughput_flights_per_min(self):
        """Flights flown by this call per minute of compute, or None."""
        return 60.0 * self.computed / self.compute_s if self.computed and self.compute_s > 0 else None

    def to_json(self):
        return {"scenario": self.scenario, "runs": self.runs,
                "controllers": self.summary,
                "throughput_flights_per_min": self.throughput_flights_per_min,
                "workers": self.workers, "computed": self.computed, "mse_units": self.units,
                "compute_s": self.compute_s, "wall_s": self.wall_s,
                "lost": [{"controller": c, "seed": s, "reason": why} for c, s, why in self.lost],
                "store": str(self.store), "plots": {k: str(v) for k, v in self.plots.items()}}


def _check_count(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")
    return int(value)


def _default_workers():
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _connect(workers, scheduler, n_flights, allowed_failures, scheduler_timeout, quiet):
    """(client, cluster or None, number of workers)."""
    import logging

    try:
        import dask
        from dask.distributed import Client, LocalCluster
    except ImportError:
        from ..extras import MissingExtraError
        raise MissingExtraError("campaigns", "dask[distributed]", "campaign") from None
    if scheduler:
        try:
            client = Client(scheduler, timeout=scheduler_timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as e:
            raise ValueError(f"cannot reach the Dask scheduler at '{scheduler}' "
                             f"({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
        return client, None, len(client.scheduler_info().get("workers", {}))
    k = max(1, min(workers or _default_workers(), n_flights))
    # worker-saturation 1.0: once the scheduler queues the flights (a campaign of more than
    # two flights per worker, see _fly_all), a worker holds only the flight it flies, so its
    # death charges that flight alone; with the default 1.1 a neighbour would be charged too
    with dask.config.set({"distributed.scheduler.allowed-failures": allowed_failures,
                          "distributed.scheduler.worker-saturation": 1.0}):
        cluster = LocalCluster(n_workers=k, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR if quiet else logging.WARNING)
    try:
        client = Client(cluster, set_as_default=False)
    except BaseException:
        cluster.close()
        raise
    return client, cluster, k


def run_campaign(scenario, runs, controllers=("proposed",), workers=None, scheduler=None, out="campaign",
                 progress=None, *, log=None, t_final=None, mpc_overrides=None, flight=None,
                 allowed_failures=3, scheduler_timeout=5.0, quiet=False, plots=True, vehicle=None):
    """Fly ``runs`` flights (seeds 0 ... runs-1) of each controller on ``scenario``.

    Parameters
    ----------
    scenario : str or Scenario
    runs : int >= 1
    controllers : sequence of str (``CONTROLLER_NAMES``)
    workers : int >= 1, optional
        Processes of the local Dask cluster (default: this machine's cores, at most one per
        flight to fly). Exclusive with ``scheduler``.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://HOST:PORT``); its workers need quadmpc.
    out : path
        Folder of the store (``campaign.sqlite``) and the plots; created if needed.
    progress : callable ``(done, total, failed)``, optional (e.g. :class:`ProgressBar`)
    log : callable ``(text)``, optional, one-line notes
    t_final : float, optional
        Shorter flights (tests); part of the store's configuration.
    mpc_overrides : dict, optional
        MPCSettings fields added to the scenario's; part of the store's configuration.
    flight : callable, optional
        Replaces :func:`fly` (same signature and row); for fault-injection tests.
    allowed_failures : int
        A flight whose worker dies is run again, up to this many worker deaths
        (``distributed.scheduler.allowed-failures`` of the local cluster; a remote
        scheduler keeps its own setting).
    scheduler_timeout : float, s
    quiet : bool, silence the cluster's warnings
    plots : bool
    vehicle : Vehicle, optional
        The nominal vehicle (default: the paper's Table 1); part of the store's configuration.

    Returns
    -------
    CampaignResult

    Raises
    ------
    ValueError
        Unknown scenario or controller, bad counts, an unwritable ``out``, a store holding
        a different campaign, an unreachable scheduler.
    """
    from ..control.registry import CONTROLLER_NAMES
    wall0 = time.perf_counter()
    sc = as_scenario(scenario)
    runs = _check_count("runs", runs)
    if isinstance(controllers, str):
        controllers = (controllers,)
    controllers = tuple(dict.fromkeys(controllers))
    if not controllers:
        raise ValueError("no controller given")
    for c in controllers:
        if c not in CONTROLLER_NAMES:
            raise ValueError(f"unknown controller '{c}' (known: {', '.join(CONTROLLER_NAMES)})")
    if workers is not None:
        workers = _check_count("workers", workers)
    if isinstance(allowed_failures, bool) or not isinstance(allowed_failures, (int, np.integer)) \
            or allowed_failures < 0:
        raise ValueError(f"allowed_failures: must be an integer >= 0, got {allowed_failures!r}")
    if workers is not None and scheduler:
        raise ValueError("give either workers or a scheduler address, not both")
    if scheduler is not None and not str(scheduler).strip():
        raise ValueError("scheduler: empty address")
    if t_final is not None:
        if not (isinstance(t_final, (int, float)) and math.isfinite(t_final) and t_final > 0):
            raise ValueError(f"t_final: must be a positive number of seconds, got {t_final!r}")
        sc = replace(sc, t_final=float(t_final))
    if mpc_overrides:
        from ..control.mpc import MPCSettings
        replace(MPCSettings(), **{**sc.mpc_overrides, **mpc_overrides})  # unknown or bad fields raise here
        sc = replace(sc, mpc_overrides={**sc.mpc_overrides, **mpc_overrides})
    flight = flight or fly
    if vehicle is not None:
        flight = functools.partial(flight, vehicle=vehicle)
    say = log or (lambda text: None)
    labels = window_labels(sc)

    with CampaignStore(out, campaign_config(sc, vehicle=vehicle)) as store:
        missing = store.missing(sc.name, controllers, runs)
        total = runs * len(controllers)
        result = CampaignResult(sc.name, runs, controllers, store.path, labels, {},
                                units="rad^2" if sc.attitude_only else "m^2")
        if len(missing) < total:
            say(f"{total - len(missing)} of {total} flights already in {store.path}; {len(missing)} to fly")
        if missing:
            client, cluster, n = _connect(workers, scheduler, len(missing), allowed_failures,
                                          scheduler_timeout, quiet)
            result.workers = n
            if n == 0:
                say(f"the scheduler at {scheduler} has no worker yet; the flights wait for one")
            say(f"flying {len(missing)} flights of {sc.name} on {n} worker(s)"
                + (f" at {scheduler}" if scheduler else ""))
            try:
                _fly_all(client, flight, sc, missing, store, progress, result)
            finally:
                _shutdown(client, cluster)
        rows = store.rows(sc.name, controllers, runs)
    result.summary = summarize(rows, labels, controllers)
    for c, s, why in result.lost:
        say(f"flight {c} seed {s} could not be run: {why}")
    if plots and rows:
        result.plots = _save_plots(rows, labels, controllers, Path(out), sc.name, result.units)
    result.wall_s = time.perf_counter() - wall0
    return result


def _save_plots(rows, labels, controllers, out, title, units):
    """The campaign's two figures (:mod:`.plots`) as PNGs in ``out``: name -> path."""
    from .plots import mse_distribution_figure, success_vs_force_figure
    paths = {"mse_distribution": out / "mse_distribution.png", "success_vs_force": out / "success_vs_force.png"}
    mse_distribution_figure(rows, labels, controllers, title, units).savefig(paths["mse_distribution"], dpi=110)
    success_vs_force_figure(rows, controllers, title).savefig(paths["success_vs_force"], dpi=110)
    return paths


def _fly_all(client, flight, sc, missing, store, progress, result):
    from dask.distributed import as_completed
    tag = uuid.uuid4().hex[:8]
    total = len(missing)
    if progress:
        progress(0, total, 0)
    t0 = time.perf_counter()
    # one map, one graph: the scheduler sees the whole group at once and queues it (a worker
    # then holds only the flight it flies); seed-major, so an interrupted campaign has whole seeds
    ctrls, seeds = [c for c, _ in missing], [s for _, s in missing]
    futs = client.map(flight, [sc] * total, ctrls, seeds, pure=False,
                      key=[f"quadmpc-fly-{sc.name}-{c}-{s}-{tag}" for c, s in missing])
    futures = dict(zip(futs, missing))
    done = failed = 0
    try:
        for fut in as_completed(list(futures), loop=client.loop):
            c, s = futures.pop(fut)
            try:
                row = fut.result()
            except Exception as e:  # KilledWorker after allowed_failures, or a flight function that raised
                first = str(e).splitlines()[0] if str(e) else ""
                result.lost.append((c, s, f"{type(e).__name__}: {first}" if first else type(e).__name__))
            else:
                if (row.get("controller"), row.get("seed"), row.get("scenario")) != (c, s, sc.name):
                    raise RuntimeError(f"flight {c} seed {s} returned the row of "
                                       f"{row.get('controller')} seed {row.get('seed')}")
                store.insert(row)
                result.computed += 1
                failed += 0 if row["success"] else 1
            fut.release()
            done += 1
            result.compute_s = time.perf_counter() - t0
            if progress:
                progress(done, total, failed)
    finally:  # Ctrl-C or an error: a shared cluster must not go on flying for nobody
        if futures:
            client.cancel(list(futures))


def _shutdown(client, cluster):
    client.close()
    if cluster is not None:
        cluster.close()



_PERCENTILES = (50, 90, 99)


def _status_kind(status):
    """"diverged at t=3.2 s: speed ..." -> "diverged"; "error: ValueError: ..." -> "error"."""
    if status == "ok":
        return "ok"
    for sep in (" at t=", ":"):
        if sep in status:
            return status.split(sep)[0]
    return status


def summarize(rows, labels, controllers):
    """Per controller: flights, success rate and the 50/90/99th MSE percentiles.

    Percentiles are over the successful flights only (a diverged flight's MSE covers the
    part it flew); ``None`` where there is none.
    """
    out = {}
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        ok = [r for r in rs if r["success"]]
        kinds = {}
        for r in rs:
            if not r["success"]:
                k = _status_kind(r["status"])
                kinds[k] = kinds.get(k, 0) + 1
        mse = {}
        for lab in labels:
            vals = np.array([[np.nan if r[mse_column(lab, a)] is None else r[mse_column(lab, a)] for a in AXES]
                             for r in ok], dtype=float).reshape(-1, 3)
            entry = {}
            for q in _PERCENTILES:
                if len(vals) and np.any(np.isfinite(vals)):
                    with np.errstate(all="ignore"):
                        p = np.nanpercentile(vals, q, axis=0)
                    entry[f"p{q}"] = [finite_or_none(v) for v in p]
                else:
                    entry[f"p{q}"] = None
            mse[lab] = entry
        fails = [r["mpc_failures"] or 0 for r in rs]
        out[c] = {"flights": len(rs), "ok": len(ok),
                  "success_rate": (len(ok) / len(rs)) if rs else None,
                  "failures": kinds, "mse": mse,
                  "mpc_failures_total": int(sum(fails)),
                  "flights_with_mpc_failures": int(sum(1 for f in fails if f > 0))}
    return out



def _vec(v):
    return "-" if v is None else "[" + ", ".join("-" if x is None else f"{x:.3g}" for x in v) + "]"


def format_summary(result):
    """The campaign's summary as text (what ``quadmpc campaign`` prints)."""
    lines = [f"{result.scenario}: {result.runs} flights per controller (seeds 0-{result.runs - 1}), "
             f"store {result.store}"]
    for c, s in result.summary.items():
        rate = "-" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f} %"
        why = ", ".join(f"{n} {k}" for k, n in sorted(s["failures"].items()))
        lines.append(f"{c}: {s['flights']} flights, success {rate}" + (f" (not ok: {why})" if why else "")
                     + f", MPC fallbacks {s['mpc_failures_total']} in {s['flights_with_mpc_failures']} flights")
        lines.append(f"  {'MSE (' + result.units + ')':<10} {'p50 [x, y, z]':>30} {'p90':>30} {'p99':>30}")
        for lab, m in s["mse"].items():
            lines.append(f"  {lab:<10} {_vec(m['p50']):>30} {_vec(m['p90']):>30} {_vec(m['p99']):>30}")
    tp = result.throughput_flights_per_min
    if tp is not None:
        lines.append(f"throughput: {tp:.1f} flights/min on {result.workers} worker(s) "
                     f"({result.computed} flights in {format_duration(result.compute_s)})")
    else:
        lines.append("nothing to fly: every flight was already in the store")
    if result.lost:
        lines.append(f"{len(result.lost)} flights could not be run; run the same command again to retry them")
    for p in result.plots.values():
        lines.append(f"plot: {p}")
    return "\n".join(lines)
