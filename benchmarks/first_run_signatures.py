"""What a first ``quadmpc reproduce --quick`` compiles: every signature and its compile CPU time.

Usage::

    NUMBA_CACHE_DIR=$(mktemp -d) /usr/bin/time -v python benchmarks/first_run_signatures.py OUT_DIR OUT.json

Runs ``quadmpc reproduce --quick --out OUT_DIR --quiet`` in this process (with an empty
``NUMBA_CACHE_DIR`` that is a cold start, without touching the tree's cache), then writes to
OUT.json each live numba dispatcher of the package (found through ``gc``, so kernels built in
factories count too) with its compiled signatures, and each dispatcher's own compile CPU time
(its callees' excluded) from numba's ``numba:compile`` events. Compare two source trees with
runs started together, so both meet the same load (docs/design/first-run.md).
"""
import gc
import json
import sys
import time

from numba.core import event
from numba.core.registry import CPUDispatcher

from quadmpc.cli import main

TIMES, STACK = {}, []


class _CompileTimes(event.Listener):
    def on_start(self, ev):
        STACK.append([ev.data["dispatcher"], time.process_time(), 0.0])

    def on_end(self, ev):
        d, t0, child = STACK.pop()
        dt = time.process_time() - t0
        key = f"{getattr(d, '__module__', '?')}.{getattr(d, '__qualname__', type(d).__name__)}"
        TIMES[key] = TIMES.get(key, 0.0) + dt - child
        if STACK:
            STACK[-1][2] += dt


if __name__ == "__main__":
    out_dir, out_json = sys.argv[1:3]
    event.register("numba:compile", _CompileTimes())
    rc = main(["reproduce", "--quick", "--out", out_dir, "--quiet"])
    rows = sorted((f"{obj.__module__}.{obj.__qualname__}", [str(s) for s in obj.signatures])
                  for obj in gc.get_objects()
                  if isinstance(obj, CPUDispatcher) and str(getattr(obj, "__module__", "")).startswith("quadmpc")
                  and obj.signatures)
    with open(out_json, "w") as f:
        json.dump({"rc": rc, "compile_cpu_s": TIMES, "dispatchers": rows}, f, indent=1)
    n = sum(len(s) for _, s in rows)
    print(f"{len(rows)} dispatchers, {n} signatures, {sum(TIMES.values()):.1f} s of compile CPU", file=sys.stderr)
