"""Success rate per fault: one campaign per kind of fault, for a few controllers.

Run with ``python benchmarks/fault_campaigns.py [--runs 50] [--controller proposed robust]
[--workers 1] [--out /tmp/f2]``. For every (unit, type) of
:data:`quadmpc.interfaces.FAULT_KINDS` it runs the campaign

    quadmpc campaign aggressive --runs RUNS --controller proposed --controller robust
        --fault SPEC --out OUT/NAME

with SPEC a sensor fault of 0.5 s at 8 s (``position:stuck@8-8.5``), a delay from 8 s to the
end (``rate:delayed@8``, 20 ms) and motor 1 weak (80 %) or off from 8 s, plus one campaign
without a fault. All the campaigns share one local Dask cluster of ``--workers`` processes
(started once, so the numba kernels are loaded once; ``--scheduler ADDRESS`` uses a running
one instead). Each campaign has its own store, so a run that is killed resumes where it
stopped (each store computes only its missing flights).

Printed: one row per fault with the success rate of each controller (``success``: flown to the
end, inside the 10 m envelope, without a stop; docs/design/guard-and-faults.md "Success rates: campaigns per fault"), the failures by
status kind and the 99th percentile of the successful flights' MSE over ``--window`` (default
10-20 s, the aggressive trajectory's second half; the worst axis, m^2), then the wall time. ``--json FILE`` also writes the rows. Not a test: it takes
about 20 minutes with 50 flights on one worker of a 2-core machine (2026-12-19).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from quadmpc.campaign import run_campaign
from quadmpc.interfaces import FAULT_KINDS
from quadmpc.jsonout import dumps

SENSOR_WINDOW = "@8-8.5"
"""A sensor fault of 0.5 s at 8 s (inside the aggressive trajectory's fast second half)."""
LASTING = "@8"
"""A delay and a motor fault: from 8 s to the end."""


def fault_spec(unit, kind):
    """The campaign's fault for (unit, kind) of FAULT_KINDS."""
    if unit == "motor":
        return f"motor1:{kind}{LASTING}"
    return f"{unit}:{kind}{LASTING if kind == 'delayed' else SENSOR_WINDOW}"


def _name(spec):
    return "none" if spec is None else spec.split("@")[0].replace(":", "-")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--controller", nargs="+", default=["proposed", "robust"])
    ap.add_argument("--scenario", default="aggressive")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--scheduler", default=None, help="a running Dask scheduler (default: a local cluster)")
    ap.add_argument("--out", default="fault-campaigns")
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    ap.add_argument("--window", default="10-20", help="the MSE window of the table's percentile")
    args = ap.parse_args(argv)

    cluster = None
    scheduler = args.scheduler
    if scheduler is None:
        import logging

        import dask
        from dask.distributed import LocalCluster
        with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
        scheduler = cluster.scheduler_address
    rows = []
    t0 = time.perf_counter()
    print(f"{args.scenario}, {args.runs} flights per controller and fault, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    try:
        for spec in [None] + [fault_spec(u, k) for u, k in FAULT_KINDS]:
            res = run_campaign(args.scenario, args.runs, controllers=args.controller, scheduler=scheduler,
                               out=Path(args.out) / _name(spec), quiet=True, plots=False,
                               faults=() if spec is None else (spec,))
            j = res.to_json()
            row = {"fault": spec or "none", "wall_s": j["wall_s"], "computed": j["computed"]}
            for c in args.controller:
                s = j["controllers"][c]
                late = s["mse"][args.window]["p99"]
                row[c] = {"success_rate": s["success_rate"], "flights": s["flights"], "failures": s["failures"],
                          "late_window": args.window,
                          "late_p99_worst_axis": None if late is None else
                          max((v for v in late if v is not None), default=None)}
            rows.append(row)
            print(_format(row, args.controller), flush=True)
    finally:
        if cluster is not None:
            cluster.close()
    print(f"wall {time.perf_counter() - t0:.0f} s, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.json:
        Path(args.json).write_text(dumps(rows, indent=1))
    return 0


def _format(row, controllers):
    cells = []
    for c in controllers:
        s = row[c]
        fails = ", ".join(f"{k} {n}" for k, n in sorted(s["failures"].items())) or "-"
        p99 = "-" if s["late_p99_worst_axis"] is None else f"{s['late_p99_worst_axis']:.2g}"
        cells.append(f"{c} {100 * s['success_rate']:5.1f} % ({fails}; p99 {s['late_window']} s {p99})")
    return f"{row['fault']:28s} " + " | ".join(cells)


if __name__ == "__main__":
    raise SystemExit(main())
