"""The campaign's figures: the MSE distributions and the success rate against the force.

Each function returns a :class:`matplotlib.figure.Figure` (no pyplot, so no global backend
state); the caller saves it.
"""
from __future__ import annotations

import numpy as np

from .draws import AXES
from .store import mse_column

__all__ = ["mse_distribution_figure", "success_vs_force_figure"]

_COLORS = ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple", "black")
"""One colour per controller, in campaign order."""


def mse_distribution_figure(rows, labels, controllers, title, units="m^2"):
    """The empirical CDF of the MSE of the successful flights, per window and axis.

    Parameters
    ----------
    rows : list of dict
        Store rows (:func:`~quadmpc.campaign.row_columns`).
    labels : sequence of str
        The MSE windows ("0-8", ...), one row of panels each.
    controllers : sequence of str
        One curve each.
    title : str
    units : str
        Of the MSE: "m^2" (position) or "rad^2" (attitude scenarios).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend state
    from matplotlib.ticker import NullFormatter
    colors = _COLORS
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
    return fig


def success_vs_force_figure(rows, controllers, title):
    """The success rate (%) of each controller against the external force magnitude (N),
    in 8 bins from 0 to the largest force drawn.

    Parameters
    ----------
    rows : list of dict
        Store rows (:func:`~quadmpc.campaign.row_columns`).
    controllers : sequence of str
        One curve each.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure  # no pyplot: no global backend state
    colors = _COLORS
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
    return fig
