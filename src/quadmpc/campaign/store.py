"""The campaign's results: one row per flight, kept in a SQLite store.

:func:`row_columns` names a row's columns, :func:`campaign_config` what determines a row's
content, and :class:`CampaignStore` keeps the rows of a campaign as they arrive, so an
interrupted campaign resumes where it stopped (docs/design/campaigns.md "Resume and idempotency").
"""
from __future__ import annotations

import json
import math
import os
import sqlite3
import sys
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

from ..interfaces import status_kind
from ..jsonout import dumps, plain
from .draws import AXES, DEFAULT_DRAW, DRAW_SALT, DRAW_VERSION, NOISE_FIELDS, WIND_COLUMNS, as_scenario

__all__ = ["CampaignStore", "campaign_config", "row_columns", "mse_column", "WALL_CLOCK_FIELDS"]


WALL_CLOCK_FIELDS = ("solve_ms_p50", "solve_ms_p99", "wall_s", "finished_at", "worker")
"""Row fields that depend on the machine and the moment, not on the flight (the MPC's solve
times are wall-clock measurements too); every other field is the same for the same flight."""


def mse_column(label, axis):
    """Column of the MSE of window ``label`` ("8-12") on ``axis``: ``mse_8_12_x``."""
    return "mse_" + label.replace("-", "_").replace(".", "p") + "_" + axis


def window_labels(scenario):
    """The scenario's MSE window labels ("0-8", ...)."""
    from ..metrics import format_window
    return tuple(format_window(w) for w in scenario.windows)


def row_columns(labels, wind=False):
    """The columns of a results row, in store order: (name, SQL type) pairs.

    ``labels`` are the scenario's MSE window labels ("0-8", ...), one column per axis each;
    ``wind``: a campaign with wind, whose rows also hold :data:`~.draws.WIND_COLUMNS`.
    """
    cols = [("scenario", "TEXT"), ("controller", "TEXT"), ("seed", "INTEGER")]
    cols += [(f"noise_{k}", "REAL") for k in NOISE_FIELDS]
    cols += [(f"force_{a}", "REAL") for a in AXES]
    cols += [("force_magnitude", "REAL"), ("force_t_on", "REAL"), ("force_t_off", "REAL"),
             ("mass_error", "REAL")]
    cols += [(f"inertia_error_{a}", "REAL") for a in AXES]
    cols += [("k_f_error", "REAL")]
    cols += [(c, "REAL") for c in WIND_COLUMNS] if wind else []
    cols += [("status", "TEXT"), ("success", "INTEGER"), ("t_end", "REAL")]
    cols += [(mse_column(lab, a), "REAL") for lab in labels for a in AXES]
    cols += [(f"max_error_{a}", "REAL") for a in AXES]
    cols += [(f"rmse_{a}", "REAL") for a in AXES]
    cols += [("saturation_s", "REAL"), ("mpc_failures", "INTEGER"), ("solve_ms_p50", "REAL"),
             ("solve_ms_p99", "REAL"), ("wall_s", "REAL"), ("finished_at", "REAL"), ("worker", "TEXT")]
    return cols


def finite_or_none(x):
    """``float(x)``, or None for NaN and inf (a row holds no non-finite number)."""
    x = float(x)
    return x if math.isfinite(x) else None


def result_fields(r, dt_attitude):
    """The row columns of a flight's :class:`~quadmpc.scenarios.RunResult` (status, MSE, errors,
    saturation time with attitude step ``dt_attitude`` s, MPC failures and solve times)."""
    row = {"status": r.status, "success": int(r.status == "ok")}
    for lab, v in r.mse.items():       # NULL: the flight flew fewer than two samples of the window
        for i, a in enumerate(AXES):
            row[mse_column(lab, a)] = None if v is None else finite_or_none(v[i])
    for i, a in enumerate(AXES):
        row[f"max_error_{a}"] = finite_or_none(r.max_error[i])
        row[f"rmse_{a}"] = finite_or_none(r.rmse[i])
    log = r.log
    if log is not None and len(log):
        row["t_end"] = float(log.t[-1])
        row["saturation_s"] = float(np.sum(log["saturated"] > 0.5) * dt_attitude)
        fails = log["mpc_failures"]
        row["mpc_failures"] = int(np.nanmax(fails)) if np.any(np.isfinite(fails)) else 0
    else:
        row.update(t_end=0.0, saturation_s=0.0, mpc_failures=0)
    if r.mpc_solve_ms is not None:
        row["solve_ms_p50"], row["solve_ms_p99"] = (finite_or_none(v) for v in r.mpc_solve_ms)
    return row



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
        return finite_or_none(x)        # JSON has no NaN or infinity
    if x is None or isinstance(x, str):
        return x
    if isinstance(x, type) or callable(x):
        return _public_name(x)
    return repr(x)


def _public_name(x):
    """``module.qualname`` of a class or function; for quadmpc's own, the module is the
    outermost package that re-exports it (``quadmpc.references.AggressiveReference``, not the
    file that defines it), so a store's configuration does not change when a package of
    quadmpc is reorganised."""
    module = str(getattr(x, "__module__", "?"))
    name = getattr(x, "__qualname__", repr(x))
    parts = module.split(".") if module.startswith("quadmpc.") else []
    for i in range(2, len(parts)):
        parent = sys.modules.get(".".join(parts[:i]))
        if parent is not None and getattr(parent, name, None) is x:
            return f"{'.'.join(parts[:i])}.{name}"
    return f"{module}.{name}"


def _nominal_vehicle(vehicle):
    """The store's record of the nominal vehicle: ``"paper"`` for Table 1 (as stores written
    before vehicles could be chosen say), else its name and every parameter."""
    from ..vehicle import PAPER
    if vehicle is None or vehicle == PAPER:
        return "paper"
    return _jsonable({f.name: getattr(vehicle, f.name) for f in fields(vehicle) if not f.name.startswith("_")})


def has_wind(config):
    """Whether a :func:`campaign_config` is a campaign with wind (its rows hold the wind columns)."""
    return "wind" in config or "wind_draw" in config


def campaign_config(scenario, settings=DEFAULT_DRAW, vehicle=None, faults=(), envelope=10.0, wind=None,
                    wind_draw=None):
    """What determines a row's content, as stored in (and compared with) a campaign store.

    The number of runs and the controllers are not part of it: a store can be extended
    with more seeds or more controllers. ``vehicle`` is the nominal vehicle (default: the
    paper's Table 1). The injected faults (canonical strings, :mod:`quadmpc.faults`) and
    the envelope (m, None: none) are part of it: they change the flights. So are the wind
    (``wind`` the ``--wind`` text, ``wind_draw`` a :class:`~.draws.WindDraw`), recorded only
    when given: a campaign without wind has the configuration of stores written before.
    """
    sc = as_scenario(scenario)
    from ..faults import parse_faults
    extra = {}
    if wind:
        extra["wind"] = str(wind)
    if wind_draw is not None:
        extra["wind_draw"] = _jsonable(asdict(wind_draw))
    return {**extra,
        "schema": 2,
        "faults": [str(f) for f in parse_faults(faults)],
        "envelope": None if envelope is None else finite_or_none(envelope),   # inf: no tube, as None
        "draw_version": DRAW_VERSION,
        "draw_salt": DRAW_SALT,
        "draw": _jsonable(asdict(settings)),
        "nominal_vehicle": _nominal_vehicle(vehicle),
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

    Notes
    -----
    Two tables. ``flights``: the columns of :func:`row_columns`, primary key (scenario, controller, seed).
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
                                         [(k, dumps(v, sort_keys=True)) for k, v in config.items()])
        except sqlite3.DatabaseError as e:
            raise ValueError(f"campaign store '{self.path}' cannot be used ({e})") from None
        if stored:
            # a store written before its configuration was strict JSON may hold NaN or Infinity
            self._check(config, {k: plain(json.loads(v)) for k, v in stored.items()})
        self.config = config
        self._db.execute("PRAGMA temp_store=FILE")   # sorts of the summary spill to disk, not to memory
        self._db.create_function("status_kind", 1, status_kind, deterministic=True)
        from ..metrics import format_window
        spec = row_columns([format_window(w) for w in config["windows"]], wind=has_wind(config))
        self.columns = [c for c, _ in spec]
        cols = ", ".join(f"{c} {t}" for c, t in spec)
        with self._db:
            self._db.execute(f"CREATE TABLE IF NOT EXISTS flights ({cols}, "
                             "PRIMARY KEY (scenario, controller, seed))")

    def _check(self, config, stored):
        diff = [k for k in sorted(set(config) | set(stored)) if config.get(k) != stored.get(k)]
        if diff:
            parts = [f"{k} {dumps(stored.get(k))} in the store, {dumps(config.get(k))} now" for k in diff[:3]]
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
        """The (controller, seed) pairs of the campaign not yet in the store, seed-major (a list;
        :meth:`pending` gives them with bounded memory)."""
        return list(self.pending(scenario, controllers, runs))

    PENDING_CHUNK = 4096
    """Seeds read from the store at a time by :meth:`pending`."""

    def pending(self, scenario, controllers, runs):
        """The pairs of :meth:`missing` as a generator that holds the flown pairs of
        :attr:`PENDING_CHUNK` seeds at a time (memory independent of ``runs``). Each chunk is
        read when the generator reaches it, so rows stored meanwhile count as flown."""
        for a in range(0, runs, self.PENDING_CHUNK):
            b = min(runs, a + self.PENDING_CHUNK)
            done = set(self._db.execute("SELECT controller, seed FROM flights WHERE scenario = ? AND seed >= ? "
                                        "AND seed < ? AND status NOT LIKE 'error:%'", (scenario, a, b)))
            for s in range(a, b):
                for c in controllers:
                    if (c, s) not in done:
                        yield c, s

    def count_flown(self, scenario, controllers, runs):
        """How many (controller, seed < runs) pairs of ``scenario`` the store holds, error rows aside."""
        marks = ", ".join("?" for _ in controllers)
        return self._db.execute(f"SELECT COUNT(*) FROM flights WHERE scenario = ? AND controller IN ({marks}) "
                                "AND seed < ? AND status NOT LIKE 'error:%'",
                                (scenario, *controllers, runs)).fetchone()[0]

    def insert(self, row):
        """Insert one flight's row in its own transaction; False if it was already there.

        A row already there is kept (flights are deterministic), unless it is an error row.
        """
        return self.insert_many([row]) == 1

    def insert_many(self, rows):
        """Insert rows in one transaction (one commit to disk); returns how many were new.
        Each row as :meth:`insert`: a flight already there is kept unless its row is an error."""
        for row in rows:
            if set(row) != set(self.columns):
                extra, lack = sorted(set(row) - set(self.columns)), sorted(set(self.columns) - set(row))
                raise ValueError(f"row of {row.get('controller')} seed {row.get('seed')} does not fit the store "
                                 f"(unknown: {extra}, missing: {lack})")
        marks = ", ".join("?" for _ in self.columns)
        new = 0
        with self._db:
            for row in rows:
                self._db.execute("DELETE FROM flights WHERE scenario = ? AND controller = ? AND seed = ? "
                                 "AND status LIKE 'error:%'", (row["scenario"], row["controller"], row["seed"]))
                cur = self._db.execute(f"INSERT OR IGNORE INTO flights ({', '.join(self.columns)}) "
                                       f"VALUES ({marks})", [row[c] for c in self.columns])
                new += cur.rowcount
        return new

    def _where(self, scenario, controller, runs):
        return "scenario = ? AND controller = ? AND seed < ?", (scenario, controller, runs)

    def tally(self, scenario, controller, runs):
        """(flights, successes, {status kind: count of the failures}, total MPC fallbacks, flights with
        MPC fallbacks) of one controller's seeds < ``runs``, by SQL aggregates (bounded memory)."""
        w, args = self._where(scenario, controller, runs)
        n, ok, fb, n_fb = self._db.execute(
            f"SELECT COUNT(*), COALESCE(SUM(success), 0), COALESCE(SUM(COALESCE(mpc_failures, 0)), 0), "
            f"COALESCE(SUM(COALESCE(mpc_failures, 0) > 0), 0) FROM flights WHERE {w}", args).fetchone()
        kinds = dict(self._db.execute(f"SELECT status_kind(status), COUNT(*) FROM flights WHERE {w} AND success = 0 "
                                      "GROUP BY 1", args))
        return int(n), int(ok), kinds, int(fb), int(n_fb)

    def quantiles(self, scenario, controller, runs, column, qs):
        """Percentiles ``qs`` (0-100) of ``column`` over the successful flights of one controller,
        NULLs left out, exactly as ``numpy.percentile`` (linear) would give them, or None without
        a value.

        Exact selection in SQLite: the count, then one sorted pass that returns only the ranks
        the interpolation needs (a window function over ORDER BY). Memory: SQLite's sorter keeps
        at most its page cache in memory (``cache_size``, 2 MB by default) and spills sorted runs
        to temporary files (``temp_store=FILE``), so it does not grow with the number of flights;
        Python holds 2 values per percentile.
        """
        if column not in self.columns:
            raise ValueError(f"no column {column!r} in the store")
        w, args = self._where(scenario, controller, runs)
        w += f" AND success = 1 AND {column} IS NOT NULL"
        n = self._db.execute(f"SELECT COUNT(*) FROM flights WHERE {w}", args).fetchone()[0]
        if n == 0:
            return [None for _ in qs]
        ranks = {}
        for q in qs:
            pos = q / 100.0 * (n - 1)
            lo = int(math.floor(pos))
            ranks[q] = (lo, min(lo + 1, n - 1), pos - lo)
        wanted = sorted({r for lo, hi, _ in ranks.values() for r in (lo, hi)})
        marks = ", ".join("?" for _ in wanted)
        vals = dict(self._db.execute(
            f"SELECT r, v FROM (SELECT ROW_NUMBER() OVER (ORDER BY {column}) - 1 AS r, {column} AS v "
            f"FROM flights WHERE {w}) WHERE r IN ({marks})", (*args, *wanted)))
        out = []
        for q in qs:
            lo, hi, frac = ranks[q]
            a, b = vals[lo], vals[hi]
            d = b - a           # numpy's _lerp: from the nearer end
            out.append(a + d * frac if frac < 0.5 else b - d * (1.0 - frac))
        return out

    def sample_rows(self, scenario, controllers, runs, limit):
        """The rows of the first ``limit`` seeds (< ``runs``) of each controller, ordered by
        controller then seed: a bounded sample for the plots."""
        marks = ", ".join("?" for _ in controllers)
        cur = self._db.execute(f"SELECT * FROM flights WHERE scenario = ? AND controller IN ({marks}) AND seed < ? "
                               "ORDER BY controller, seed", (scenario, *controllers, min(runs, limit)))
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r)) for r in cur.fetchall()]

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
