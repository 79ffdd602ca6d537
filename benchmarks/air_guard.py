"""What the guard's motor check sees of the air (docs/design/air.md section 1): along a flight of
``proposed`` on the Hummingbird with its aerodynamics, the aerodynamic moment as the share of each
motor's torque it looks like missing (when its column explains >= 80 % of it), its part from the
body rates, and the aerodynamic force along z_b as a share of that motor's thrust.

    python benchmarks/air_guard.py aggressive
"""
import sys

import numpy as np

from quadmpc.plant import aero_wrench_B
from quadmpc.scenarios import run_scenario
from quadmpc.sim.log import COL
from quadmpc.so3 import quat_to_rot
from quadmpc.vehicle import get_vehicle


def main(scenario="aggressive"):
    V = get_vehicle("hummingbird")
    D = np.array(V.mixer)
    r = run_scenario(scenario, "proposed", vehicle=V)
    print(f"{scenario}: {r.status}")
    X, t = r.log.data, r.log.t
    worst = (0.0, None, None, None)
    for k in range(0, len(t), 5):
        x = X[k]
        R = quat_to_rot(x[COL["qw"]:COL["qw"] + 4])
        v, w = x[COL["vx"]:COL["vx"] + 3], x[COL["wx"]:COL["wx"] + 3]
        rpm = x[COL["motor1_rpm"]:COL["motor1_rpm"] + 4]
        F, M = aero_wrench_B(V, R.T @ v, w, rpm)
        _, M0 = aero_wrench_B(V, R.T @ v, np.zeros(3), rpm)
        u = rpm ** 2
        for j in range(4):
            d = u[j] * D[:3, j]
            lost = -M @ d / (d @ d)
            fit = (M @ d) ** 2 / (d @ d) / max(M @ M, 1e-30)
            if fit >= 0.8 and lost > worst[0]:
                worst = (lost, t[k], j, (-F[2] / (D[3, j] * u[j]), M, M - M0))
        if k % 50 == 0:
            print(f"t {t[k]:5.2f} s  moment {np.round(M, 4)} N m, of it from the rates {np.round(M - M0, 4)}; "
                  f"force along z_b {F[2]:+.3f} N")
    lost, tk, j, (thr, M, Mw) = worst
    print(f"largest motor-like share: motor{j + 1} {lost:.3f} of its torque at {tk:.3f} s (cos^2 >= 0.8); "
          f"the force along z_b is then {thr:.2f} of its thrust; moment {np.round(M, 4)}, from the rates "
          f"{np.round(Mw, 4)}")


if __name__ == "__main__":
    main(*sys.argv[1:])
