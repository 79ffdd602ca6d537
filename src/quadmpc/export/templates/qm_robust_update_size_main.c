/* qm_robust_update_size_main.c -- the smallest program that keeps robust's attitude step: every
 * function of quadmpc_robust_update.h once (not proposed's qm_plan: robust's plan is not
 * exported), so that a --gc-sections link measures its flash and static RAM. Written by
 * quadmpc.export; do not edit. */
#include "quadmpc_robust_update.h"

static qm_rf_meas_t m;
static qm_yaw_t y;
static qm_command_t cmd;
static real_t x0[3][4], snaps[QM_N][3], rpm[4], rate[4];
volatile int qm_size_sink;

int main(void)
{
    real_t since = 0;
    m.R_WB[0] = m.R_WB[4] = m.R_WB[8] = 1;
    qm_size_sink = qm_robust_init();
    qm_size_sink += qm_robust_set_plan(0, (real_t)0.05, (const real_t (*)[4])x0, (const real_t (*)[3])snaps);
    qm_size_sink += qm_robust_update(0, &m, &y, &cmd, &since);
    qm_robust_motors(rpm, rate);
    qm_size_sink += (int)(rpm[0] + since + cmd.rpm[0]);
    return 0;
}
