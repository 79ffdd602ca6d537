"""Where a vector step of ``quadmpc/Track-v0`` goes: the compiled call on one thread and on every
thread, wall and CPU time per world, then the Python around it (docs/design/gymnasium.md "Vector
environment: batched state").

    python benchmarks/gym_vector_threads.py [NUM_ENVS]
    NUMBA_THREADING_LAYER=omp python benchmarks/gym_vector_threads.py        # another layer

Prints, per configuration, the fastest of 7 interleaved repeats of 10 calls from step 0 (hover
actions, ``motors``, 200 Hz, RK4 at 1 kHz): wall and process CPU time per world-step (us), and the
load average. CPU time above wall time means several threads ran; CPU time per world above the
one-thread figure is work the threads added (spinning, contention). First, a probe of what the
machine gives two threads now: a loop of sines in one range and in two ranges of half its length
(wall time halves on two free cores)."""
from __future__ import annotations

import os
import sys
import time

import numpy as np


def probe():
    """(wall s, CPU s) of the same work in one range and in two (numba prange)."""
    import numba

    @numba.njit(parallel=True)
    def work(n, ranges):
        out = np.zeros(ranges)
        for r in numba.prange(ranges):
            s = 0.0
            for i in range(n):
                s += np.sin(i * 1e-3 + r)
            out[r] = s
        return out

    work(10, 2)
    out = []
    for ranges in (1, 2):
        t0, c0 = time.perf_counter(), time.process_time()
        work(20_000_000 // ranges, ranges)
        out.append((time.perf_counter() - t0, time.process_time() - c0))
    return out


def main(n=1024):
    import gymnasium
    import numba

    (w1, c1), (w2, c2) = probe()
    print(f"probe: one range {w1:.3f} s wall ({c1:.3f} CPU), two ranges {w2:.3f} s wall ({c2:.3f} CPU)")

    import quadmpc.gym as qg
    from quadmpc.gym import _kernel as K

    vec = gymnasium.make_vec(qg.ENV_IDS[0], num_envs=n, vectorization_mode="vector_entry_point", parallel=True)
    raw = vec.unwrapped
    raw.reset(seed=0)
    w0 = raw.worlds[0]
    hover = w0.normalize_action(w0.state[13:17])
    A = np.ascontiguousarray(np.tile(hover, (n, 1)), dtype=np.float64)
    on, codes = np.ones(n, bool), np.zeros(n, np.int64)
    threads = numba.get_num_threads()

    def kernel(fn, chunks):
        def run():
            ks = np.zeros(n, np.int64)
            for _ in range(10):
                fn(A, ks, on, codes, raw.kernel_box, chunks)
        return run, 10 * n

    def vector_step():
        for _ in range(10):
            raw.step(A)

    def infos():
        for _ in range(10):
            raw._infos(on)

    runs = {"step_worlds, one thread": kernel(K.step_worlds_serial, 1),
            f"step_worlds, {threads} threads": kernel(K.step_worlds, threads),
            "QuadrotorVectorEnv.step": (vector_step, 10 * n), "its info dict": (infos, 10 * n)}
    for run, _ in runs.values():
        run()                               # compiles
    best = {name: (np.inf, np.inf) for name in runs}
    for _ in range(7):
        for name, (run, count) in runs.items():
            if name == "QuadrotorVectorEnv.step":
                raw.reset(seed=0)
            t0, c0 = time.perf_counter(), time.process_time()
            run()
            wall, cpu = (time.perf_counter() - t0) / count, (time.process_time() - c0) / count
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
    print(f"{n} worlds, threading layer {numba.threading_layer()}, {threads} threads")
    for name, (wall, cpu) in best.items():
        print(f"  {name}: {1e6 * wall:.2f} us wall, {1e6 * cpu:.2f} us CPU per world")
    print(f"  load average {os.getloadavg()[0]:.1f}")
    vec.close()


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1024)
