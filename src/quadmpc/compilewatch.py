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

    ``record(seconds, compiled, kind)`` adds a finished flight: its wall time, whether numba
    compiled anything during it, and its kind (what decides the compiled code it needs, e.g. the
    controller; None if unknown). ``kinds`` (optional, one per flight in flying order) tells which
    kinds are still to come. :meth:`eta` is the mean time of the flights that compiled nothing
    times the flights left, plus, once this run has compiled, the mean extra time of a compiling
    flight for each kind still to come that has not flown yet; None while no flight has run from
    the cache.
    """

    def __init__(self, total, kinds=None):
        self.total = max(int(total), 1)
        self.kinds = list(kinds) if kinds is not None else None
        self.done = 0
        self._cached_seconds = 0.0
        self._cached_flights = 0
        self._compiled_seconds = []
        self._seen = set()
        self._last_compiled = False

    def record(self, seconds, compiled, kind=None):
        self.done += 1
        self._last_compiled = bool(compiled)
        self._seen.add(kind if kind is not None or self.kinds is None else self.kinds[self.done - 1])
        if compiled:
            self._compiled_seconds.append(float(seconds))
        else:
            self._cached_seconds += float(seconds)
            self._cached_flights += 1

    def new_kinds_left(self):
        """The kinds of the flights still to come that have not flown yet (0 without ``kinds``)."""
        if self.kinds is None:
            return 0
        return len(set(self.kinds[self.done:]) - self._seen)

    def eta(self):
        if not self._cached_flights:
            return None
        mean = self._cached_seconds / self._cached_flights
        extra = (sum(max(s - mean, 0.0) for s in self._compiled_seconds) / len(self._compiled_seconds)
                 if self._compiled_seconds else 0.0)
        return mean * (self.total - self.done) + extra * self.new_kinds_left()

    def text(self):
        """``", ETA 12 s"``, ``", compiling the kernels ..."`` or ``""`` (nothing finished yet)."""
        if self.done == 0:
            return ""
        if self._last_compiled or self._cached_flights == 0:
            return ", " + COMPILING_TEXT
        return f", ETA {self.eta():.0f} s"
