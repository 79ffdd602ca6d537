"""The campaign engine: fly every (controller, seed) of a campaign on a Dask cluster.

:func:`run_campaign` checks the campaign, opens its store (``store``), sends the flights still
to fly (:func:`~.flight.fly`, one row each) to a Dask cluster (``cluster``: a local cluster of
processes, or a running one given by its address) in a bounded stream of batches
(``batching``), writes every row into the store as soon as it arrives, and summarises the
campaign in the store (``summary``).
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .batching import fly_all
from .cluster import connect, scheduler_gone, shutdown, warm_up
from .draws import as_scenario
from .flight import fly
from .scheduler import lost as scheduler_lost, lost_connection_unlogged
from .store import CampaignStore, campaign_config, window_labels
from .summary import NO_MSE_REASON, NOTHING_FLOWN, has_null_mse, summarize

__all__ = ["run_campaign", "CampaignResult", "PLOT_SEEDS"]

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
        the first ``batching.LOST_KEPT``), ``n_lost`` how many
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
            if has_null_mse(s):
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


def _check_count(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: must be an integer >= 1, got {value!r}")
    return int(value)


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
        Replaces :func:`~quadmpc.campaign.fly` (same signature, ``faults`` and ``envelope`` as keywords, same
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
        Flights per Dask task; default: adaptive, about ``batching.TASK_SECONDS`` per task.
    window : int, optional
        Tasks in flight; default ``batching.WINDOW_PER_WORKER`` per worker, at least
        ``batching.MIN_WINDOW``.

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
            client, cluster, n = connect(workers, scheduler, n_missing, allowed_failures,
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
                    warm_up(client, sc, controllers, result)
                    fly_all(client, flight, sc, store.pending(sc.name, controllers, runs), n_missing, store,
                             progress, result, options, batch=batch, window=window)
                except Exception as e:
                    if not scheduler_gone(client, e):
                        raise
                    gone = e
                finally:
                    shutdown(client, cluster)
            if gone is not None:   # what was flown is stored; the same call resumes from there
                raise scheduler_lost(scheduler or cluster.scheduler_address, "the connection to it closed",
                                     store.count_flown(sc.name, controllers, runs)) from None
        result.summary = summarize(store, sc.name, labels, controllers, runs)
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
