"""The arena's report: DIR/arena.md, its tables and figures (PNG, matplotlib)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_markdown", "format_tables"]


def _f(x, fmt="{:.3g}"):
    return "-" if x is None else fmt.format(x)


def _bracket(r):
    if "skipped" in r:
        return "skipped"
    if r.get("above") is not None:
        return f"> {r['above']:.3g}"
    if r.get("below") is not None:
        return f"< {r['below']:.3g}"
    return f"{r['lo']:.3g} - {r['hi']:.3g}"


def format_tables(result):
    """The report's Markdown tables as a list of lines."""
    lines = ["| cell | controller | success | RMS p50 (m) | RMS p99 (m) | plan ms p50 / p99 | step ms p50 / p99 "
             "| solver failures |", "|---|---|---|---|---|---|---|---|"]
    for cell in result["cells"]:
        for c, s in cell["controllers"].items():
            rate = "-" if s["success_rate"] is None else f"{s['ok']}/{s['trials']}"
            lines.append(f"| {cell['id']} | {c} | {rate} | {_f(s['rms_steady_m']['p50'])} | "
                         f"{_f(s['rms_steady_m']['p99'])} | {_f(s['plan_ms']['p50'])} / {_f(s['plan_ms']['p99'])} | "
                         f"{_f(s['step_ms']['p50'])} / {_f(s['step_ms']['p99'])} | {s['solver_failures']} |")
    out = lines
    for title, key in (("Failure intensity (success below 90 %), bracket [succeeds, fails]", "failure_intensity"),
                       ("Delay margin (s): the largest delay flown without a failure, bracket", "delay_margin_s")):
        table = result.get(key) or {}
        if not table:
            continue
        ctrls = result["controllers"]
        out += ["", f"### {title}", "", "| kind | " + " | ".join(ctrls) + " |", "|---|" + "---|" * len(ctrls)]
        for kind, per in table.items():
            out.append(f"| {kind} | " + " | ".join(_bracket(per[c]) if c in per else "-" for c in ctrls) + " |")
    return out


def write_markdown(result, out, figures=True):
    """Write ``out/arena.md`` (and its figures, unless ``figures`` is False)."""
    out = Path(out)
    lines = ["# Arena", "", f"World: {result['world']}; {result['trials']} trials per cell; controllers: "
             f"{', '.join(result['controllers'])}; envelope {result['envelope_m']} m.",
             f"RMS: of the position error over the steady part ({result['steady_part']}), successful trials only.",
             f"Flights flown by this run: {result['flights_flown']}; already stored: "
             f"{result['flights_already_stored']}; wall time {result['wall_s']:.0f} s.", "",
             "## Experiments", ""]
    lines += [f"- `{k}`: {v}" for k, v in result["experiments"].items()]
    if result["skipped"]:
        lines += ["", "## Not flown", ""]
        lines += [f"- {s['cell']['id']}: {s['reason']}" for s in result["skipped"]]
    lines += ["", "## Cells", ""] + format_tables(result)
    if figures and result["cells"]:
        paths = _figures(result, out)
        lines += ["", "## Figures", ""] + [f"![{k}]({p.name})" for k, p in paths.items()]
    (out / "arena.md").write_text("\n".join(lines) + "\n")


def _figures(result, out):
    import matplotlib
    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ctrls = result["controllers"]
    cells = result["cells"]
    paths = {}
    succ = np.array([[c["controllers"][k]["success_rate"] if c["controllers"][k]["success_rate"] is not None
                      else np.nan for k in ctrls] for c in cells])
    rms = np.array([[c["controllers"][k]["rms_steady_m"]["p50"] if c["controllers"][k]["rms_steady_m"]["p50"]
                     is not None else np.nan for k in ctrls] for c in cells])
    for name, data, label, cmap in (("arena_success", succ, "success rate", "RdYlGn"),
                                    ("arena_rms_p50", np.log10(np.maximum(rms, 1e-6)), "log10 RMS p50 (m)",
                                     "viridis")):
        fig, ax = plt.subplots(figsize=(2 + 1.1 * len(ctrls), 1.5 + 0.22 * len(cells)))
        im = ax.imshow(data, aspect="auto", cmap=cmap, interpolation="nearest")
        ax.set_xticks(range(len(ctrls)), ctrls, rotation=30, ha="right")
        ax.set_yticks(range(len(cells)), [c["id"] for c in cells], fontsize=6)
        fig.colorbar(im, ax=ax, label=label)
        fig.tight_layout()
        p = out / f"{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths[name] = p
    table = {**(result.get("failure_intensity") or {}), **(result.get("delay_margin_s") or {})}
    if table:
        kinds = list(table)
        fig, ax = plt.subplots(figsize=(1.5 + 0.9 * len(kinds), 3.5))
        w = 0.8 / max(1, len(ctrls))
        for j, c in enumerate(ctrls):
            vals = []
            for k in kinds:
                r = table[k].get(c, {})
                top = r.get("range", [0, 1])[1] or 1.0
                v = r.get("threshold")
                if v is None:
                    v = r.get("above", r.get("below", np.nan)) if "skipped" not in r else np.nan
                vals.append(v / top if v is not None else np.nan)
            ax.bar(np.arange(len(kinds)) + j * w, vals, w, label=c)
        ax.set_xticks(np.arange(len(kinds)) + 0.4 - w / 2, kinds, rotation=30, ha="right")
        ax.set_ylabel("failure intensity / search range")
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / "arena_failure_intensity.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths["arena_failure_intensity"] = p
    return paths
