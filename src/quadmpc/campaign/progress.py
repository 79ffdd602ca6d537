"""A text progress bar for campaigns: counts, throughput and ETA."""
from __future__ import annotations

import math
import sys
import time

__all__ = ["ProgressBar"]


def format_duration(s):
    """``s`` seconds as "1m05s" or "2h03m"; "--" for None or non-finite."""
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
                f"  {(60 * rate if rate else 0):.1f}/min  elapsed {format_duration(elapsed)}  ETA {format_duration(eta)}")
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
