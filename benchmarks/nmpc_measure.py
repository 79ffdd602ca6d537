"""The NMPC peers' figures in docs/design/nmpc.md: the reproduce rows, the replanning rates, RTI against IPOPT.

* ``rows``: ``nmpc`` and ``nmpc-offset`` on every position scenario of
  ``quadmpc reproduce`` (seed 0): status, the tables' MSE windows, compute per plan (median, p99
  of the log's ``solve_ms``) and failed solves;
* ``rates``: ``nmpc`` with the plan period 50, 25, 10 and 5 ms on Eq. (45)'s first 12 s
  (windows 0-6 s and 6-12 s); ``rates-disturbed``: the same on Sec. 4.2.4's flight (Table 6's
  errors, the force from 9 s; windows 4-9 s and 9-12 s);
* ``converged``: ``nmpc`` with every plan solved to convergence by IPOPT against one RTI step a
  plan, on Eq. (46)'s first 6 s (``lemniscate``; windows 0-2 s and 2-6 s).

Run: ``python benchmarks/nmpc_measure.py rows|rates|converged``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from quadmpc.control.nmpc import NMPCSettings
from quadmpc.control.registry import make_controller
from quadmpc.scenarios import SCENARIOS, run_scenario
from quadmpc.sim import SimConfig
from quadmpc.vehicle import PAPER

POSITION = ("aggressive", "lemniscate", "acrobatic", "aggressive-disturbed")


def _line(label, r):
    plans = "-" if r.mpc_solve_ms is None else f"{r.mpc_solve_ms[0]:.3g} / {r.mpc_solve_ms[1]:.3g} ms"
    cells = "; ".join(f"{w} [{', '.join(f'{x:.3g}' for x in v)}]" if v is not None else f"{w} -"
                      for w, v in r.mse.items())
    print(f"{label}: {r.status}; {cells}; per plan {plans}; failed {r.mpc_failures}; wall {r.wall_time:.0f} s",
          flush=True)


def rows(names=("nmpc", "nmpc-offset")):
    for sc in POSITION:
        for name in names:
            _line(f"{sc} {name}", run_scenario(SCENARIOS[sc], name))


def _fly(sc_name, settings, t_final=None, windows=None, name="nmpc"):
    sc = SCENARIOS[sc_name]
    ctrl = make_controller(name, PAPER, mpc_overrides=sc.mpc_overrides, settings=settings)
    cfg = SimConfig(t_final=t_final or sc.t_final)
    return run_scenario(sc, ctrl, windows=windows, config=cfg)


def rates(scenario="aggressive"):
    windows = ((0.0, 6.0), (6.0, 12.0)) if scenario == "aggressive" else ((4.0, 9.0), (9.0, 12.0))
    for period in (0.05, 0.025, 0.01, 0.005):
        _line(f"{scenario} 0-12 s, plan period {1e3 * period:g} ms",
              _fly(scenario, NMPCSettings(plan_period=period), 12.0, windows))


def converged():
    for sc, t_final, windows in (("lemniscate", 6.0, ((0.0, 2.0), (2.0, 6.0))),):
        for label, st in (("RTI", NMPCSettings()), ("IPOPT", NMPCSettings(converged=True))):
            t0 = time.perf_counter()
            r = _fly(sc, st, t_final, windows)
            _line(f"{sc} {label} ({time.perf_counter() - t0:.0f} s)", r)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("rows", "rates", "rates-disturbed", "converged"))
    args = ap.parse_args(argv)
    {"rows": rows, "rates": rates, "rates-disturbed": lambda: rates("aggressive-disturbed"),
     "converged": converged}[args.what]()


if __name__ == "__main__":
    main()
