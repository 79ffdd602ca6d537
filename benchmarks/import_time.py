"""Whole-process start-up times of quadmpc's entry points (median of repeated runs).

Usage: ``python benchmarks/import_time.py [--repeat N]``. Each command runs in a fresh
interpreter, so this is what a user waits for; ``python -c pass`` is the floor. The numbers
depend on the machine and its load: compare them within one run of this script.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

HEAVY = ("numpy", "numba", "scipy", "matplotlib", "dask", "distributed", "osqp", "daqp", "pandas")

COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "import quadmpc": [sys.executable, "-c", "import quadmpc"],
    "import quadmpc; quadmpc.simulate": [sys.executable, "-c", "import quadmpc; quadmpc.simulate"],
    "quadmpc --help": [sys.executable, "-m", "quadmpc.cli", "--help"],
}


def _median_ms(cmd, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times), min(times), max(times)


def _heavy_modules(code):
    probe = f"import sys\n{code}\nprint(' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))"
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True)
    return out.stdout.strip() or "-"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=21)
    args = p.parse_args(argv)
    script = Path(sys.executable).with_name("quadmpc")
    if script.exists():
        COMMANDS["quadmpc --help (console script)"] = [str(script), "--help"]
    for name, cmd in COMMANDS.items():
        med, lo, hi = _median_ms(cmd, args.repeat)
        print(f"{name:<36} median {med:7.1f} ms  (min {lo:.1f}, max {hi:.1f}, {args.repeat} runs)")
    for code in ("import quadmpc", "import quadmpc; quadmpc.simulate", "import quadmpc.cli"):
        print(f"{code:<36} imports: {_heavy_modules(code)}")


if __name__ == "__main__":
    main()
