/*
 * qm_robust_update_replay.c -- replays a recorded flight of robust (qm_robust_update_data.c:
 * its plans and raw measurements) into qm_robust_set_plan and qm_robust_update and prints every
 * step's rpm, thrust and torque as the hex of their bits with the code, one line per step
 * ("ticks=": SysTick ticks of the qm_robust_update call with QM_REPLAY_SYSTICK, as
 * qm_replay.c). Written by quadmpc.export; do not edit.
 */
#include <stdio.h>
#include <string.h>
#include "quadmpc_robust_update.h"

extern const int QM_RU_N;
extern const int QM_RU_KIND[];      /* 0 plan, 1 step */
extern const real_t QM_RU_PLANS[];  /* per plan: t0, Ts, x0 (3 x 4), snaps (QM_N x 3) */
extern const real_t QM_RU_STEPS[];  /* per step: t, raw measurement (26), yaw, yaw rate, yaw acc */

#ifdef QM_REPLAY_SYSTICK
#define QM_SYST_CSR (*(volatile unsigned long *)0xE000E010u)
#define QM_SYST_RVR (*(volatile unsigned long *)0xE000E014u)
#define QM_SYST_CVR (*(volatile unsigned long *)0xE000E018u)
#define QM_TICK() QM_SYST_CVR
#define QM_TICKS(a, b) (((a) - (b)) & 0xFFFFFFul)
#else
#define QM_TICK() 0ul
#define QM_TICKS(a, b) ((a) - (b))
#endif

static real_t snaps[QM_N][3], x0[3][4];

static void put(real_t x)
{
    unsigned char b[sizeof(real_t)];
    int i;
    memcpy(b, &x, sizeof(real_t));
    printf(" ");
    for (i = (int)sizeof(real_t) - 1; i >= 0; i--) printf("%02x", b[i]);
}

int main(void)
{
    int e, i, code, n_plan = 0, n_step = 0;
    qm_rf_meas_t m;
    qm_yaw_t y;
    qm_command_t cmd;
    real_t since;
    unsigned long t0, t1;
#ifdef QM_REPLAY_SYSTICK
    QM_SYST_RVR = 0xFFFFFFul;
    QM_SYST_CVR = 0;
    QM_SYST_CSR = 5ul;
#endif
    qm_robust_init();
    for (e = 0; e < QM_RU_N; e++) {
        if (QM_RU_KIND[e] == 0) {
            const real_t *r = QM_RU_PLANS + (2 + 12 + 3 * QM_N) * n_plan++;
            memcpy(x0, r + 2, sizeof(x0));
            memcpy(snaps, r + 14, sizeof(snaps));
            if ((code = qm_robust_set_plan(r[0], r[1], (const real_t (*)[4])x0, (const real_t (*)[3])snaps)) != QM_OK) {
                printf("plan failed %d\n", code);
                return 1;
            }
            continue;
        } else {
            const real_t *r = QM_RU_STEPS + 30 * n_step++;
            memcpy(&m, r + 1, sizeof(m));
            y.yaw = r[27];
            y.yaw_rate = r[28];
            y.yaw_acc = r[29];
            t0 = QM_TICK();
            code = qm_robust_update(r[0], &m, &y, &cmd, &since);
            t1 = QM_TICK();
            printf("U");
            if (code == QM_OK) {
                for (i = 0; i < 4; i++) put(cmd.rpm[i]);
                put(cmd.thrust);
                for (i = 0; i < 3; i++) put(cmd.torque_B[i]);
            }
            printf(" code=%d ticks=%lu\n", code, QM_TICKS(t0, t1));
        }
    }
    printf("done %d\n", QM_RU_N);
    return 0;
}
