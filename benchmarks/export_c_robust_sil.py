"""robust with its attitude step in C (``quadmpc.export.robust_filters.CRobustAttitude``: the
guard, filters, flatness of the plan less d, thrust, Eq. (27), Eq. (43) within the reachable
speeds and the lead in C; the plan in Python) flown in quadmpc's loop beside the Python
``robust``, double and float32: every MSE cell and the largest commanded-speed difference.

    python benchmarks/export_c_robust_sil.py [--scenario aggressive-disturbed] [--seconds 20] [--seed 0]
"""
import argparse
import tempfile

import numpy as np

from quadmpc.export.robust_filters import CRobustAttitude
from quadmpc.export.sil import RPM_CMD_COLUMNS
from quadmpc.scenarios import SCENARIOS, run_scenario, scenario_controller
from quadmpc.sim import SimConfig
from quadmpc.vehicle import PAPER


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="aggressive-disturbed")
    p.add_argument("--seconds", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    sc = SCENARIOS[a.scenario]
    cfg = SimConfig(t_final=a.seconds or sc.t_final)
    py = run_scenario(sc, "robust", seed=a.seed, vehicle=PAPER, config=cfg)
    print(f"{a.scenario} {cfg.t_final:g} s seed {a.seed}: Python robust {py.status}")
    for w, mse in py.mse.items():
        print(f"  {w}: python {np.array2string(np.asarray(mse), precision=4)}")
    for f32 in (False, True):
        ctrl = CRobustAttitude(scenario_controller(sc, "robust", PAPER), tempfile.mkdtemp(prefix="quadmpc-rsil-"), f32)
        c = run_scenario(sc, ctrl, seed=a.seed, vehicle=PAPER, config=cfg)
        n = min(len(py.log), len(c.log))
        diff = max(float(np.nanmax(np.abs(py.log[k][:n] - c.log[k][:n]))) for k in RPM_CMD_COLUMNS)
        print(f"{'float32' if f32 else 'double'} C attitude step: {c.status}; largest commanded-speed difference "
              f"{diff:.3g} RPM")
        for w, mse in c.mse.items():
            ref = np.asarray(py.mse[w]) if py.mse[w] is not None else None
            gap = "" if ref is None or mse is None else \
                f"  relative gap {np.array2string(np.abs(np.asarray(mse) - ref) / np.maximum(ref, 1e-300), precision=3)}"
            print(f"  {w}: C {np.array2string(np.asarray(mse), precision=4) if mse is not None else None}{gap}")


if __name__ == "__main__":
    main()
