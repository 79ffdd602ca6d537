"""The compiled state derivative with and without the aerodynamics: ns per call in a compiled loop
of 20 000 calls, the fastest of 60 (docs/design/air.md section 4). Run without nice on a quiet
machine; it takes a few seconds after compilation.

    python benchmarks/air_derivative.py
"""
import time

import numpy as np
from numba import njit

from quadmpc.plant import _deriv, aero_constants, make_state, plant_constants
from quadmpc.vehicle import HUMMINGBIRD


@njit
def _loop_on(x, n, f, pc, out, wind, ac):
    s = 0.0
    for _ in range(n):
        x[3] += 1e-9
        _deriv(x, x[13:17], f, f, pc, out, wind, ac)
        s += out[5]
    return s


@njit
def _loop_off(x, n, f, pc, out):
    s = 0.0
    for _ in range(n):
        x[3] += 1e-9
        _deriv(x, x[13:17], f, f, pc, out)
        s += out[5]
    return s


def main(n=20000, repeats=60):
    pc, ac = plant_constants(HUMMINGBIRD), aero_constants(HUMMINGBIRD)
    x = make_state(v=(3, 1, 0), w=(0.5, 0.2, 0.1), vehicle=HUMMINGBIRD)
    f, out, wind = np.zeros(3), np.zeros(17), np.ones(3)
    args = (pc, out)
    _loop_on(x, 10, f, *args, wind, ac)
    _loop_off(x, 10, f, *args)
    off, on = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _loop_off(x, n, f, *args)
        t1 = time.perf_counter()
        _loop_on(x, n, f, *args, wind, ac)
        t2 = time.perf_counter()
        off.append((t1 - t0) / n * 1e9)
        on.append((t2 - t1) / n * 1e9)
    print(f"derivative: rigid {min(off):.0f} ns, with aerodynamics {min(on):.0f} ns "
          f"(the aerodynamics {min(on) - min(off):.0f} ns)")


if __name__ == "__main__":
    main()
