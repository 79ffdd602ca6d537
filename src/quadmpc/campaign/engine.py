"""The campaign engine: fly every (controller, seed) of a campaign on a Dask cluster.

:func:`fly` flies one seed's perturbed world (``draws``) and returns one plain row;
:func:`run_campaign` sends the flights to a Dask cluster (a local cluster of processes, or
a running one given by its address) and writes every row into the store (``store``) as
soon as it arrives. It streams: the flights still to fly are drawn from the store in
chunks, grouped into batches of a few tenths of a second and sent in a bounded window of
:data:`WINDOW_PER_WORKER` batches per worker, so the client's memory does not grow with the
number of flights (docs/design/campaigns.md "Campaigns that stream"). ``dask`` is imported only when a
campaign has flights to fly. :func:`summarize_store` and :func:`format_summary` give the
50/90/99th MSE percentiles per controller, computed in the store. The flight functions run
in Dask worker processes: everything they need is importable at module level.
"""
from __future__ import annotations

import functools
import math
import os
import socket
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .draws import AXES, as_scenario, draw_flight, flight_wind, wind_row
from .progress import format_duration
from .scheduler import lost as scheduler_lost, lost_connection_unlogged
from .store import CampaignStore, campaign_config, finite_or_none, mse_column, result_fields, row_columns, window_labels

__all__ = ["fly", "fly_batch", "null_flight", "run_campaign", "CampaignResult", "summarize", "summarize_store", "format_summary",
           "WINDOW_PER_WORKER", "MIN_WINDOW", "TASK_SECONDS"]


def fly(scenario, controller, seed, vehicle=None, faults=(), envelope=10.0, wind=None, wind_draw=None):
    """Fly campaign flight ``seed`` of ``controller`` on ``scenario`` and return its row.

    Parameters
    ----------
    scenario : str or Scenario
    controller : str, a name of ``CONTROLLER_NAMES``
    seed : int >= 0
    vehicle : Vehicle, optional
        The nominal vehicle (default: the paper's Table 1); the flight's true vehicle is
        its draw around it (:meth:`FlightDraw.vehicle`), the controller keeps the nominal one.
    faults : sequence of str or Fault
        Injected faults (:mod:`quadmpc.faults`), the same in every flight.
    envelope : float or None, m
        The tube around the reference (:class:`~quadmpc.sim.SimConfig`).
    wind : str, optional
        A ``--wind`` text (:func:`quadmpc.wind.wind_from_spec`), its Dryden seeded by ``seed``.
    wind_draw : WindDraw, optional
        A mean wind drawn for this seed (:class:`~.draws.WindDraw`), added to ``wind``. With
        either, the row has the wind columns (:data:`~.draws.WIND_COLUMNS`).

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
        windy = bool(wind) or wind_draw is not None
        row = dict.fromkeys(name for name, _ in row_columns(window_labels(sc), wind=windy))
        row.update(scenario=sc.name, controller=str(controller), seed=int(seed), status="error: not flown",
                   success=0)
        draw = draw_flight(sc, seed)
        row.update(draw.as_row())
        air = flight_wind(int(seed), wind, wind_draw) if windy else None
        if windy:
            row.update(wind_row(air, sc.t_final))
        cfg = SimConfig(t_final=sc.t_final, envelope=envelope)
        nominal = PAPER if vehicle is None else vehicle
        flown = draw.apply(sc)
        r = run_scenario(flown, _worker_controller(flown, str(controller), nominal), seed=int(seed),
                         vehicle=draw.vehicle(nominal), controller_vehicle=nominal, config=cfg, faults=faults,
                         **({"wind": air} if windy else {}))
        row.update(result_fields(r, cfg.dt_attitude))
    except Exception as e:  # a flight never takes the campaign down: its row says what happened
        _CONTROLLERS.clear()    # nor leaves a controller behind in a state no flight has tested
        if row is None:
            row = {"scenario": str(getattr(scenario, "name", scenario)), "controller": str(controller),
                   "seed": int(seed)}
        row.update(status=f"error: {type(e).__name__}: {e}", success=0)
    row.update(wall_s=time.perf_counter() - wall0, finished_at=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


_CONTROLLERS = OrderedDict()
"""This process's controllers, by (name, nominal vehicle, scenario's controller settings): the
last :data:`CONTROLLERS_KEPT` used. simulate resets a controller before it flies, and a reset
controller flies as a fresh one (tests/test_contract.py), so a worker builds each once (its
construction, the MPC's prediction matrices among it, was about 8 % of a campaign flight)."""
CONTROLLERS_KEPT = 8


def _worker_controller(sc, name, vehicle):
    from ..scenarios import scenario_controller
    key = (name, vehicle, sc.attitude_only, repr(sorted(sc.mpc_overrides.items())))
    ctrl = _CONTROLLERS.pop(key, None)
    if ctrl is None:
        ctrl = scenario_controller(sc, name, vehicle)
    _CONTROLLERS[key] = ctrl
    while len(_CONTROLLERS) > CONTROLLERS_KEPT:
        _CONTROLLERS.popitem(last=False)
    return ctrl


def null_flight(scenario, controller, seed, faults=(), envelope=10.0, wind=None, wind_draw=None):
    """A flight that flies nothing: :func:`fly`'s row of the seed's draw with status "ok", zero
    errors and no MSE, in microseconds. ``quadmpc bench`` measures the engine's own rate with it
    (what the Dask cluster and the store cost per flight), and tests use it for campaigns of
    many flights."""
    sc = as_scenario(scenario)
    windy = bool(wind) or wind_draw is not None
    row = dict.fromkeys(name for name, _ in row_columns(window_labels(sc), wind=windy))
    row.update(draw_flight(sc, seed).as_row())
    if windy:
        row.update(wind_row(flight_wind(int(seed), wind, wind_draw), sc.t_final))
    row.update(scenario=sc.name, controller=str(controller), seed=int(seed), status="ok", success=1, t_end=0.0,
               saturation_s=0.0, mpc_failures=0, wall_s=0.0, finished_at=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def fly_batch(flight, scenario, pairs, options):
    """``[flight(scenario, c, s, **options) for c, s in pairs]``: one Dask task of a campaign."""
    return [flight(scenario, c, s, **options) for c, s in pairs]


WINDOW_PER_WORKER = 4
"""Batches in flight per worker (at least :data:`MIN_WINDOW` in all): enough that a worker
never waits for the client, few enough that the client holds a bounded number of futures."""
MIN_WINDOW = 8
TASK_SECONDS = 0.5
"""Target duration of one batch (s): the flights of a batch are sent as one Dask task, so the
scheduler's and the store's cost per task (about 5 ms of client CPU and one commit) is
shared by the flights of a batch."""
MAX_BATCH = 64
LOST_KEPT = 1000
"""At most this many lost flights are listed (all are counted)."""
PLOT_SEEDS = 10000
"""The plots show the first this many seeds of each controller (a bounded sample)."""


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
    warmup_s : float, s, the workers' warm-up before it (imports, compiled code loaded from disk)
    duplicates : int, rows this call received for flights already in the store (0: each flown once)
    wall_s : float, s, the whole call (cluster start and plots included)
    workers : int or None, workers of the cluster (None if nothing had to be flown)
    lost : list of (controller, seed, reason), flights the cluster could not run (not stored;
        the first :data:`LOST_KEPT`), ``n_lost`` how many
    plots : dict name -> Path
    units : str, of the MSE: "m^2" (position), "rad^2" (attitude scenarios)
    warnings : list of str, e.g. that the vehicle cannot fly the reference somewhere
    faults : tuple of str, the injected faults; envelope : float or None, m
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
    warmup_s: float = 0.0
    n_lost: int = 0
    duplicates: int = 0
    warnings: list = field(default_factory=list)
    faults: tuple = ()
    envelope: float | None = 10.0
    wind: str | None = None
    wind_draw: dict | None = None
    aero: bool = True

    @property
    def throughput_flights_per_min(self):
        """Flights flown by this call per minute of compute, or None."""
        return 60.0 * self.computed / self.compute_s if self.computed and self.compute_s > 0 else None

    def to_json(self):
        """The result as JSON values (``quadmpc campaign --json``): null where there is no
        number, with the reason in ``null_reasons`` (field name -> why)."""
        controllers = {}
        for c, s in self.summary.items():
            s = dict(s)
            if _has_null_mse(s):
                s["null_reasons"] = {"mse": NO_MSE_REASON}
            controllers[c] = s
        out = {"scenario": self.scenario, "runs": self.runs,
               "controllers": controllers,
               "throughput_flights_per_min": self.throughput_flights_per_min,
               "workers": self.workers, "computed": self.computed, "mse_units": self.units,
               "compute_s": self.compute_s, "warmup_s": self.warmup_s, "wall_s": self.wall_s,
               "faults": list(self.faults), "envelope": self.envelope, "wind": self.wind,
               "wind_draw": self.wind_draw, "aero": self.aero, "warnings": list(self.warnings),
               "n_lost": self.n_lost,
               "lost": [{"controller": c, "seed": s, "reason": why} for c, s, why in self.lost],
               "store": str(self.store), "plots": {k: str(v) for k, v in self.plots.items()}}
        if self.throughput_flights_per_min is None:
            out["null_reasons"] = {"throughput_flights_per_min": NOTHING_FLOWN}
        return out


NO_MSE_REASON = ("no successful flight flew two samples or more of this window "
                 "(the percentiles are over the successful flights)")
"""Why a campaign's MSE percentile is None (``-`` in the summary, ``null`` in JSON)."""
NOTHING_FLOWN = "nothing to fly: every flight was already in the store"


def _has_null_mse(summary):
    """Whether a controller's summary has an MSE percentile (or an axis of one) without a value."""
    return any(p is None or any(v is None for v in p) for m in summary["mse"].values() for p in m.values())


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
        from .scheduler import open_client
        client = open_client(scheduler, scheduler_timeout)     # SchedulerError: the reason in words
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
                 allowed_failures=3, scheduler_timeout=5.0, quiet=False, plots=True, vehicle=None, faults=(),
                 envelope=10.0, warn=None, batch=None, window=None, wind=None, wind_draw=None, aero=True):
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
        Address of a running Dask scheduler (``tcp://HOST:PORT``, ``tls://HOST:PORT``); its
        workers need quadmpc. The address picks the scheduler and the protocol only: the
        certificates of a ``tls://`` scheduler come from Dask's configuration
        (``distributed.comm.tls.*``, ``scheduler``).
    out : path
        Folder of the store (``campaign.sqlite``) and the plots; created if needed.
    progress : callable ``(done, total, failed)``, optional (e.g. :class:`ProgressBar`)
    log : callable ``(text)``, optional, one-line notes
    t_final : float, optional
        Shorter flights (tests); part of the store's configuration.
    mpc_overrides : dict, optional
        MPCSettings fields added to the scenario's; part of the store's configuration.
    flight : callable, optional
        Replaces :func:`fly` (same signature, ``faults`` and ``envelope`` as keywords, same
        row); for tests that make the engine fail.
    allowed_failures : int
        A flight whose worker dies is run again, up to this many worker deaths
        (``distributed.scheduler.allowed-failures`` of the local cluster; a remote
        scheduler keeps its own setting).
    scheduler_timeout : float, s, to connect to ``scheduler`` (a refused connection is retried until then)
    quiet : bool, silence the cluster's warnings
    plots : bool
    vehicle : Vehicle, optional
        The nominal vehicle (default: the paper's Table 1); part of the store's configuration.
    faults : sequence of str or Fault
        Injected in every flight (``UNIT:TYPE[=VALUE]@START[-END]``, :mod:`quadmpc.faults`);
        part of the store's configuration.
    envelope : float or None, m
        The tube around the reference a flight must stay in; part of the store's configuration.
    warn : callable ``(text)``, optional
        Receives warnings (the reference the nominal vehicle cannot fly); default ``log``.
    batch : int, optional
        Flights per Dask task; default: adaptive, about :data:`TASK_SECONDS` per task.
    window : int, optional
        Tasks in flight; default :data:`WINDOW_PER_WORKER` per worker, at least :data:`MIN_WINDOW`.

    Returns
    -------
    CampaignResult

    Raises
    ------
    ValueError
        Unknown scenario or controller, bad counts, an unwritable ``out``, a store holding
        a different campaign.
    SchedulerError
        (a ValueError) The scheduler cannot be reached, refuses the connection, or goes away
        mid-campaign (the flights flown before are stored; the same call resumes).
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
    from ..faults import parse_faults
    faults = parse_faults(faults, sc.t_final)
    if envelope is not None and (isinstance(envelope, bool) or not isinstance(envelope, (int, float))
                                 or not envelope > 0):
        raise ValueError(f"envelope: must be a positive distance in metres (or None), got {envelope!r}")
    for name, value in (("batch", batch), ("window", window)):
        if value is not None:
            _check_count(name, value)
    from dataclasses import asdict
    from ..vehicle import AERO_FIELDS
    if wind is not None:
        from ..wind import wind_from_spec
        wind = str(wind)
        wind_from_spec(wind)                      # a bad text raises here, before any flight
    if wind_draw is not None:
        from .draws import WindDraw
        if not isinstance(wind_draw, WindDraw):
            raise ValueError(f"wind_draw: expected a WindDraw, got {wind_draw!r}")
    if not aero:
        from ..vehicle import PAPER
        base = PAPER if vehicle is None else vehicle
        if base.has_aero:
            vehicle = base.with_(**{f: 0.0 for f in AERO_FIELDS})
    flight = flight or fly
    if vehicle is not None:
        flight = functools.partial(flight, vehicle=vehicle)
    say = log or (lambda text: None)
    warn = warn or say
    labels = window_labels(sc)
    options = {"faults": tuple(str(f) for f in faults), "envelope": envelope}
    if wind or wind_draw is not None:   # only then: flight functions without wind keep working
        options.update(wind=wind, wind_draw=wind_draw)

    with CampaignStore(out, campaign_config(sc, vehicle=vehicle, faults=faults, envelope=envelope, wind=wind,
                                            wind_draw=wind_draw)) as store:
        total = runs * len(controllers)
        n_missing = total - store.count_flown(sc.name, controllers, runs)
        result = CampaignResult(sc.name, runs, controllers, store.path, labels, {},
                                units="rad^2" if sc.attitude_only else "m^2", faults=options["faults"],
                                envelope=envelope, wind=wind,
                                wind_draw=None if wind_draw is None else asdict(wind_draw),
                                aero=bool(aero))
        if not sc.attitude_only:
            from ..references import reference_warning
            from ..vehicle import PAPER
            line = reference_warning(sc.make_reference(), PAPER if vehicle is None else vehicle, sc.t_final)
            if line:
                result.warnings.append(line)
                warn(line)
        from ..vehicle import PAPER
        nominal_air = (PAPER if vehicle is None else vehicle).has_aero
        if (wind or wind_draw is not None) and not nominal_air:
            line = (f"the wind has no effect on vehicle '{(PAPER if vehicle is None else vehicle).name}': "
                    + ("its aerodynamics are off" if not aero else "it has no aerodynamic coefficients"))
            result.warnings.append(line)
            warn(line)
        if n_missing < total:
            say(f"{total - n_missing} of {total} flights already in {store.path}; {n_missing} to fly")
        if n_missing:
            client, cluster, n = _connect(workers, scheduler, n_missing, allowed_failures,
                                          scheduler_timeout, quiet)
            result.workers = n
            if n == 0:
                say(f"the scheduler at {scheduler} has no worker yet; the flights wait for one")
            say(f"flying {n_missing} flights of {sc.name} on {n} worker(s)"
                + (f" at {scheduler}" if scheduler else "")
                + (f" with faults {', '.join(options['faults'])}" if faults else ""))
            gone = None
            with lost_connection_unlogged():    # a lost scheduler is said once, below
                try:
                    _warm_up(client, sc, controllers, result)
                    _fly_all(client, flight, sc, store.pending(sc.name, controllers, runs), n_missing, store,
                             progress, result, options, batch, window)
                except Exception as e:
                    if not _scheduler_gone(client, e):
                        raise
                    gone = e
                finally:
                    _shutdown(client, cluster)
            if gone is not None:   # what was flown is stored; the same call resumes from there
                raise scheduler_lost(scheduler or cluster.scheduler_address, "the connection to it closed",
                                     store.count_flown(sc.name, controllers, runs)) from None
        result.summary = summarize_store(store, sc.name, labels, controllers, runs)
        sample = store.sample_rows(sc.name, controllers, runs, PLOT_SEEDS) if plots else []
    for c, s, why in result.lost:
        say(f"flight {c} seed {s} could not be run: {why}")
    if plots and sample:
        title = sc.name if runs <= PLOT_SEEDS else f"{sc.name} (first {PLOT_SEEDS} seeds)"
        result.plots = _save_plots(sample, labels, controllers, Path(out), title, result.units)
    result.wall_s = time.perf_counter() - wall0
    return result


def _save_plots(rows, labels, controllers, out, title, units):
    """The campaign's two figures (``plots``) as PNGs in ``out``: name -> path."""
    from .plots import mse_distribution_figure, success_vs_force_figure
    paths = {"mse_distribution": out / "mse_distribution.png", "success_vs_force": out / "success_vs_force.png"}
    mse_distribution_figure(rows, labels, controllers, title, units).savefig(paths["mse_distribution"], dpi=110)
    success_vs_force_figure(rows, controllers, title).savefig(paths["success_vs_force"], dpi=110)
    return paths


def _warm_up(client, sc, controllers, result):
    """Each worker imports quadmpc and flies a 0.05 s flight of each controller once, so the
    compiled code is loaded before the clock of the throughput starts (``result.warmup_s``)."""
    t0 = time.perf_counter()
    try:
        client.run(_warm_worker, sc, tuple(controllers))
    except Exception:  # noqa: BLE001 - a worker that cannot warm up fails its flights, which say why
        pass
    result.warmup_s = time.perf_counter() - t0


def _warm_worker(sc, controllers):
    from ..sim import SimConfig
    from ..scenarios import run_scenario
    for c in controllers:
        try:
            run_scenario(sc, c, config=SimConfig(t_final=min(0.05, sc.t_final)))
        except Exception:  # noqa: BLE001 - the real flight reports it
            pass


class _Batcher:
    """Groups the pending flights into batches: single flights first (to measure them and to
    retry the flights of a batch that killed its workers), then batches sized so that one
    takes about TASK_SECONDS, from the flights' measured wall times."""

    def __init__(self, pending, fixed):
        self.pending, self.fixed = pending, fixed
        self.retry = []
        self.flight_s, self.n_measured = 0.0, 0
        self.exhausted = False

    def size(self):
        if self.fixed:
            return self.fixed
        if self.n_measured < 4:
            return 1
        return max(1, min(MAX_BATCH, int(TASK_SECONDS / max(self.flight_s, 1e-4))))

    def measured(self, rows):
        for r in rows:
            w = r.get("wall_s")
            if w is not None and math.isfinite(w):
                self.n_measured += 1
                self.flight_s += (w - self.flight_s) / min(self.n_measured, 50)   # a running mean

    def next(self):
        """The next batch (a list of (controller, seed)), or None when nothing is left."""
        if self.retry:
            return [self.retry.pop()]
        out = []
        if not self.exhausted:
            n = self.size()
            for pair in self.pending:
                out.append(pair)
                if len(out) == n:
                    break
            else:
                self.exhausted = True
        return out or None


def _fly_all(client, flight, sc, pending, total, store, progress, result, options, batch=None, window=None):
    """Fly the pending pairs in a bounded window of batches; store each batch's rows as they
    arrive (one transaction). A batch whose worker died ``allowed_failures`` + 1 times is split
    and its flights retried one by one, so only a flight that kills its workers by itself is lost."""
    from dask.distributed import as_completed
    tag = uuid.uuid4().hex[:8]
    if progress:
        progress(0, total, 0)
    t0 = time.perf_counter()
    batcher = _Batcher(pending, batch)
    inflight = {}
    ac = as_completed(loop=client.loop)
    counter = [0]

    def width():
        if window:
            return window
        n = len(client.scheduler_info().get("workers", {})) or 1
        return max(MIN_WINDOW, WINDOW_PER_WORKER * n)

    def refill():
        # the batches to send go in one client.map: the scheduler sees them as one group of more
        # than two tasks per thread and queues them (a worker then holds only the batch it flies,
        # so its death charges that batch alone), from the first window on
        w, new = width(), []
        while len(inflight) + len(new) < w:
            pairs = batcher.next()
            if pairs is None:
                break
            new.append(pairs)
        if not new:
            return
        keys = []
        for pairs in new:
            counter[0] += 1
            c0, s0 = pairs[0]
            keys.append(f"quadmpc-fly-{sc.name}-{c0}-{s0}" + (f"+{len(pairs) - 1}" if len(pairs) > 1 else "")
                        + f"-{tag}-{counter[0]}")
        futs = client.map(fly_batch, [flight] * len(new), [sc] * len(new), new, [options] * len(new), pure=False,
                          key=keys)
        for fut, pairs in zip(futs, new):
            inflight[fut] = pairs
            ac.add(fut)

    done = failed = 0
    try:
        refill()
        for fut in ac:
            pairs = inflight.pop(fut)
            try:
                rows = fut.result()
            except Exception as e:  # KilledWorker after allowed_failures, or a flight function that raised
                if _scheduler_gone(client, e):
                    inflight.clear()   # cancelled by the client itself; a scheduler that is gone cancels nothing
                    raise
                if len(pairs) > 1:     # retry each flight on its own: only the culprit is lost
                    batcher.retry.extend(reversed(pairs))
                else:
                    first = str(e).splitlines()[0] if str(e) else ""
                    result.n_lost += 1
                    if len(result.lost) < LOST_KEPT:
                        c, s = pairs[0]
                        result.lost.append((c, s, f"{type(e).__name__}: {first}" if first else type(e).__name__))
                    done += 1
            else:
                for (c, s), row in zip(pairs, rows):
                    if (row.get("controller"), row.get("seed"), row.get("scenario")) != (c, s, sc.name):
                        raise RuntimeError(f"flight {c} seed {s} returned the row of "
                                           f"{row.get('controller')} seed {row.get('seed')}")
                if len(rows) != len(pairs):
                    raise RuntimeError(f"a batch of {len(pairs)} flights returned {len(rows)} rows")
                result.duplicates += len(rows) - store.insert_many(rows)
                batcher.measured(rows)
                result.computed += len(rows)
                failed += sum(0 if r["success"] else 1 for r in rows)
                done += len(rows)
            fut.release()
            result.compute_s = time.perf_counter() - t0
            if progress:
                progress(done, total, failed)
            refill()
    finally:  # Ctrl-C or an error: a shared cluster must not go on flying for nobody
        if inflight and client.status == "running":
            client.cancel(list(inflight))


def _scheduler_gone(client, e):
    """Whether ``e`` comes of the client having lost its scheduler: the client cancels every
    future with the reason "scheduler-connection-lost" and leaves the "running" status."""
    return client.status != "running" or getattr(e, "reason", None) == "scheduler-connection-lost"


def _shutdown(client, cluster):
    client.close()
    if cluster is not None:
        cluster.close()



_PERCENTILES = (50, 90, 99)


def _status_kind(status):
    """"diverged at t=3.2 s: speed ..." -> "diverged"; "error: ValueError: ..." -> "error"
    (:func:`quadmpc.interfaces.status_kind`)."""
    from ..interfaces import status_kind
    return status_kind(status)


def summarize(rows, labels, controllers):
    """Per controller: flights, success rate and the 50/90/99th MSE percentiles, from rows
    in memory (:func:`summarize_store` computes the same in the store).

    Success: status "ok" (flown to the end, inside the envelope, without a stop); failures
    are counted by :func:`~quadmpc.interfaces.status_kind`. Percentiles are over the
    successful flights only (a flight that stopped has an MSE of the part it flew); ``None``
    where there is none.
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


def summarize_store(store, scenario, labels, controllers, runs):
    """:func:`summarize` of the seeds < ``runs`` of each controller, computed in the store
    (:meth:`CampaignStore.tally`, :meth:`CampaignStore.quantiles`: SQL aggregates and exact
    percentiles by selection), so its memory does not depend on the number of flights."""
    out = {}
    for c in controllers:
        n, ok, kinds, fb, n_fb = store.tally(scenario, c, runs)
        mse = {}
        for lab in labels:
            per_axis = [store.quantiles(scenario, c, runs, mse_column(lab, a), _PERCENTILES) for a in AXES]
            entry = {}
            for i, q in enumerate(_PERCENTILES):
                vals = [per_axis[j][i] for j in range(len(AXES))]
                entry[f"p{q}"] = None if all(v is None for v in vals) else [
                    None if v is None else finite_or_none(v) for v in vals]
            mse[lab] = entry
        out[c] = {"flights": n, "ok": ok, "success_rate": (ok / n) if n else None, "failures": kinds, "mse": mse,
                  "mpc_failures_total": fb, "flights_with_mpc_failures": n_fb}
    return out


def _vec(v):
    return "-" if v is None else "[" + ", ".join("-" if x is None else f"{x:.3g}" for x in v) + "]"


def format_summary(result):
    """The campaign's summary as text (what ``quadmpc campaign`` prints)."""
    lines = [f"{result.scenario}: {result.runs} flights per controller (seeds 0-{result.runs - 1}), "
             f"store {result.store}"]
    if result.faults:
        lines.append(f"faults: {', '.join(result.faults)}")
    if result.wind or result.wind_draw:
        d = result.wind_draw
        drawn = (f"mean {d['speed'][0]:g}-{d['speed'][1]:g} m/s towards {d['direction'][0]:g}-{d['direction'][1]:g} deg"
                 + (" with Dryden turbulence" if d["turbulence"] else "")) if d else None
        lines.append("wind: " + " + ".join(x for x in (result.wind, drawn) if x))
    if not result.aero:
        lines.append("aerodynamics: off")
    lines.extend(result.warnings)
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
                     f"({result.computed} flights in {format_duration(result.compute_s)}, after a warm-up of "
                     f"{result.warmup_s:.1f} s)")
    else:
        lines.append(NOTHING_FLOWN)
    if any(_has_null_mse(s) for s in result.summary.values()):
        lines.append(f"- : {NO_MSE_REASON}")
    if result.n_lost:
        lines.append(f"{result.n_lost} flights could not be run; run the same command again to retry them")
    for p in result.plots.values():
        lines.append(f"plot: {p}")
    return "\n".join(lines)
