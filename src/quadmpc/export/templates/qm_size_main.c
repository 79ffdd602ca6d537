/* qm_size_main.c -- the smallest program that keeps the whole controller: it calls every
 * function of quadmpc_proposed.h once, so that a --gc-sections link of it measures the
 * controller's flash and static RAM. Written by quadmpc.export; do not edit. */
#include "quadmpc_proposed.h"

static qm_measurement_t m;
static qm_command_t cmd;
static qm_yaw_t y;
static real_t ref[QM_N][3];
static real_t snaps[QM_N][3];
volatile int qm_size_sink;

int main(void)
{
    int a[3], b[3], c[3];
    m.R_WB[0] = m.R_WB[4] = m.R_WB[8] = 1;
    qm_size_sink = qm_init();
    qm_size_sink += qm_plan(0, &m, (const real_t (*)[3])ref);
    qm_size_sink += qm_update(0, &m, &y, &cmd);
    qm_plan_info(a, b, c);
    qm_plan_box(snaps, ref);
    qm_size_sink += (int)qm_plan_snaps(snaps) + a[0] + b[0] + c[0];
    qm_reset();
    return 0;
}
