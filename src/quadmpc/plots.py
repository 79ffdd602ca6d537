"""Figures in the manner of the paper's Figs. 3-6, 8 and 9 (matplotlib).

Each function returns the :class:`matplotlib.figure.Figure`; the caller saves it (at
:data:`FIGURE_DPI`) and closes it. No backend is chosen here: that is the application's
choice (the CLI uses Agg).
"""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

__all__ = ["trajectory_figure", "attitude_figure", "FIGURE_DPI"]

FIGURE_DPI = 90
"""Resolution (dots per inch) at which the CLI and the report save these figures."""

_AXES = ("x", "y", "z")
_COLORS = {"proposed": "tab:red", "proposed-tuned": "tab:purple", "paper-literal": "tab:orange",
           "mpc-pid": "tab:green", "pid-ff": "black"}


def _series(ax, t, ys, labels, style="-", color=None, lw=1.2):
    for y, lab, c in zip(ys.T, labels, ("tab:blue", "tab:orange", "tab:green")):
        ax.plot(t, y, style, color=color or c, lw=lw, label=lab)


def trajectory_figure(scenario, results):
    """(a) 3D path of every controller against the waypoints; (b)-(f) position, velocity,
    acceleration, attitude and body rates of ``proposed``, actual against desired (each
    panel's title names the controller of its "actual" lines).

    Parameters
    ----------
    scenario : Scenario
    results : dict
        Controller name -> :class:`~quadmpc.scenarios.RunResult` with a flight log.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = plt.figure(figsize=(15, 9))
    fig.suptitle(f"{scenario.title}")
    ax3 = fig.add_subplot(2, 3, 1, projection="3d")
    main = results.get("proposed") or next(iter(results.values()))
    L = main.log
    ref = L.reference_position()
    ax3.plot(*ref.T, "b-", lw=1.0, label="waypoints")
    for name, r in results.items():
        P = r.log.position()
        ax3.plot(*P.T, color=_COLORS.get(name), lw=1.0, ls="--" if name == "pid-ff" else "-", label=name)
    lo, hi = np.nanmin(ref, axis=0) - 1.0, np.nanmax(ref, axis=0) + 1.0  # a diverged run must not hide the rest
    ax3.set_xlim(lo[0], hi[0]), ax3.set_ylim(lo[1], hi[1]), ax3.set_zlim(lo[2], hi[2])
    ax3.set_xlabel("x (m)"), ax3.set_ylabel("y (m)"), ax3.set_zlabel("z (m)")
    ax3.set_title("(a) path")
    ax3.legend(fontsize=7)
    t = L.t
    panels = [
        ("(b) position (m)", L.position(), ref, ("x", "y", "z")),
        ("(c) velocity (m/s)", L[["vx", "vy", "vz"]], L[["vx_des", "vy_des", "vz_des"]], ("vx", "vy", "vz")),
        ("(d) acceleration (m/s$^2$)", L[["ax", "ay", "az"]], L[["ax_des", "ay_des", "az_des"]], ("ax", "ay", "az")),
        ("(e) attitude (rad)", L[["roll", "pitch", "yaw"]], L[["roll_des", "pitch_des", "yaw_des"]],
         ("roll", "pitch", "yaw")),
        ("(f) body rate (rad/s)", L[["wx", "wy", "wz"]], L[["wx_des", "wy_des", "wz_des"]], ("wx", "wy", "wz")),
    ]
    for i, (title, act, des, labels) in enumerate(panels):
        ax = fig.add_subplot(2, 3, i + 2)
        for y, d, lab, c in zip(act.T, des.T, labels, ("tab:blue", "tab:orange", "tab:green")):
            ax.plot(t, d, "-", color=c, lw=3.0, alpha=0.35, label=f"{lab} desired")
            ax.plot(t, y, "--", color=c, lw=1.1, label=f"{lab} actual")
        ax.set_title(f"{title}; actual: {main.controller}")   # above the axes: no legend covers it
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def attitude_figure(scenario, results):
    """Figs. 3-4: attitude and body rates of each controller, actual against desired.

    Parameters
    ----------
    scenario : Scenario
    results : dict or RunResult
        Controller name -> :class:`~quadmpc.scenarios.RunResult` with a flight log, or one result.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not isinstance(results, dict):
        results = {getattr(results, "controller", "proposed"): results}
    first = next(iter(results.values())).log
    t = first.t
    fig, axes = plt.subplots(2, 3, figsize=(14, 7), sharex=True)
    fig.suptitle(scenario.title)
    rows = ((("roll", "roll_des"), ("pitch", "pitch_des"), ("yaw", "yaw_des")),
            (("wx", "wx_des"), ("wy", "wy_des"), ("wz", "wz_des")))
    for i, row in enumerate(rows):
        for k, (a, d) in enumerate(row):
            ax = axes[i, k]
            ax.plot(t, first[d], "b-", lw=2, label="desired")
            for name, r in results.items():
                ax.plot(r.log.t, r.log[a], "--", color=_COLORS.get(name, "tab:red"), lw=1, label=f"actual ({name})")
            ax.set_ylabel(f"{a} ({'rad' if i == 0 else 'rad/s'})")
            if i == 1:
                ax.set_xlabel("t (s)")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
