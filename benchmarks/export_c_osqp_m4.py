"""OSQP's embedded C (the ``osqp`` wheel's ``codegen``) for the axis QP of ``proposed``, on the
Cortex-M4F beside the DAQP export: flash, static RAM and instructions per solve on the same QPs.

Flies ``--seconds`` of ``--scenario`` with the Python controller and records every axis QP it
hands to DAQP (q, l, u of Eq. 21, 17, 19, and DAQP's solution); generates OSQP's embedded code
for the same H and constraint matrix in float32 (``parameters="vectors"``: q, l, u updated per
solve, warm-started from the previous solution, no polish), builds a driver that updates and
solves each recorded QP with the Crazyflie firmware's flags, and runs it on qemu's
netduinoplus2. Prints arm-none-eabi-size of the driver (its image holds OSQP's static workspace
and the recorded QPs' data, which are reported apart), the instructions per solve (SysTick under
``-icount shift=0``: a lower bound on cycles, not a timing), OSQP's iterations and its largest
difference from DAQP's solution relative to the largest snap.

    python benchmarks/export_c_osqp_m4.py [--scenario aggressive] [--seconds 20] [--eps 1e-4]
"""
import argparse
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp

from quadmpc.control.registry import make_controller
from quadmpc.export.build import M4_FLAGS, m4_size
from quadmpc.export.generator import _TEMPLATES
from quadmpc.export.mcu import SYSCLK_HZ
from quadmpc.scenarios import SCENARIOS, _initial_state
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER

DRIVER = r"""
#include <stdio.h>
#include "osqp.h"
#include "workspace.h"
#define QM_SYST_CSR (*(volatile unsigned long *)0xE000E010u)
#define QM_SYST_RVR (*(volatile unsigned long *)0xE000E014u)
#define QM_SYST_CVR (*(volatile unsigned long *)0xE000E018u)
extern const int QP_COUNT, QP_N, QP_M;
extern const OSQPFloat QP_Q[], QP_L[], QP_U[];
int main(void)
{
    int k, i;
    QM_SYST_RVR = 0xFFFFFFul;
    QM_SYST_CVR = 0;
    QM_SYST_CSR = 5u;
    for (k = 0; k < QP_COUNT; k++) {
        unsigned long t0, t1;
        t0 = QM_SYST_CVR;
        osqp_update_data_vec(&solver, QP_Q + k * QP_N, QP_L + k * QP_M, QP_U + k * QP_M);
        osqp_solve(&solver);
        t1 = QM_SYST_CVR;
        printf("S %lu %d %d", (t0 - t1) & 0xFFFFFFul, (int)solver.info->iter, (int)solver.info->status_val);
        for (i = 0; i < QP_N; i++) printf(" %a", (double)solver.solution->x[i]);
        printf("\n");
    }
    return 0;
}
"""


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="aggressive")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--eps", type=float, default=1e-4, help="OSQP's eps_abs and eps_rel (float32)")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="quadmpc-osqp-"))
    ctrl = make_controller("proposed", PAPER)
    mpc = ctrl.mpc
    qps = []
    for i, backend in enumerate(mpc._solvers):
        solve = backend.solve

        def recording(q, l, u, _solve=solve):
            U, ok, text, iters = _solve(q, l, u)
            qps.append((q.copy(), l.copy(), u.copy(), None if U is None else np.array(U)))
            return U, ok, text, iters
        backend.solve = recording
    sc = SCENARIOS[a.scenario]
    ref = sc.make_reference()
    simulate(PAPER, ctrl, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=a.seconds, fast_loop=False),
             noise=sc.noise, seed=3)
    N, M = mpc.settings.N, mpc.constraint_matrix.shape[0]
    big = 1e20   # OSQP's float32 "infinity" (OSQP_INFTY is 1e30 in double)
    prob = osqp.OSQP()
    prob.setup(sp.csc_matrix(np.triu(mpc.hessian)), np.zeros(N), sp.csc_matrix(mpc.constraint_matrix),
               -np.full(M, big), np.full(M, big), eps_abs=a.eps, eps_rel=a.eps, max_iter=4000, polish=False,
               warm_starting=True, verbose=False)
    gen = out / "gen"
    prob.codegen(str(gen), parameters="vectors", force_rewrite=True, use_float=True)
    clip = lambda x: np.clip(x, -big, big)   # noqa: E731
    rows = lambda name, xs: (f"const OSQPFloat {name}[] = {{" + ", ".join(  # noqa: E731
        repr(float(v)) + "f" for x in xs for v in x) + "};\n")
    (gen / "qp_data.c").write_text('#include "osqp.h"\n' f"const int QP_COUNT = {len(qps)}, QP_N = {N}, "
                                   f"QP_M = {M};\n" + rows("QP_Q", [q for q, _, _, _ in qps])
                                   + rows("QP_L", [clip(l) for _, l, _, _ in qps])
                                   + rows("QP_U", [clip(u) for _, _, u, _ in qps]))
    (gen / "qp_driver.c").write_text(DRIVER)
    srcs = sorted((gen / "src").glob("*.c")) + [gen / "workspace.c", gen / "qp_driver.c", gen / "qp_data.c",
                                               _TEMPLATES / "qm_m4_start.c"]
    incs = [f"-I{gen}", f"-I{gen / 'inc' / 'public'}", f"-I{gen / 'inc' / 'private'}"]
    elf = out / "osqp_m4.elf"
    done = subprocess.run(["arm-none-eabi-gcc", *M4_FLAGS, *incs, "--specs=rdimon.specs", "--specs=nano.specs",
                           f"-T{_TEMPLATES / 'qm_m4.ld'}", "-Wl,--gc-sections", *map(str, srcs), "-o", str(elf),
                           "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(done.stderr[-3000:])
    flash, ram = m4_size(elf)
    data = 3 * len(qps) * (N + 2 * M) * 4
    text = subprocess.run(["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-icount",
                           "shift=0", "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)],
                          capture_output=True, text=True, timeout=3600).stdout
    lines = [line.split() for line in text.splitlines() if line.startswith("S ")]
    insn = np.array([int(s[1]) for s in lines]) * 1e9 / SYSCLK_HZ
    iters = np.array([int(s[2]) for s in lines])
    worst = 0.0
    for s, (_, _, _, U) in zip(lines, qps):
        if U is not None:
            x = np.array([float.fromhex(v) for v in s[4:]])
            worst = max(worst, float(np.max(np.abs(x - U))) / max(1.0, float(np.max(np.abs(U)))))
    print(f"OSQP {osqp.__version__} codegen, float32, eps {a.eps:g}, {a.scenario} {a.seconds:g} s: {len(qps)} axis QPs")
    print(f"  image: flash {flash} B (of which the recorded QPs' data {data} B), static RAM {ram} B")
    print(f"  instructions per solve (update + solve): median {np.median(insn):.0f}, max {np.max(insn):.0f}")
    print(f"  iterations: median {np.median(iters):.0f}, max {np.max(iters)}; statuses {sorted(set(s[3] for s in lines))}")
    print(f"  largest difference from DAQP's solution: {worst:.3g} of the largest snap")


if __name__ == "__main__":
    main()
