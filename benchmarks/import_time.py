"""Whole-process start-up times of quadmpc's entry points (median of repeated runs).

Usage::

    python benchmarks/import_time.py [--repeat N] [--baseline SRC]

Each command runs in a fresh interpreter, so this is what a user waits for; ``python -c pass``
is the floor. ``--baseline SRC`` also times another source tree of quadmpc (its ``src``
folder, e.g. ``git archive <commit> | tar -x -C /tmp/base`` then ``/tmp/base/src``), run
for run interleaved with this one, so both see the same machine load. The numbers depend on
the machine and its load: compare them within one run of this script.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

HEAVY = ("numpy", "numba", "scipy", "matplotlib", "dask", "distributed", "osqp", "daqp", "pandas")

COMMANDS = {
    "python -c pass": "pass",
    "import quadmpc": "import quadmpc",
    "import quadmpc; quadmpc.simulate": "import quadmpc; quadmpc.simulate",
    "quadmpc --help": "import sys; sys.argv = ['quadmpc', '--help']; from quadmpc.cli import main; main()",
    "quadmpc scenarios": "import sys; from quadmpc.cli import main; sys.exit(main(['scenarios']))",
}

PROBES = {
    "import quadmpc": "import quadmpc",
    "import quadmpc; quadmpc.simulate": "import quadmpc; quadmpc.simulate",
    "quadmpc --help": "import contextlib, io\nfrom quadmpc.cli import main\n"
                      "with contextlib.redirect_stdout(io.StringIO()):\n    try:\n        main(['--help'])\n"
                      "    except SystemExit:\n        pass",
    "quadmpc scenarios": "import contextlib, io\nfrom quadmpc.cli import main\n"
                         "with contextlib.redirect_stdout(io.StringIO()):\n    main(['scenarios'])",
}
"""What each command has imported when it is done (the heavy modules among them)."""


def _env(src):
    env = dict(os.environ)
    if src:
        env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _run_ms(code, env):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return 1e3 * (time.perf_counter() - t0)


def _heavy_modules(code, env):
    probe = f"import sys\n{code}\nprint(' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env)
    return out.stdout.strip() or "-"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=21)
    p.add_argument("--baseline", metavar="SRC", help="another quadmpc source tree to time alongside")
    args = p.parse_args(argv)
    trees = {"this": None} if not args.baseline else {"baseline": args.baseline, "this": None}
    print(f"median of {args.repeat} runs, ms (min-max)")
    for name, code in COMMANDS.items():
        times = {t: [] for t in trees}
        for _ in range(args.repeat):
            for t, src in trees.items():
                times[t].append(_run_ms(code, _env(src)))
        cells = [f"{t} {statistics.median(v):7.1f} ({min(v):.0f}-{max(v):.0f})" for t, v in times.items()]
        print(f"{name:<34} " + "   ".join(cells))
    for name, code in PROBES.items():
        mods = "   ".join(f"{t}: {_heavy_modules(code, _env(src))}" for t, src in trees.items())
        print(f"{name:<34} imports {mods}")


if __name__ == "__main__":
    main()
