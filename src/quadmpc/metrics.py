"""Position-error metrics of Tables 3-7: per-axis MSE over time windows, RMSE, max error."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["window_mse", "parse_windows", "format_window", "TrackingMetrics", "tracking_metrics",
           "MIN_WINDOW_SAMPLES", "EMPTY_WINDOW_REASON", "NO_SAMPLE_REASON", "EMPTY_WINDOW_NOTE"]

MIN_WINDOW_SAMPLES = 2
"""A window's MSE needs at least this many samples of the flight inside it (docs/design/results-and-output.md
"Windows without data"): one sample is one instant, the start state or the edge a window
shares with the previous one, not a mean over the window."""

EMPTY_WINDOW_REASON = "the flight flew fewer than two samples of this window"
"""Why a window has no MSE (None in Python, ``null`` in JSON, ``-`` in tables)."""

EMPTY_WINDOW_NOTE = f"- : {EMPTY_WINDOW_REASON}"
"""The footnote of a table that shows ``-`` for a window without MSE."""

NO_SAMPLE_REASON = "the flight flew no sample"
"""Why a flight's RMSE and max error are not numbers (NaN in Python, ``null`` in JSON)."""


def parse_windows(text):
    """``"0-10,10-20"`` -> ``[(0.0, 10.0), (10.0, 20.0)]``; ValueError names a bad window."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            a, b = (float(s) for s in part.split("-"))
        except ValueError:
            raise ValueError(f"window '{part}': expected START-END in seconds, e.g. 0-10") from None
        if not (np.isfinite(a) and np.isfinite(b) and b > a >= 0):
            raise ValueError(f"window '{part}': need 0 <= START < END")
        out.append((a, b))
    if not out:
        raise ValueError("no windows given")
    return out


def format_window(w):
    """``(0.0, 10.0)`` -> ``"0-10"``, as the paper writes its table headers."""
    return "-".join(f"{v:g}" for v in w)


def window_mse(t, err, t0, t1):
    """Per-axis mean of ``err**2`` over samples with ``t0 <= t <= t1`` (m^2), or None when
    fewer than :data:`MIN_WINDOW_SAMPLES` samples lie in the window (the flight did not fly it)."""
    t = np.asarray(t)
    sel = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    if np.count_nonzero(sel) < MIN_WINDOW_SAMPLES:
        return None
    return np.mean(np.asarray(err)[sel] ** 2, axis=0)


@dataclass(frozen=True)
class TrackingMetrics:
    """Per-axis position tracking errors.

    Attributes
    ----------
    mse : dict window-label -> (3,) m^2, or None where the flight flew fewer than
        :data:`MIN_WINDOW_SAMPLES` samples of the window
    rmse : (3,) m, over the whole flight (NaN without a sample)
    max_error : (3,) m, over the whole flight (NaN without a sample)
    """

    mse: dict
    rmse: np.ndarray
    max_error: np.ndarray


def tracking_metrics(t, p, p_ref, windows):
    """MSE over each window, RMSE and max ``|error|`` over all samples, per axis [x, y, z]."""
    err = np.asarray(p, dtype=float) - np.asarray(p_ref, dtype=float)
    mse = {format_window(w): window_mse(t, err, *w) for w in windows}
    if len(err) == 0:           # lost at t = 0: no sample
        nan = np.full(err.shape[1] if err.ndim == 2 else 3, np.nan)
        return TrackingMetrics(mse, nan, nan.copy())
    return TrackingMetrics(mse, np.sqrt(np.mean(err ** 2, axis=0)), np.max(np.abs(err), axis=0))
