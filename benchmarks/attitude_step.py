"""Timing of the attitude-rate step: the fused numba kernel against the Python chain (issue 5).

Run with ``python benchmarks/attitude_step.py [--calls 5000]``. One process, one real
LinearMPC plan near the Eq. (45) reference (``proposed`` controller, PAPER vehicle), the
attitude step evaluated at the 10 attitude times of one MPC interval in turn. Printed,
median and 99th percentile over ``--calls`` calls, in microseconds:

* ``fused kernel``: :func:`quadmpc.control._fast.attitude_step` alone (after compilation),
  with the plan arrays and the reference yaw given, as the Python chain below;
* ``python chain``: ``Plan.evaluate`` + ``_CascadeBase._flat`` + ``_CascadeBase._finish``
  (flatness, Eq. 27, Eq. 43, motor lead, the Command), the same inputs;
* ``MPCController.update``: the whole Python update, including ``reference.sample(t)``;
* ``fused + sample + Command``: what a compiled ``update`` would cost end to end
  (``reference.sample(t)``, the kernel, a Command built from copies of its outputs).

Not a test: timings depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from quadmpc.control import _fast as F
from quadmpc.control.controllers import MPCController
from quadmpc.control.flatness import flat_to_attitude
from quadmpc.control.mpc import MPCSettings
from quadmpc.references import AggressiveReference
from quadmpc.sensors import Measurement
from quadmpc.sim import Command
from quadmpc.so3 import exp_so3
from quadmpc.vehicle import PAPER


def _measurement(rng, t, ref):
    s = ref.sample(t)
    R_d = flat_to_attitude(s.a, s.j, s.s, s.yaw, s.yaw_rate, s.yaw_acc, PAPER.mass).R
    return Measurement(t=t, p=s.p + rng.normal(size=3) * 0.05, v=s.v + rng.normal(size=3) * 0.05,
                       a=s.a, R=R_d @ exp_so3(rng.normal(size=3) * 0.05), w=rng.normal(size=3) * 0.1)


def _time(fn, times, n_calls):
    """Median and 99th percentile of ``fn(t)`` (µs), cycling through ``times``."""
    out = np.empty(n_calls)
    clock = time.perf_counter_ns
    for i in range(n_calls):
        t = times[i % len(times)]
        t0 = clock()
        fn(t)
        out[i] = clock() - t0
    return np.median(out) / 1e3, np.percentile(out, 99) / 1e3


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000, help="calls per variant (default 5000)")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    ref = AggressiveReference()
    ctrl = MPCController(PAPER, MPCSettings())
    ctrl.reset()
    t_plan = 1.3
    ctrl.plan(t_plan, _measurement(rng, t_plan, ref), ref)
    plan = ctrl.plan_
    times = t_plan + ctrl.dt * np.arange(10)
    meas = _measurement(rng, t_plan, ref)
    yaws = {t: ref.sample(t) for t in times}

    # --- the fused kernel and its state ---------------------------------------------
    consts = F.step_constants(ctrl)
    pa = F.plan_arrays(plan)
    y_prev, rpm_pred, rpm_rate = np.zeros(3), ctrl.motors.rpm.copy(), ctrl.motors.rate.copy()
    outs = (np.empty(4), np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3),
            np.empty(3), np.empty(3))
    R, w = np.ascontiguousarray(meas.R), np.ascontiguousarray(meas.w)

    def fused(t):
        r = yaws[t]
        return F.attitude_step(t, R, w, r.yaw, r.yaw_rate, r.yaw_acc, 0.0, 0.0, 0.0, *pa, True,
                               y_prev, rpm_pred, rpm_rate, *outs, *consts)

    def fused_update(t):
        r = ref.sample(t)
        thrust, sat = F.attitude_step(t, R, w, r.yaw, r.yaw_rate, r.yaw_acc, 0.0, 0.0, 0.0, *pa,
                                      True, y_prev, rpm_pred, rpm_rate, *outs, *consts)
        rpm, torque, R_des, w_des, dw_des, p, v, a = (o.copy() for o in outs)
        return Command(rpm=rpm, thrust=thrust, torque=torque, R_des=R_des, w_des=w_des,
                       dw_des=dw_des, p_des=p, v_des=v, a_des=a, solver_ok=plan.status == "solved",
                       solve_ms=1e3 * plan.solve_time, mpc_failures=ctrl.mpc.n_failures,
                       saturated=sat)

    t_c = time.perf_counter()
    fused(times[0])
    first_call = time.perf_counter() - t_c

    # --- the Python chain, the same inputs ------------------------------------------
    def python_chain(t):
        r = yaws[t]
        p, v, a, j, s = plan.evaluate(t)
        flat = ctrl._flat(a, j, s, r.yaw, r.yaw_rate, r.yaw_acc)
        return ctrl._finish(meas, flat, None, p_des=p, v_des=v, a_des=a,
                            solver_ok=plan.status == "solved", solve_ms=1e3 * plan.solve_time,
                            mpc_failures=ctrl.mpc.n_failures)

    def python_update(t):
        return ctrl.update(t, meas, ref)

    for fn in (fused, fused_update, python_chain, python_update):  # warm up
        for t in times:
            fn(t)
    rows = [("fused kernel", _time(fused, times, args.calls)),
            ("python chain", _time(python_chain, times, args.calls)),
            ("MPCController.update", _time(python_update, times, args.calls)),
            ("fused + sample + Command", _time(fused_update, times, args.calls))]
    print(f"attitude-rate step, {args.calls} calls each (first fused call incl. compile/cache "
          f"load: {first_call * 1e3:.0f} ms)")
    print(f"{'variant':<26}{'median µs':>11}{'p99 µs':>10}")
    for name, (med, p99) in rows:
        print(f"{name:<26}{med:>11.1f}{p99:>10.1f}")
    print(f"speed-up of the kernel over the python chain: {rows[1][1][0] / rows[0][1][0]:.0f}x")


if __name__ == "__main__":
    main()
