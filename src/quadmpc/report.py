"""``quadmpc reproduce``: every scenario, the paper's numbers beside ours, in report.md."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .scenarios import SCENARIOS, run_scenario

__all__ = ["reproduce", "REPORT_CONTROLLERS"]

REPORT_CONTROLLERS = ("proposed", "proposed-tuned", "paper-literal")
"""Controllers quadmpc has today; the baselines pid-ff and mpc-pid come with issue 4."""


def _fmt(v):
    if v is None:
        return "-"
    return "[" + ", ".join(f"{x:.3g}" for x in v) + "]"


def _ratio_notes(sc, ours, paper_rows):
    notes = []
    for ctrl, rows in paper_rows.items():
        r = ours.get(ctrl)
        if r is None or r.status != "ok":
            continue
        for w, pv in rows.items():
            ov = r.mse.get(w)
            if ov is None:
                continue
            for axis, p_, o_ in zip("xyz", pv, ov):
                if p_ == 0 and o_ < 1e-6:
                    continue
                ratio = o_ / p_ if p_ > 0 else np.inf
                if not (0.5 <= ratio <= 2.0):
                    notes.append(f"Table {sc.table}, {ctrl}, {w} s, {axis}: ours {o_:.3g} vs paper {p_:.3g} "
                                 f"(x{ratio:.3g})")
    return notes


def reproduce(out, progress=print):
    """Run every scenario with the controllers quadmpc has and write ``out/report.md``."""
    from .plots import attitude_figure, trajectory_figure
    out = Path(out)
    t0 = time.perf_counter()
    lines = ["# quadmpc: reproduction of Xu et al., Drones 2023, 7, 557 (Sec. 4)", "",
             "MSE of position per axis [x, y, z] in m^2 (attitude scenarios: attitude error, rad^2, "
             "roll/pitch/yaw axes of the body-frame error vector). 'plan-only' is the floor the "
             "MPC and its weights give when the vehicle follows the MPC's own model exactly.", "",
             "Baselines `pid-ff` and `mpc-pid` are not implemented yet (issue 4): their rows show the "
             "paper's numbers only.", ""]
    differ = []
    for sc in SCENARIOS.values():
        progress(f"{sc.name}: flying {', '.join(REPORT_CONTROLLERS)} ...")
        ours = {}
        for ctrl in REPORT_CONTROLLERS:
            ours[ctrl] = run_scenario(sc, ctrl)
            ours[ctrl].log.to_csv(out / f"{sc.name}_{ctrl}.csv")
        labels = [f"{a:g}-{b:g}" for a, b in sc.windows]
        lines += [f"## {sc.title}", "", "| controller | source | " + " | ".join(f"{w} s" for w in labels) + " |",
                  "|---|---|" + "---|" * len(labels)]
        for ctrl, rows in sc.paper.items():
            lines.append(f"| {ctrl} | paper | " + " | ".join(_fmt(rows.get(w)) for w in labels) + " |")
        for ctrl, r in ours.items():
            cells = " | ".join(_fmt(r.mse.get(w)) for w in labels)
            status = "" if r.status == "ok" else f" ({r.status})"
            lines.append(f"| {ctrl} | quadmpc{status} | {cells} |")
        if not sc.attitude_only:
            for ctrl in ("proposed", "proposed-tuned"):
                p = run_scenario(sc, ctrl, plan_only=True)
                lines.append(f"| {ctrl} | plan-only floor | " + " | ".join(_fmt(p.mse.get(w)) for w in labels) + " |")
        lines.append("")
        if sc.attitude_only:
            fig = attitude_figure(sc, ours["proposed"], out / f"{sc.name}.png")
        else:
            fig = trajectory_figure(sc, ours, out / f"{sc.name}.png")
        lines += [f"![{sc.name}]({fig.name})", ""]
        differ += _ratio_notes(sc, ours, sc.paper)
    lines += ["## Where ours and the paper's differ by more than a factor of 2", ""]
    lines += [f"- {d}" for d in differ] or ["- none"]
    lines += ["", "Likely reasons, per docs/design.md: Table 2's G2 on snap increments smooths fast "
              "references (the plan-only floor shows how much of the error is the MPC's own); the "
              "paper's transients depend on its unpublished motor and initial-state handling.", "",
              f"Run time: {time.perf_counter() - t0:.0f} s."]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
