/* qm_robust_size_main.c -- the smallest program that keeps robust's per-step C: it calls every
 * function of quadmpc_robust_filters.h once, so that a --gc-sections link of it measures their
 * flash and static RAM. Written by quadmpc.export; do not edit. */
#include "quadmpc_robust_filters.h"

static qm_rf_meas_t m;
static real_t v3[3], R[9], rpm[4];
volatile int qm_size_sink;

int main(void)
{
    real_t T = 0, since = 0, p[3], v[3];
    int sizes[3];
    m.R_WB[0] = m.R_WB[4] = m.R_WB[8] = R[0] = R[4] = R[8] = 1;
    qm_guard_reset();
    qm_estimator_reset();
    qm_size_sink = qm_robust_filters_step(0, &m, rpm, R, v3, v3, v3, 0, v3, &T, &since);
    qm_size_sink += qm_guard_step(1, &m, rpm, &since);
    qm_estimator_update(1, &m, rpm);
    qm_estimator_predict(1, p, v);
    qm_robust_torque(R, v3, R, v3, v3, v3, v3);
    qm_robust_filters_sizes(sizes);
    qm_size_sink += (int)(qm_robust_thrust(v3, R, v3) + p[0] + v[0] + T + since) + sizes[0]
                    + (int)qm_guard_state()->t_last + (int)qm_estimator_state()->t_last;
    return 0;
}
