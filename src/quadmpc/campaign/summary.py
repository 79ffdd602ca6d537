"""A campaign's summary: per controller, flights, success rate, failures by kind and the
50/90/99th MSE percentiles, computed in the store (:func:`summarize`), and the text
``quadmpc campaign`` prints (:func:`format_summary`)."""
from __future__ import annotations

from .draws import AXES
from .progress import format_duration
from .store import finite_or_none, mse_column

__all__ = ["summarize", "format_summary", "has_null_mse", "NO_MSE_REASON", "NOTHING_FLOWN"]


NO_MSE_REASON = ("no successful flight flew two samples or more of this window "
                 "(the percentiles are over the successful flights)")
"""Why a campaign's MSE percentile is None (``-`` in the summary, ``null`` in JSON)."""
NOTHING_FLOWN = "nothing to fly: every flight was already in the store"


def has_null_mse(summary):
    """Whether a controller's summary has an MSE percentile (or an axis of one) without a value."""
    return any(p is None or any(v is None for v in p) for m in summary["mse"].values() for p in m.values())


_PERCENTILES = (50, 90, 99)


def summarize(store, scenario, labels, controllers, runs):
    """Per controller: flights, success rate, failures by kind and the 50/90/99th MSE
    percentiles of its seeds < ``runs``, computed in the ``store`` (:class:`CampaignStore`:
    SQL aggregates, :meth:`CampaignStore.quantiles`' exact percentiles by selection), so its
    memory does not depend on the number of flights.

    Success: status "ok" (flown to the end, inside the envelope, without a stop); failures
    are counted by :func:`~quadmpc.interfaces.status_kind`. Percentiles are over the
    successful flights only (a flight that stopped has an MSE of the part it flew); ``None``
    where there is none.
    """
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
    if any(has_null_mse(s) for s in result.summary.values()):
        lines.append(f"- : {NO_MSE_REASON}")
    if result.n_lost:
        lines.append(f"{result.n_lost} flights could not be run; run the same command again to retry them")
    for p in result.plots.values():
        lines.append(f"plot: {p}")
    return "\n".join(lines)
