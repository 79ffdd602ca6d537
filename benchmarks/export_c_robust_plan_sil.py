"""robust with its whole step in C (``quadmpc.export.robust_plan.CRobust``: qm_robust_plan with the
reference shaper, the thrust ball and cost "reference", and qm_robust_update) flown in quadmpc's
loop beside the Python ``robust`` (double): every MSE cell, the largest commanded-speed difference,
and the loop's own amplification of round-off (the Python flight against the same flight started
4 ulp away, two directions; tests/test_loop.py's SENSITIVITY_FACTOR is 10 times it).

    python benchmarks/export_c_robust_plan_sil.py [--scenario aggressive] [--seconds 20] [--seed 0]
"""
import argparse
import ctypes
import tempfile

import numpy as np

from quadmpc.export.robust_plan import CRobust
from quadmpc.export.sil import RPM_CMD_COLUMNS
from quadmpc.scenarios import SCENARIOS, _disturbance, _initial_state, run_scenario, scenario_controller
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER

U = 2.0 ** -53


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="aggressive")
    p.add_argument("--seconds", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    sc = SCENARIOS[a.scenario]
    cfg = SimConfig(t_final=a.seconds or sc.t_final)
    py = run_scenario(sc, "robust", seed=a.seed, vehicle=PAPER, config=cfg)
    c_ctrl = CRobust(scenario_controller(sc, "robust", PAPER), tempfile.mkdtemp(prefix="quadmpc-rp-"))
    c = run_scenario(sc, c_ctrl, seed=a.seed, vehicle=PAPER, config=cfg)
    use = (ctypes.c_ulong * 4)()
    c_ctrl.lib.lib.qm_rp_arena_use(use)
    print(f"{a.scenario} {cfg.t_final:g} s seed {a.seed}: Python robust {py.status}, C robust {c.status}")
    for w in py.mse:
        f = lambda m: None if m is None else np.array2string(np.asarray(m), precision=4)  # noqa: E731
        print(f"  {w}: python {f(py.mse[w])}  C {f(c.mse[w])}")
    n = min(len(py.log), len(c.log))
    diff = max(float(np.nanmax(np.abs(py.log[k][:n] - c.log[k][:n]))) for k in RPM_CMD_COLUMNS)
    ref = sc.make_reference()
    x0 = _initial_state(sc, PAPER, ref)
    amp = 0.0
    for k in range(2):
        rng = np.random.default_rng(k)
        xp = x0 + 4 * U * np.abs(x0) * rng.choice([-1.0, 1.0], x0.size)
        pp = simulate(PAPER, scenario_controller(sc, "robust", PAPER),
                      ref, xp, cfg, noise=sc.noise, disturbance=_disturbance(sc, PAPER, ref, a.seed), seed=a.seed)
        m = min(n, len(pp.log))
        amp = max(amp, max(float(np.nanmax(np.abs(py.log[k2][:m] - pp.log[k2][:m]))) for k2 in RPM_CMD_COLUMNS))
    print(f"  largest commanded-speed difference C - Python: {diff:.3g} RPM; the loop's amplification of a 4 ulp "
          f"start change: {amp:.3g} RPM (bound: max(1e-8 omega_max = {1e-8 * PAPER.omega_max:.3g}, 10 x {amp:.3g}))")
    print(f"  DAQP's arenas: an axis setup drew at most {use[0]} of {use[1]} B, a coupled solve {use[2]} of {use[3]} B")


if __name__ == "__main__":
    main()
