"""``quadmpc reproduce``: every scenario of Sec. 4, the paper's numbers beside ours, in report.md.

For each scenario: every controller the paper compares there plus ``proposed-tuned``
(the attitude tests: ``proposed`` and ``paper-literal``, Eq. 27 as printed), the plan-only
floor of each MPC configuration (``mpc-pid`` has the MPC and weights of ``proposed``, so
the same floor), flight logs (CSV) and a figure. The report answers, per table, how close
we are to the paper, checks the paper's ranking, and lists every number that differs from
the paper's by more than a factor of 2 with the likely reason.
"""
from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np

from .metrics import EMPTY_WINDOW_REASON
from .scenarios import SCENARIOS, run_scenario

__all__ = ["reproduce", "report_controllers", "FLOOR_OF", "PEER_CONTROLLERS"]

FLOOR_OF = {"proposed": "proposed", "mpc-pid": "proposed", "paper-literal": "proposed",
            "proposed-tuned": "proposed-tuned"}
"""Which plan-only floor bounds each MPC-based controller (the same MPC and weights)."""

EXTRA_CONTROLLERS = {"aggressive": ("robust",), "lemniscate": ("robust",), "acrobatic": ("robust",),
                     "aggressive-disturbed": ("proposed-dob", "robust")}
"""Scenario name -> extra controllers of ours (not the paper's) shown under its table."""

PEER_CONTROLLERS = ("indi", "nmpc", "nmpc-offset")
"""Controllers of the state of the art the paper does not measure against (Sec. 1 argues against
NMPC), flown on every position scenario (and on the attitude scenarios when they have an
attitude-only form) and shown last under its table (docs/design/indi.md, docs/design/nmpc.md)."""

NMPC_PEERS = ("nmpc", "nmpc-offset")
"""The peers that need the ``nmpc`` extra (CasADi), flown only when it is installed."""


def peer_controllers(sc, nmpc=True):
    """The peers ``reproduce`` flies on scenario ``sc``: on the attitude tests (Eq. 27 alone) those
    with an attitude-only form; the NMPC peers only with ``nmpc`` and CasADi installed."""
    from .control.registry import controller_spec
    with_nmpc = nmpc and importlib.util.find_spec("casadi") is not None
    names = [c for c in PEER_CONTROLLERS if c not in NMPC_PEERS or with_nmpc]
    if sc.attitude_only:
        names = [c for c in names if controller_spec(c).attitude_only is not None]
    return tuple(names)


def cells_above_paper(sc, result):
    """The cells of ``result`` above the paper's ``proposed`` in ``sc``'s table (the paper's 0:
    above 1e-6), as ``"4-8 s x"`` strings; every cell if the flight did not finish."""
    paper = sc.paper.get("proposed", {})
    out = []
    for w, pv in paper.items():
        v = result.mse.get(w) if result.status == "ok" else None
        for i, p in enumerate(pv):
            o = np.inf if v is None else v[i]
            if not (o <= p or (p == 0 and o <= 1e-6)):
                out.append(f"{w} s {'xyz'[i]}")
    return out


def report_controllers(sc, peers=False):
    """The controllers ``reproduce`` flies on scenario ``sc``; ``peers`` adds :func:`peer_controllers`."""
    if sc.attitude_only:
        return ("proposed", "paper-literal") + peer_controllers(sc, nmpc=peers)
    names = list(sc.controllers) + ["proposed-tuned"] + list(EXTRA_CONTROLLERS.get(sc.name, ()))
    names += list(peer_controllers(sc, nmpc=peers))
    return tuple(dict.fromkeys(names))


ROUNDOFF_MSE = 1e-20
"""MSEs below this (m^2, 1e-10 m rms) are round-off, not tracking error: a plan-only flight of
a constant height (Eq. 46's z) tracks it exactly in exact arithmetic, and in double its error is
at most U x the position scale x the condensed QP's condition number, 1.1e-16 x 4 m x 6.5e5 =
3e-10 m, i.e. 1e-19 m^2; measured 1e-31 to 1e-25 m^2, different on every BLAS kernel. Printed as
"<1e-20", so the report's tables are the same on every machine (docs/design/simulation-loops.md "Portable tests")."""


def _g(x, spec=".3g"):
    """An MSE (m^2) for the report: ``format(x, spec)``, or "<1e-20" where it is round-off."""
    return "<1e-20" if 0.0 <= x < ROUNDOFF_MSE else format(x, spec)


def _fmt(v):
    if v is None:
        return "-"
    return "[" + ", ".join(_g(x) for x in v) + "]"


def _total(v):
    return float(np.sum(v)) if v is not None else float("nan")


def _reason(sc, ctrl, w, axis, ours, paper_value, floors):
    """The likely reason a number differs from the paper's by more than a factor of 2."""
    r = ours[ctrl]
    if r.status != "ok":
        return f"the flight did not finish: {r.status}"
    if r.mse.get(w) is None:
        return "the flight did not fly this window (a shortened run)"
    o = r.mse[w][axis]
    if o < paper_value:
        return "ours is lower"
    floor = floors.get(FLOOR_OF.get(ctrl))
    if floor is not None and floor.mse.get(w) is not None:
        f = floor.mse[w][axis]
        if f > 2.0 * paper_value:
            return (f"the MPC's own plan-only floor is already {_g(f)}: its weights smooth this reference "
                    f"(Table 2 as printed cannot give the paper's number, docs/design/status-against-the-paper.md)")
        if not sc.noise.is_zero:
            return (f"the observation errors (Table 6) enter the closed loop, not the noise-free plan-only floor "
                    f"({_g(f)}); the paper does not say how its random values were drawn")
        if o > 2.0 * f + 2e-5:
            return f"the loops below the MPC add error (floor {_g(f)}): the attitude/motor response does not realise the plan"
        return (f"the loops below the MPC add {o - f:.2g} to the floor {_g(f)}, within the 2 x floor + 2e-5 "
                f"the closed loop may add to its plan")
    if w.startswith("0-"):
        return "start-up transient from rest: depends on the paper's unstated initial-state and motor handling"
    if ctrl == "pid-ff":
        return "our pid-ff gains come from a fixed-budget search on a helix (docs/design/tuning-and-baselines.md \"Baselines\"); the paper's are unpublished"
    return "not diagnosed"


def _differences(sc, ours, floors):
    notes = []
    for ctrl, rows in sc.paper.items():
        if ctrl not in ours:
            continue
        for w, pv in rows.items():
            r = ours[ctrl]
            ov = r.mse.get(w) if r.status == "ok" else None
            for axis, name in enumerate("xyz"):
                p_ = pv[axis]
                if ov is not None:
                    o_ = ov[axis]
                    if p_ == 0 and o_ < 1e-6:
                        continue
                    ratio = o_ / p_ if p_ > 0 else np.inf
                    if 0.5 <= ratio <= 2.0:
                        continue
                    text = f"ours {_g(o_)} vs paper {p_:.3g} (x{ratio:.3g})"
                else:
                    text = f"ours: no number, paper {p_:.3g}"
                if p_ > 0:
                    why = _reason(sc, ctrl, w, axis, ours, p_, floors)
                elif ov is not None and ov[axis] < 1e-3:
                    why = (f"the paper reports 0 (a planar manoeuvre); ours stays within {1e3 * np.sqrt(ov[axis]):.2g} mm "
                           f"rms of the plane")
                else:
                    why = "the paper reports 0 (a planar manoeuvre); ours leaves the plane"
                notes.append(f"Table {sc.table}, {ctrl}, {w} s, {name}: {text}; {why}")
    return notes


def _ranking(sc, ours, floors):
    """The paper's claims for this scenario, checked on our numbers."""
    lines = []
    steady = f"{sc.windows[1][0]:g}-{sc.windows[1][1]:g}"
    have = {c: ours[c] for c in ("proposed", "mpc-pid", "pid-ff") if c in ours and ours[c].status == "ok"}
    if sc.table in ("3", "4") and len(have) == 3:
        tot = {c: _total(r.mse[steady]) for c, r in have.items()}
        holds = tot["proposed"] <= tot["mpc-pid"] <= tot["pid-ff"]
        order = " <= ".join(sorted(tot, key=tot.get))
        lines.append(f"- Ranking over {steady} s (sum over axes): {order} "
                     f"({', '.join(f'{c} {v:.3g}' for c, v in tot.items())}). The paper's order "
                     f"proposed <= mpc-pid <= pid-ff {'holds' if holds else 'does not hold'}.")
        if not holds:
            f = floors.get("proposed")
            if f is not None:
                ft = _total(f.mse[steady])
                cause = ("the plan-only floor of Table 2's weights is itself above pid-ff's closed loop: "
                         "the MPC's own smoothing, not the loops below it, is the cause"
                         if ft > tot["pid-ff"] else
                         "the plan-only floor is below pid-ff's, so the loops below the MPC cost the rank")
                lines.append(f"  Floor of proposed / mpc-pid over {steady} s: {_g(ft)}; {cause}.")
    if "proposed" in have and "mpc-pid" in have:
        for w in (f"{a:g}-{b:g}" for a, b in sc.windows):
            p, m = _total(have["proposed"].mse[w]), _total(have["mpc-pid"].mse[w])
            lines.append(f"- Same MPC, attitude law only: mpc-pid / proposed over {w} s = {m / p:.3g} "
                         f"(Eq. 27 {'gains' if m > p else 'loses'} a factor {max(m / p, p / m):.3g}).")
    if sc.name == "acrobatic" and "mpc-pid" in ours:
        r, p = ours["mpc-pid"], ours["proposed"]
        if r.status != "ok":
            lines.append(f"- mpc-pid on the loop fails, as the paper reports: {r.status}.")
        elif p.status != "ok":
            lines.append(f"- mpc-pid flies the loop, proposed does not ({p.status}): the paper reports the opposite.")
        else:
            ratio = _total(r.mse.get("4-8")) / _total(p.mse.get("4-8"))
            verdict = ("mpc-pid is clearly worse, as the paper describes" if ratio > 2.0 else
                       "mpc-pid flies the loop about as well as proposed (both realise the MPC's plan), so the "
                       "paper's contrast is not reproduced")
            lines.append(f"- mpc-pid on the loop: MSE 4-8 s {_fmt(r.mse.get('4-8'))} against proposed "
                         f"{_fmt(p.mse.get('4-8'))} (x{ratio:.2g}). The paper reports that mpc-pid fails to track "
                         f"while proposed tracks; here {verdict}.")
    return lines


def reproduce(out, progress=None, seed=0, t_final=None):
    """Fly every scenario (Sec. 4) and write ``out/report.md`` with figures and logs.

    ``progress(total, kinds)`` returns a callable taking a line of text per flight (the CLI's
    progress display); ``kinds`` names, per flight in flying order, what decides the compiled code
    it needs (controller, attitude-only, plan-only), so a display can tell which flights may still
    compile. None runs silently. ``t_final`` (s) cuts every flight short (a check
    of the pipeline, said so at the top of the report; the windows it does not reach have
    no MSE); None flies each scenario as the paper does.
    """
    from dataclasses import replace
    import matplotlib.pyplot as plt

    from .plots import FIGURE_DPI, attitude_figure, trajectory_figure
    out = Path(out)
    scenarios = {name: sc if t_final is None else replace(sc, t_final=min(sc.t_final, float(t_final)))
                 for name, sc in SCENARIOS.items()}
    jobs = [(sc, c, False) for sc in scenarios.values() for c in report_controllers(sc, peers=True)]
    jobs += [(sc, c, True) for sc in scenarios.values() if not sc.attitude_only
             for c in ("proposed", "proposed-tuned")]
    kinds = [f"{c}{' attitude' if sc.attitude_only else ''}{' plan-only' if p else ''}" for sc, c, p in jobs]
    tick = progress(len(jobs), kinds) if progress else (lambda text: None)
    t0 = time.perf_counter()
    results = {}
    for sc, ctrl, plan_only in jobs:
        tick(f"{sc.name}: {ctrl}{' plan-only floor' if plan_only else ''}")
        r = run_scenario(sc, ctrl, seed=seed, plan_only=plan_only)
        results[(sc.name, ctrl, plan_only)] = r
        if r.log is not None and not plan_only:
            r.log.to_csv(out / f"{sc.name}_{ctrl}.csv")
    lines = ["# quadmpc: reproduction of Xu et al., Drones 2023, 7, 557 (Sec. 4)", "",
             "MSE per axis [x, y, z]: position in m^2; for the attitude scenarios the attitude error "
             "(body-frame rotation vector, rad^2). *plan-only floor*: the MSE when the vehicle follows the "
             "MPC's own model exactly, i.e. what the MPC and its weights alone give (`mpc-pid` has the MPC "
             "and weights of `proposed`, so the same floor). `proposed` keeps Table 2's weights; "
             "`proposed-tuned` is ours (docs/design/tuning-and-baselines.md \"Tuned weights\"); `paper-literal` is Eq. (27) as "
             "printed; `robust` is ours, beyond the paper (docs/design/robust.md \"The robust controller\"). Flight logs: "
             "`SCENARIO_CONTROLLER.csv` beside this file.",
             "`indi` is a peer from the state of the art, not in the paper: flatness with incremental nonlinear "
             "dynamic inversion after Tal and Karaman, TCST 2021 (docs/design/indi.md).", ""]
    if importlib.util.find_spec("casadi") is None:
        from .control.nmpc import CASADI_MISSING
        lines += [f"Not flown: `nmpc` and `nmpc-offset`; {CASADI_MISSING}.", ""]
    if t_final is not None:
        lines[1:1] = ["", f"**Quick run: every flight cut to its first {float(t_final):g} s. This checks the "
                      "pipeline and reproduces nothing; run without `--quick` for the paper's tables.**"]
    differ = []
    for sc in scenarios.values():
        ours = {c: results[(sc.name, c, False)] for c in report_controllers(sc, peers=True)}
        floors = {c: results[(sc.name, c, True)] for c in ("proposed", "proposed-tuned")
                  if (sc.name, c, True) in results}
        labels = [f"{a:g}-{b:g}" for a, b in sc.windows]
        table = f"Table {sc.table}: " if sc.table else ""
        lines += [f"## {table}{sc.title}", "",
                  "| controller | source | " + " | ".join(f"{w} s" for w in labels) + " |",
                  "|---|---|" + "---|" * len(labels)]
        for ctrl, rows in sc.paper.items():
            lines.append(f"| {ctrl} | paper | " + " | ".join(_fmt(rows.get(w)) for w in labels) + " |")
        for ctrl, r in ours.items():
            src = "quadmpc" + (" (ours, not in the paper)" if ctrl in EXTRA_CONTROLLERS.get(sc.name, ()) else "")
            if ctrl in PEER_CONTROLLERS:
                note = "nmpc" if ctrl in NMPC_PEERS else ctrl
                src = f"quadmpc (peer, not in the paper: docs/design/{note}.md)"
            status = "" if r.status == "ok" else f" ({r.status})"
            lines.append(f"| {ctrl} | {src}{status} | " + " | ".join(_fmt(r.mse.get(w)) for w in labels) + " |")
        for ctrl, f in floors.items():
            lines.append(f"| {ctrl} | plan-only floor | " + " | ".join(_fmt(f.mse.get(w)) for w in labels) + " |")
        lines.append("")
        if any(w in r.mse and r.mse[w] is None for r in (*ours.values(), *floors.values()) for w in labels):
            lines += [f"`-`: {EMPTY_WINDOW_REASON}.", ""]
        if "proposed-tuned" in ours and "proposed-tuned" in floors and sc.noise.is_zero and sc.force is None:
            t_, f_ = ours["proposed-tuned"], floors["proposed-tuned"]
            w2 = labels[1]
            flown = t_.mse.get(w2) is not None and f_.mse.get(w2) is not None
            if t_.status != "ok" or (flown and np.any(t_.mse[w2] > 2.0 * f_.mse[w2] + 2e-5)):
                lines.append(f"- `proposed-tuned` meets its plan-only floor but the loops below the MPC do not "
                             f"realise its plans ({w2} s: {_fmt(t_.mse.get(w2))} against the floor "
                             f"{_fmt(f_.mse.get(w2))}); an open problem (docs/design/status-against-the-paper.md \"Status against the paper\").")
        lines += _ranking(sc, ours, floors)
        if "robust" in ours and sc.paper.get("proposed"):
            above = cells_above_paper(sc, ours["robust"])
            n = sum(len(v) for v in sc.paper["proposed"].values())
            lines.append(f"- `robust` (ours) against the paper's `proposed`: {n - len(above)} of {n} cells at or below "
                         f"(the paper's 0 counted as <= 1e-6)"
                         + (f"; above: {', '.join(above)} (docs/design/status-against-the-paper.md \"`robust`: the paper's tables, campaigns, RotorPy\")." if above else "."))
        for ctrl in PEER_CONTROLLERS:
            if ctrl in ours and sc.paper.get("proposed"):
                above = cells_above_paper(sc, ours[ctrl])
                n = sum(len(v) for v in sc.paper["proposed"].values())
                lines.append(f"- `{ctrl}` (peer) against the paper's `proposed`: {n - len(above)} of {n} cells at or "
                             f"below (the paper's 0 counted as <= 1e-6)" + (f"; above: {', '.join(above)}." if above else "."))
        lines.append("")
        flown = {c: r for c, r in ours.items() if r.log is not None and len(r.log)}
        fig = attitude_figure(sc, flown) if sc.attitude_only else trajectory_figure(sc, flown)
        png = out / f"{sc.name}.png"
        fig.savefig(png, dpi=FIGURE_DPI)
        plt.close(fig)
        lines += [f"![{sc.name}]({png.name})", ""]
        differ += _differences(sc, ours, floors)
    lines += ["## Where ours and the paper's differ by more than a factor of 2", ""]
    lines += [f"- {d}" for d in differ] or ["- none"]
    lines += ["", f"{len(jobs)} runs in {time.perf_counter() - t0:.0f} s."]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
