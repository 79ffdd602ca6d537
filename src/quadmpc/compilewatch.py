"""Numba compiling on first use, seen from a progress display.

A first flight in a fresh tree compiles its kernels (numba's file cache is empty); every later
flight loads them from that cache. A flight-rate ETA extrapolated from compile-dominated flights
is wrong by the compile time, so :class:`FlightEta` estimates the remaining time only from
flights that compiled nothing, and says "compiling" while there is none yet.
:class:`CompileCounter` counts numba's compilations (cache misses; loading from the cache is not
one) through numba's own event API (``numba:compile``). docs/design/first-run.md.
"""
from __future__ import annotations

__all__ = ["COMPILING_TEXT", "CompileCounter", "FlightEta"]

COMPILING_TEXT = "compiling the kernels (first run, cached after)"
"""What the progress line says instead of an ETA while flights compile."""


class CompileCounter:
    """The number of numba compilations (cache misses) since construction, as ``counter()``.

    Nested compilations (a kernel compiling the functions it calls) count each. Registers a
    listener for numba's ``numba:compile`` event; :meth:`close` removes it. Without numba it
    counts nothing.
    """

    def __init__(self):
        self.count = 0
        self._listener = None
        try:
            from numba.core import event
        except ImportError:  # pragma: no cover - numba is a dependency
            return
        counter = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                counter.count += 1

            def on_end(self, ev):
                pass

        self._event = event
        self._listener = _Listener()
        event.register("numba:compile", self._listener)

    def __call__(self):
        return self.count

    def close(self):
        if self._listener is not None:
            self._event.unregister("numba:compile", self._listener)
            self._listener = None


class FlightEta:
    """Remaining time of ``total`` flights from the flights done so far, honest about compiling.

    ``record(seconds, compiled)`` adds a finished flight: its wall time and whether numba compiled
    anything during it. :meth:`eta` is the mean time of the flights that compiled nothing times
    the flights left, or None while every finished flight compiled (or none has finished).
    :meth:`compiling` is True when the last finished flight compiled: the next ones may too.
    """

    def __init__(self, total):
        self.total = max(int(total), 1)
        self.done = 0
        self._cached_seconds = 0.0
        self._cached_flights = 0
        self._last_compiled = False

    def record(self, seconds, compiled):
        self.done += 1
        self._last_compiled = bool(compiled)
        if not compiled:
            self._cached_seconds += float(seconds)
            self._cached_flights += 1

    def compiling(self):
        return self._last_compiled

    def eta(self):
        if not self._cached_flights:
            return None
        return self._cached_seconds / self._cached_flights * (self.total - self.done)

    def text(self):
        """``", ETA 12 s"``, ``", compiling the kernels ..."`` or ``""`` (nothing finished yet)."""
        if self.done == 0:
            return ""
        if self._last_compiled or self._cached_flights == 0:
            return ", " + COMPILING_TEXT
        return f", ETA {self.eta():.0f} s"
