"""Monte Carlo campaigns around the paper's scenarios (issue 6; Sec. 4.2.4 is the model).

A campaign flies ``runs`` flights (seeds ``0 ... runs-1``) of each controller on one
scenario. Each seed draws, independently of the controller, a perturbed world around the
scenario (:func:`draw_flight`); :func:`fly` flies it and returns one plain row; the
engine (:func:`run_campaign`) sends the flights to a Dask cluster (a local cluster of
processes, or a running one given by its address) and writes every row into a SQLite
store (:class:`CampaignStore`) as soon as it arrives, so an interrupted campaign resumes
where it stopped. docs/design.md "Campaigns (issue 6)" gives the distributions, the
store's schema and the semantics of resume and worker loss.

The draw for one seed (:class:`DrawSettings` holds the numbers):

* observation error amplitudes: each of the scenario's five (Table 6 for Sec. 4.2.4)
  times its own ``U(0.5, 1.5)``; a scenario without observation errors keeps none;
* external force: direction uniform on the unit sphere, magnitude ``U(0, 2 |f|)`` with
  ``f`` the scenario's force (Sec. 4.2.4: [2.5, 2, 1.5] N, so up to 7.07 N), onset
  ``U(0.1, 0.7) T`` and duration ``U(0.025, 0.2) T`` for a flight of ``T`` seconds
  (``T = 20`` s: onset in [2, 14] s, duration in [0.5, 4] s); a scenario without a force
  keeps none;
* true vehicle: mass and each principal moment of inertia times ``1 + U(-0.1, 0.1)``,
  ``k_f`` times ``1 + U(-0.05, 0.05)``; the controller keeps the nominal vehicle
  (Table 1), so it does not know these errors.

The draws come from ``numpy.random.default_rng(SeedSequence([seed, DRAW_SALT]))`` in a
fixed order, every value drawn even when the scenario does not use it, so a seed gives
the same world on every machine, in every process, whatever the number of workers.
"""
from __future__ import annotations

import json
import math
import os
import socket
import sqlite3
import sys
import time
import uuid
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

__all__ = ["DRAW_SALT", "DRAW_VERSION", "DrawSettings", "DEFAULT_DRAW", "FlightDraw", "draw_flight",
           "fly", "row_columns", "mse_column", "WALL_CLOCK_FIELDS", "CampaignStore", "campaign_config",
           "CampaignResult", "ProgressBar", "run_campaign", "summarize", "format_summary",
           "add_campaign_parser", "cmd_campaign"]

DRAW_SALT = 0x71756164  # b"quad": keeps campaign draws apart from the flights' own seed streams
DRAW_VERSION = 1
"""Raised whenever the order or the distributions of :func:`draw_flight` change, so an old
store is refused instead of being silently mixed with new draws."""

AXES = ("x", "y", "z")
_NOISE_FIELDS = ("position", "velocity", "acceleration", "attitude", "rate")


@dataclass(frozen=True)
class DrawSettings:
    """The distributions of one campaign flight around its scenario.

    Attributes
    ----------
    noise_scale : (low, high)
        Each observation error amplitude of the scenario is multiplied by ``U(low, high)``.
    force_scale_max : float
        Force magnitude ``U(0, force_scale_max * |f|)``, N, ``f`` the scenario's force.
    onset_share : (low, high)
        Force onset ``U(low, high) * t_final``, s.
    duration_share : (low, high)
        Force duration ``U(low, high) * t_final``, s.
    mass_error, inertia_error, k_f_error : float
        Relative errors of the true vehicle, each ``U(-e, e)`` (inertia: per principal moment).
    """

    noise_scale: tuple = (0.5, 1.5)
    force_scale_max: float = 2.0
    onset_share: tuple = (0.1, 0.7)
    duration_share: tuple = (0.025, 0.2)
    mass_error: float = 0.10
    inertia_error: float = 0.10
    k_f_error: float = 0.05


DEFAULT_DRAW = DrawSettings()


@dataclass(frozen=True)
class FlightDraw:
    """What one seed draws: the perturbed world of one campaign flight.

    Attributes
    ----------
    seed : int
    noise : ObservationNoise, the observation error amplitudes of this flight
    force_W : (3,) tuple, N, world frame, or None (scenario without a force)
    t_on, t_off : float, s, or None
    mass_error : float, relative (true mass = nominal * (1 + mass_error))
    inertia_error : (3,) tuple, relative, per principal moment (body axes for a diagonal J)
    k_f_error : float, relative
    """

    seed: int
    noise: object
    force_W: tuple | None
    t_on: float | None
    t_off: float | None
    mass_error: float
    inertia_error: tuple
    k_f_error: float

    @property
    def force_magnitude(self):
        """|f|, N (0 without a force)."""
        return 0.0 if self.force_W is None else float(np.linalg.norm(self.force_W))

    def vehicle(self, nominal):
        """The true vehicle: ``nominal`` with this draw's mass, inertia and k_f errors."""
        J = np.array(nominal.inertia)
        e = 1.0 + np.array(self.inertia_error)
        if np.count_nonzero(J - np.diag(np.diag(J))) == 0:
            J_true = np.diag(np.diag(J) * e)
        else:  # scale the principal moments, keep the principal axes
            lam, V = np.linalg.eigh(J)
            J_true = V @ np.diag(lam * e) @ V.T
            J_true = 0.5 * (J_true + J_true.T)
        return nominal.with_(mass=nominal.mass * (1.0 + self.mass_error), J=J_true,
                             k_f=nominal.k_f * (1.0 + self.k_f_error), name=f"{nominal.name}-seed{self.seed}")

    def apply(self, scenario):
        """``scenario`` with this draw's observation errors and force."""
        force = None if self.force_W is None else (self.force_W, self.t_on, self.t_off)
        return replace(scenario, noise=self.noise, force=force)

    def as_row(self):
        """The drawn parameters as columns of a results row."""
        f = self.force_W
        row = {f"noise_{k}": float(getattr(self.noise, k)) for k in _NOISE_FIELDS}
        row.update({f"force_{a}": None if f is None else float(f[i]) for i, a in enumerate(AXES)})
        row.update(force_magnitude=self.force_magnitude, force_t_on=self.t_on, force_t_off=self.t_off,
                   mass_error=self.mass_error, k_f_error=self.k_f_error)
        row.update({f"inertia_error_{a}": float(self.inertia_error[i]) for i, a in enumerate(AXES)})
        return row


def _scenario(scenario):
    from ..scenarios import Scenario, get_scenario
    if isinstance(scenario, Scenario):
        return scenario
    return get_scenario(scenario)


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    return int(seed)


def draw_flight(scenario, seed, settings=DEFAULT_DRAW):
    """The perturbed world of campaign flight ``seed`` on ``scenario`` (module docstring).

    Parameters
    ----------
    scenario : Scenario or str
        Its noise, force and ``t_final`` are the centre of the draw.
    seed : int >= 0
    settings : DrawSettings

    Returns
    -------
    FlightDraw
        The same for the same (scenario, seed, settings) in any process on any machine.
    """
    from ..sensors import ObservationNoise
    sc = _scenario(scenario)
    seed = _check_seed(seed)
    s = settings
    rng = np.random.default_rng(np.random.SeedSequence([seed, DRAW_SALT]))
    # fixed order, everything drawn every time: adding a source never shifts another's draws
    noise_k = rng.uniform(*s.noise_scale, size=len(_NOISE_FIELDS))
    direction = rng.normal(size=3)
    u_mag, u_on, u_dur = rng.uniform(size=3)
    mass_e = float(rng.uniform(-s.mass_error, s.mass_error))
    inertia_e = tuple(float(v) for v in rng.uniform(-s.inertia_error, s.inertia_error, size=3))
    k_f_e = float(rng.uniform(-s.k_f_error, s.k_f_error))

    noise = ObservationNoise(**{k: float(getattr(sc.noise, k) * noise_k[i])
                                for i, k in enumerate(_NOISE_FIELDS)})
    force_W = t_on = t_off = None
    if sc.force is not None:
        f0 = float(np.linalg.norm(sc.force[0]))
        norm = float(np.linalg.norm(direction))
        unit = direction / norm if norm > 1e-12 else np.asarray(sc.force[0], float) / max(f0, 1e-300)
        force_W = tuple(float(v) for v in s.force_scale_max * f0 * u_mag * unit)
        T = float(sc.t_final)
        t_on = T * (s.onset_share[0] + (s.onset_share[1] - s.onset_share[0]) * float(u_on))
        t_off = t_on + T * (s.duration_share[0] + (s.duration_share[1] - s.duration_share[0]) * float(u_dur))
    return FlightDraw(seed, noise, force_W, t_on, t_off, mass_e, inertia_e, k_f_e)


# ---------------------------------------------------------------------------
# One flight -> one row
# ---------------------------------------------------------------------------
WALL_CLOCK_FIELDS = ("solve_ms_p50", "solve_ms_p99", "wall_s", "finished_at", "worker")
"""Row fields that depend on the machine and the moment, not on the flight (the MPC's solve
times are wall-clock measurements too); every other field is the same for the same flight."""


def mse_column(label, axis):
    """Column of the MSE of window ``label`` ("8-12") on ``axis``: ``mse_8_12_x``."""
    return "mse_" + label.replace("-", "_").replace(".", "p") + "_" + axis


def _labels(scenario):
    from ..metrics import format_window
    return tuple(format_window(w) for w in scenario.windows)


def row_columns(labels):
    """The columns of a results row, in store order: (name, SQL type) pairs.

    ``labels`` are the scenario's MSE window labels ("0-8", ...), one column per axis each.
    """
    cols = [("scenario", "TEXT"), ("controller", "TEXT"), ("seed", "INTEGER")]
    cols += [(f"noise_{k}", "REAL") for k in _NOISE_FIELDS]
    cols += [(f"force_{a}", "REAL") for a in AXES]
    cols += [("force_magnitude", "REAL"), ("force_t_on", "REAL"), ("force_t_off", "REAL"),
             ("mass_error", "REAL")]
    cols += [(f"inertia_error_{a}", "REAL") for a in AXES]
    cols += [("k_f_error", "REAL"), ("status", "TEXT"), ("success", "INTEGER"), ("t_end", "REAL")]
    cols += [(mse_column(lab, a), "REAL") for lab in labels for a in AXES]
    cols += [(f"max_error_{a}", "REAL") for a in AXES]
    cols += [(f"rmse_{a}", "REAL") for a in AXES]
    cols += [("saturation_s", "REAL"), ("mpc_failures", "INTEGER"), ("solve_ms_p50", "REAL"),
             ("solve_ms_p99", "REAL"), ("wall_s", "REAL"), ("finished_at", "REAL"), ("worker", "TEXT")]
    return cols


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _result_fields(r, dt_attitude):
    row = {"status": r.status, "success": int(r.status == "ok")}
    for lab, v in r.mse.items():
        for i, a in enumerate(AXES):
            row[mse_column(lab, a)] = _finite(v[i])
    for i, a in enumerate(AXES):
        row[f"max_error_{a}"] = _finite(r.max_error[i])
        row[f"rmse_{a}"] = _finite(r.rmse[i])
    log = r.log
    if log is not None and len(log):
        row["t_end"] = float(log.t[-1])
        row["saturation_s"] = float(np.sum(log["saturated"] > 0.5) * dt_attitude)
        fails = log["mpc_failures"]
        row["mpc_failures"] = int(np.nanmax(fails)) if np.any(np.isfinite(fails)) else 0
    else:
        row.update(t_end=0.0, saturation_s=0.0, mpc_failures=0)
    if r.mpc_solve_ms is not None:
        row["solve_ms_p50"], row["solve_ms_p99"] = (_finite(v) for v in r.mpc_solve_ms)
    return row


def fly(scenario, controller, seed):
    """Fly campaign flight ``seed`` of ``controller`` on ``scenario`` and return its row.

    Parameters
    ----------
    scenario : str or Scenario
    controller : str, a name of ``CONTROLLER_NAMES``
    seed : int >= 0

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
        sc = _scenario(scenario)
        row = dict.fromkeys(name for name, _ in row_columns(_labels(sc)))
        row.update(scenario=sc.name, controller=str(controller), seed=int(seed), status="error: not flown",
                   success=0)
        draw = draw_flight(sc, seed)
        row.update(draw.as_row())
        cfg = SimConfig(t_final=sc.t_final)
        r = run_scenario(draw.apply(sc), controller, seed=int(seed), vehicle=draw.vehicle(PAPER),
                         controller_vehicle=PAPER, config=cfg)
        row.update(_result_fields(r, cfg.dt_attitude))
    except Exception as e:  # a flight never takes the campaign down: its row says what happened
        if row is None:
            row = {"scenario": str(getattr(scenario, "name", scenario)), "controller": str(controller),
                   "seed": int(seed)}
        row.update(status=f"error: {type(e).__name__}: {e}", success=0)
    row.update(wall_s=time.perf_counter() - wall0, finished_at=time.time(),
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


# ---------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------
def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    if x is None or isinstance(x, str):
        return x
    if isinstance(x, type) or callable(x):
        return f"{getattr(x, '__module__', '?')}.{getattr(x, '__qualname__', repr(x))}"
    return repr(x)


def campaign_config(scenario, settings=DEFAULT_DRAW):
    """What determines a row's content, as stored in (and compared with) a campaign store.

    The number of runs and the controllers are not part of it: a store can be extended
    with more seeds or more controllers.
    """
    sc = _scenario(scenario)
    return {
        "schema": 1,
        "draw_version": DRAW_VERSION,
        "draw_salt": DRAW_SALT,
        "draw": _jsonable(asdict(settings)),
        "nominal_vehicle": "paper",
        "scenario": sc.name,
        "reference": _jsonable(sc.make_reference),
        "p0": _jsonable(sc.p0),
        "t_final": float(sc.t_final),
        "windows": [list(map(float, w)) for w in sc.windows],
        "noise": _jsonable(asdict(sc.noise)),
        "force": _jsonable(sc.force),
        "torque_noise_share": float(sc.torque_noise_share),
        "attitude_only": bool(sc.attitude_only),
        "initial_pitch_error": float(sc.initial_pitch_error),
        "mpc_overrides": _jsonable(dict(sorted(sc.mpc_overrides.items()))),
    }


class CampaignStore:
    """The results of a campaign: ``DIR/campaign.sqlite``, one row per flight.

    Tables
    ------
    ``flights``: the columns of :func:`row_columns`, primary key (scenario, controller, seed).
    ``campaign_config``: (key, JSON value) pairs of :func:`campaign_config`; opening a store
    whose configuration differs raises ValueError naming the differing keys.

    The database is in WAL mode with ``synchronous=FULL``; each row is inserted and
    committed in its own transaction, so a crash loses no row that :meth:`insert` returned
    for. A second insert of the same flight is ignored (flights are deterministic).
    """

    FILENAME = "campaign.sqlite"

    def __init__(self, out, config):
        self.out = Path(out)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            probe = self.out / f".quadmpc-write-test-{os.getpid()}"
            probe.write_text("")
            probe.unlink()
        except OSError as e:
            raise ValueError(f"output folder '{self.out}' cannot be written ({e.strerror or e})") from None
        self.path = self.out / self.FILENAME
        try:
            self._db = sqlite3.connect(self.path, timeout=30.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            with self._db:
                self._db.execute("CREATE TABLE IF NOT EXISTS campaign_config "
                                 "(key TEXT PRIMARY KEY, value TEXT NOT NULL)")
                stored = dict(self._db.execute("SELECT key, value FROM campaign_config"))
                if not stored:
                    self._db.executemany("INSERT INTO campaign_config VALUES (?, ?)",
                                         [(k, json.dumps(v, sort_keys=True)) for k, v in config.items()])
        except sqlite3.DatabaseError as e:
            raise ValueError(f"campaign store '{self.path}' cannot be used ({e})") from None
        if stored:
            self._check(config, {k: json.loads(v) for k, v in stored.items()})
        self.config = config
        from ..metrics import format_window
        spec = row_columns([format_window(w) for w in config["windows"]])
        self.columns = [c for c, _ in spec]
        cols = ", ".join(f"{c} {t}" for c, t in spec)
        with self._db:
            self._db.execute(f"CREATE TABLE IF NOT EXISTS flights ({cols}, "
                             "PRIMARY KEY (scenario, controller, seed))")

    def _check(self, config, stored):
        diff = [k for k in sorted(set(config) | set(stored)) if config.get(k) != stored.get(k)]
        if diff:
            parts = [f"{k} {json.dumps(stored.get(k))} in the store, {json.dumps(config.get(k))} now" for k in diff[:3]]
            more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
            self.close()
            raise ValueError(f"campaign store '{self.path}' holds a different campaign: " + "; ".join(parts)
                             + more + " (choose another --out)")

    def close(self):
        if getattr(self, "_db", None) is not None:
            self._db.close()
            self._db = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def done(self, scenario):
        """The (controller, seed) pairs of ``scenario`` that are in the store and were flown
        (a row whose status is ``"error: ..."`` failed to fly and is flown again)."""
        cur = self._db.execute("SELECT controller, seed FROM flights WHERE scenario = ? "
                               "AND status NOT LIKE 'error:%'", (scenario,))
        return set(cur.fetchall())

    def missing(self, scenario, controllers, runs):
        """The (controller, seed) pairs of the campaign not yet in the store, seed-major."""
        done = self.done(scenario)
        return [(c, s) for s in range(runs) for c in controllers if (c, s) not in done]

    def insert(self, row):
        """Insert one flight's row in its own transaction; False if it was already there.

        A row already there is kept (flights are deterministic), unless it is an error row.
        """
        if set(row) != set(self.columns):
            extra, lack = sorted(set(row) - set(self.columns)), sorted(set(self.columns) - set(row))
            raise ValueError(f"row of {row.get('controller')} seed {row.get('seed')} does not fit the store "
                             f"(unknown: {extra}, missing: {lack})")
        marks = ", ".join("?" for _ in self.columns)
        with self._db:
            self._db.execute("DELETE FROM flights WHERE scenario = ? AND controller = ? AND seed = ? "
                             "AND status LIKE 'error:%'", (row["scenario"], row["controller"], row["seed"]))
            cur = self._db.execute(f"INSERT OR IGNORE INTO flights ({', '.join(self.columns)}) VALUES ({marks})",
                                   [row[c] for c in self.columns])
        return cur.rowcount == 1

    def rows(self, scenario=None, controllers=None, runs=None):
        """Rows as dicts, ordered by controller then seed; optionally only a campaign's."""
        cur = self._db.execute("SELECT * FROM flights ORDER BY controller, seed")
        names = [d[0] for d in cur.description]
        out = [dict(zip(names, r)) for r in cur.fetchall()]
        if scenario is not None:
            out = [r for r in out if r["scenario"] == scenario]
        if controllers is not None:
            out = [r for r in out if r["controller"] in controllers]
        if runs is not None:
            out = [r for r in out if r["seed"] < runs]
        return out


# ---------------------------------------------------------------------------
# Summary and plots
# ---------------------------------------------------------------------------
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
                    entry[f"p{q}"] = [_finite(v) for v in p]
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


def _plots(rows, labels, controllers, out, title, units="m^2"):
    """Two PNGs in ``out``: the MSE distributions and success rate against force magnitude."""
    from matplotlib.figure import Figure  # no pyplot: no global backend state
    from matplotlib.ticker import NullFormatter
    colors = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "black")
    paths = {}
    fig = Figure(figsize=(4.2 * len(AXES), 2.8 * len(labels) + 0.6), layout="constrained")
    fig.suptitle(f"{title}: MSE of the successful flights (empirical CDF)")
    axes = fig.subplots(len(labels), len(AXES), squeeze=False)
    for i, lab in enumerate(labels):
        for j, a in enumerate(AXES):
            ax = axes[i][j]
            for k, c in enumerate(controllers):
                v = np.sort([r[mse_column(lab, a)] for r in rows if r["controller"] == c and r["success"]
                             and r[mse_column(lab, a)] is not None])
                v = v[v > 0]
                if len(v):
                    ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", color=colors[k % len(colors)],
                            label=f"{c} (n={len(v)})")
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())  # narrow ranges: minor labels overlap
            if not ax.lines:
                ax.text(0.5, 0.5, "no finite MSE", transform=ax.transAxes, ha="center", color="0.5")
            ax.set_ylim(0, 1.02)
            ax.grid(True, alpha=0.3)
            ax.set_title(f"{lab} s, {a}", fontsize=9)
            if i == len(labels) - 1:
                ax.set_xlabel(f"MSE ({units.replace('^2', '$^2$')})")
            if j == 0:
                ax.set_ylabel("share of flights")
            if i == 0 and j == 0 and ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
    paths["mse_distribution"] = out / "mse_distribution.png"
    fig.savefig(paths["mse_distribution"], dpi=110)

    fig = Figure(figsize=(6.5, 4.2), layout="constrained")
    ax = fig.subplots()
    mags = np.array([r["force_magnitude"] or 0.0 for r in rows], dtype=float)
    top = float(np.max(mags)) if len(mags) else 0.0
    edges = np.linspace(0.0, top if top > 0 else 1.0, 9)
    mid = 0.5 * (edges[1:] + edges[:-1])
    for k, c in enumerate(controllers):
        m = np.array([r["force_magnitude"] or 0.0 for r in rows if r["controller"] == c], dtype=float)
        s = np.array([r["success"] for r in rows if r["controller"] == c], dtype=float)
        idx = np.clip(np.digitize(m, edges) - 1, 0, len(mid) - 1)
        rate = [np.mean(s[idx == b]) if np.any(idx == b) else np.nan for b in range(len(mid))]
        ax.plot(mid, 100.0 * np.array(rate), "o-", color=colors[k % len(colors)], label=c)
        for b in range(len(mid)):
            n = int(np.sum(idx == b))
            if n and k == 0:
                ax.annotate(f"n={n}", (mid[b], 100.0 * rate[b]), textcoords="offset points", xytext=(0, 6),
                            ha="center", fontsize=7)
    ax.set_xlabel("external force magnitude (N)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-5, 110)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{title}: success against disturbance", fontsize=10)
    if controllers:
        ax.legend(fontsize=8)
    paths["success_vs_force"] = out / "success_vs_force.png"
    fig.savefig(paths["success_vs_force"], dpi=110)
    return paths


# ---------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------
def _duration(s):
    if s is None or not math.isfinite(s):
        return "--"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class ProgressBar:
    """A text progress bar with throughput and ETA, on a stream (stderr by default).

    On a terminal it redraws one line; otherwise it prints a line at most every
    ``min_interval`` seconds and at the end. Call it as ``bar(done, total, failed)``.
    """

    def __init__(self, stream=None, width=28, min_interval=5.0):
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.min_interval = min_interval
        self._t0 = None
        self._last = -math.inf
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self, done, total, failed=0):
        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now
        elapsed = now - self._t0
        share = done / total if total else 1.0
        fill = int(round(self.width * share))
        rate = done / elapsed if done and elapsed > 0 else None
        eta = (total - done) / rate if rate else None
        text = (f"[{'#' * fill}{'.' * (self.width - fill)}] {done}/{total} flights {100 * share:3.0f}%"
                f"  {(60 * rate if rate else 0):.1f}/min  elapsed {_duration(elapsed)}  ETA {_duration(eta)}")
        return text + (f"  ({failed} not ok)" if failed else "")

    def __call__(self, done, total, failed=0):
        text = self.line(done, total, failed)
        now = time.monotonic()
        end = done >= total
        if self._tty:
            self.stream.write("\r" + text + ("\n" if end else ""))
        elif end or done == 0 or now - self._last >= self.min_interval:
            self.stream.write(text + "\n")
            self._last = now
        self.stream.flush()


# ---------------------------------------------------------------------------
# The engine
# ---------------------------------------------------------------------------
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

    import dask
    from dask.distributed import Client, LocalCluster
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
                 allowed_failures=3, scheduler_timeout=5.0, quiet=False, plots=True):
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

    Returns
    -------
    CampaignResult

    Raises
    ------
    ValueError
        Unknown scenario or controller, bad counts, an unwritable ``out``, a store holding
        a different campaign, an unreachable scheduler.
    """
    from ..control.controllers import CONTROLLER_NAMES
    wall0 = time.perf_counter()
    sc = _scenario(scenario)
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
    say = log or (lambda text: None)
    labels = _labels(sc)

    with CampaignStore(out, campaign_config(sc)) as store:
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
        result.plots = _plots(rows, labels, controllers, Path(out), sc.name, result.units)
    result.wall_s = time.perf_counter() - wall0
    return result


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


# ---------------------------------------------------------------------------
# Text summary and CLI
# ---------------------------------------------------------------------------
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
                     f"({result.computed} flights in {_duration(result.compute_s)})")
    else:
        lines.append("nothing to fly: every flight was already in the store")
    if result.lost:
        lines.append(f"{len(result.lost)} flights could not be run; run the same command again to retry them")
    for p in result.plots.values():
        lines.append(f"plot: {p}")
    return "\n".join(lines)


def add_campaign_parser(subparsers):
    """Register ``quadmpc campaign`` on the CLI's subparsers."""
    p = subparsers.add_parser("campaign", help="many seeded flights around a scenario, on a Dask cluster")
    p.add_argument("scenario")
    p.add_argument("--runs", type=int, required=True, help="flights per controller (seeds 0..N-1)")
    p.add_argument("--controller", nargs="+", action="extend", metavar="NAME",
                   help="controllers to fly (default: proposed)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="processes of the local cluster (default: the machine's cores)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--out", help="folder of the store and plots (default: campaign-SCENARIO)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no cluster warnings")
    p.set_defaults(func=cmd_campaign)
    return p


def cmd_campaign(args):
    """``quadmpc campaign``: run (or resume) a campaign and print its summary."""
    from ..scenarios import get_scenario
    sc = get_scenario(args.scenario)  # ValueError -> one line, exit 2
    out = args.out or f"campaign-{sc.name}"
    quiet = args.quiet
    note = None if quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    result = run_campaign(sc, args.runs, tuple(args.controller or ("proposed",)), workers=args.workers,
                          scheduler=args.scheduler, out=out, progress=None if quiet else ProgressBar(),
                          log=note, quiet=quiet)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(format_summary(result))
    if result.lost:
        print(f"quadmpc: {len(result.lost)} flights could not be run; run the same command again to retry them",
              file=sys.stderr)
        return 1
    return 0
