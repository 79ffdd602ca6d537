"""The reproduce progress line: says when flights compile, and estimates only from cache-speed flights."""
import io

from quadmpc.cli import Progress
from quadmpc.compilewatch import COMPILING_TEXT, CompileCounter, FlightEta


class FakeRun:
    """A clock and a compile count that fake flights advance."""

    def __init__(self):
        self.t, self.n = 0.0, 0

    def fly(self, seconds, compiles):
        self.t += seconds
        self.n += compiles


def test_eta_comes_only_from_flights_that_compiled_nothing():
    eta = FlightEta(10)
    assert eta.text() == "" and eta.eta() is None
    eta.record(90.0, compiled=True)
    assert eta.eta() is None and COMPILING_TEXT in eta.text()
    eta.record(3.0, compiled=False)
    eta.record(5.0, compiled=False)
    # 7 flights left at the mean cache-speed flight of 4 s; the 90 s compile flight does not enter.
    assert eta.eta() == 4.0 * 7
    assert eta.text() == ", ETA 28 s"
    eta.record(40.0, compiled=True)
    assert COMPILING_TEXT in eta.text()
    eta.record(4.0, compiled=False)
    assert eta.eta() == 4.0 * 5


def test_eta_adds_a_compile_for_each_kind_still_to_fly():
    eta = FlightEta(6, kinds=["a", "a", "a", "b", "b", "a"])
    eta.record(50.0, compiled=True)     # a compiles: 48 s more than a cached flight
    eta.record(2.0, compiled=False)
    # 4 flights left at 2 s, and b (not flown yet) will compile: 4 x 2 + 48
    assert eta.eta() == 4 * 2.0 + 48.0
    eta.record(2.0, compiled=False)
    eta.record(30.0, compiled=True)     # b compiles: its mean extra with a's is (48 + 28) / 2
    assert COMPILING_TEXT in eta.text()
    eta.record(2.0, compiled=False)
    assert eta.new_kinds_left() == 0 and eta.eta() == 1 * 2.0
    warm = FlightEta(3, kinds=["a", "b", "c"])
    warm.record(2.0, compiled=False)    # a warm cache: nothing compiles, nothing is added
    assert warm.eta() == 2 * 2.0


def test_progress_line_says_compiling_then_gives_an_honest_eta():
    run, out = FakeRun(), io.StringIO()
    bar = Progress(6, clock=lambda: run.t, compiles=lambda: run.n, stream=out)
    bar("a: proposed")
    run.fly(100.0, 40)      # the first flight compiles its kernels
    bar("a: pid-ff")
    run.fly(30.0, 5)        # a controller of its own compiles its law
    bar("a: proposed plan-only floor")
    run.fly(2.0, 0)         # cache speed from here on
    bar("b: proposed")
    run.fly(2.0, 0)
    bar("b: pid-ff")
    lines = out.getvalue().splitlines()
    assert lines[0] == "[1/6] a: proposed (0 s elapsed)"
    assert lines[1] == f"[2/6] a: pid-ff (100 s elapsed, {COMPILING_TEXT})"
    assert lines[2] == f"[3/6] a: proposed plan-only floor (130 s elapsed, {COMPILING_TEXT})"
    # 3 flights left (this one included) at 2 s each; extrapolating 132 s over 3 flights would say 132 s.
    assert lines[3] == "[4/6] b: proposed (132 s elapsed, ETA 6 s)"
    assert lines[4] == "[5/6] b: pid-ff (134 s elapsed, ETA 4 s)"


def test_compile_counter_counts_numba_compilations_not_calls():
    import numba

    counter = CompileCounter()
    try:
        @numba.njit(cache=False)
        def twice(x):
            return 2 * x

        assert counter() == 0
        twice(1.0)
        assert counter() == 1
        twice(2.0)                      # the same signature: no compilation
        assert counter() == 1
        twice(3)                        # a new signature (int64) compiles again
        assert counter() == 2
    finally:
        counter.close()
    twice(1j)
    assert counter() == 2               # closed: no longer listening
