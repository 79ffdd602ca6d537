"""Wall time of a closed-loop flight: the compiled loop against the Python loop.

Run with ``python benchmarks/closed_loop.py [--repeat 5] [--t-final 20]``. The
``proposed`` controller flies the ``aggressive`` scenario (Eq. 45, PAPER vehicle,
1 ms RK4, 200 Hz attitude level, 20 Hz MPC) through
:func:`quadmpc.sim.compiled.simulate_compiled` (``SimConfig(fast_loop=True)``, the default)
and through the Python loop of :func:`quadmpc.sim.simulate` (``fast_loop=False``),
after a short warm-up flight that compiles or loads the numba kernels (its time is
printed separately). Printed per loop, over ``--repeat`` flights: the median and the
fastest ``FlightResult.wall_time`` (the loop itself: the reference table and the plant
set-up are outside it, as in ``simulate``) and the real-time factor, simulated seconds
per wall-clock second, of the median. The 1-minute load average is printed before and
after: the machine is shared, and a busy neighbour slows every number here.

Not a test: timings depend on the machine and its load. The requirement: a 20 s flight in
at most 0.2 s, a real-time factor of 100 or more (``quadmpc bench`` reports it for every
registered controller).
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from quadmpc.scenarios import run_scenario
from quadmpc.sim import SimConfig


def _flights(t_final, fast_loop, repeat):
    """``repeat`` flights; returns their wall times (s), checking each one flew."""
    walls = []
    for _ in range(repeat):
        r = run_scenario("aggressive", "proposed", config=SimConfig(t_final=t_final, fast_loop=fast_loop))
        if r.status != "ok":
            raise RuntimeError(f"benchmark flight failed: {r.status}")
        walls.append(r.wall_time)
    return np.array(walls)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="flights per loop (default 5)")
    parser.add_argument("--t-final", type=float, default=20.0, help="flight length, s (default 20)")
    args = parser.parse_args(argv)

    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    _flights(0.2, True, 1)  # compiles (or loads from the numba cache) every kernel
    warm = time.perf_counter() - t0
    rows = [("compiled loop", _flights(args.t_final, True, args.repeat)),
            ("python loop", _flights(args.t_final, False, args.repeat))]
    load1 = os.getloadavg()[0]

    print(f"aggressive, proposed, {args.t_final:g} s flight, {args.repeat} flights per loop "
          f"(warm-up incl. compilation: {warm:.1f} s; load average {load0:.2f} -> {load1:.2f}, "
          f"{os.cpu_count()} CPUs)")
    print(f"{'loop':<16}{'median s':>10}{'min s':>9}{'real-time x':>13}")
    for name, walls in rows:
        med = float(np.median(walls))
        print(f"{name:<16}{med:>10.3f}{walls.min():>9.3f}{args.t_final / med:>13.0f}")
    speedup = np.median(rows[1][1]) / np.median(rows[0][1])
    print(f"speed-up of the compiled loop: {speedup:.1f}x")


if __name__ == "__main__":
    main()
