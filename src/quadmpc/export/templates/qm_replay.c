/*
 * qm_replay.c -- replays recorded inputs (qm_replay_data.c) into the exported controller and
 * prints every output as the hex of its bits, one line per call ("P" plan: its snaps; "U"
 * update: rpm, thrust, torque), so that two builds compare bit for bit. With
 * QM_REPLAY_SYSTICK (a Cortex-M image) each line also gives the SysTick ticks the call took
 * ("ticks=", the core clock's cycles on hardware; under qemu -icount shift=0 the emulated
 * clock's ticks at 1 ns per instruction). Written by quadmpc.export.replay; do not edit.
 */
#include <stdio.h>
#include <string.h>
#include "quadmpc_proposed.h"

extern const int QM_REPLAY_N;
extern const int QM_REPLAY_KIND[];
extern const real_t QM_REPLAY_T[];
extern const real_t QM_REPLAY_MEAS[];
extern const real_t QM_REPLAY_REF[];
extern const real_t QM_REPLAY_YAW[];

#ifdef QM_REPLAY_SYSTICK
#define QM_SYST_CSR (*(volatile unsigned long *)0xE000E010u)
#define QM_SYST_RVR (*(volatile unsigned long *)0xE000E014u)
#define QM_SYST_CVR (*(volatile unsigned long *)0xE000E018u)
#define QM_TICK() QM_SYST_CVR
#define QM_TICKS(a, b) (((a) - (b)) & 0xFFFFFFul)   /* a 24-bit down-counter */
#else
#define QM_TICK() 0ul
#define QM_TICKS(a, b) ((a) - (b))
#endif

static real_t snaps[QM_N][3];
static real_t ref[QM_N][3];

static void put(real_t x)
{
    unsigned char b[sizeof(real_t)];
    int i;
    memcpy(b, &x, sizeof(real_t));
    printf(" ");
    for (i = (int)sizeof(real_t) - 1; i >= 0; i--) printf("%02x", b[i]);
}

static void meas_of(int e, qm_measurement_t *m)
{
    const real_t *r = QM_REPLAY_MEAS + 21 * e;
    memcpy(m->p_W, r, 3 * sizeof(real_t));
    memcpy(m->v_W, r + 3, 3 * sizeof(real_t));
    memcpy(m->a_W, r + 6, 3 * sizeof(real_t));
    memcpy(m->R_WB, r + 9, 9 * sizeof(real_t));
    memcpy(m->w_B, r + 18, 3 * sizeof(real_t));
}

int main(void)
{
    int e, k, i, n_plan = 0, n_update = 0, code;
    qm_measurement_t m;
    qm_command_t cmd;
    qm_yaw_t y;
    unsigned long t0, t1;
#ifdef QM_REPLAY_SYSTICK
    QM_SYST_RVR = 0xFFFFFFul;   /* the largest reload, the core clock, no interrupt */
    QM_SYST_CVR = 0;
    QM_SYST_CSR = 5ul;
#endif
    if ((code = qm_init()) != QM_OK) {
        printf("qm_init failed %d\n", code);
        return 1;
    }
    for (e = 0; e < QM_REPLAY_N; e++) {
        meas_of(e, &m);
        if (QM_REPLAY_KIND[e] == 0) {
            memcpy(ref, QM_REPLAY_REF + 3 * QM_N * n_plan, sizeof(ref));
            n_plan++;
            t0 = QM_TICK();
            code = qm_plan(QM_REPLAY_T[e], &m, (const real_t (*)[3])ref);
            t1 = QM_TICK();
            printf("P");
            if (code == QM_OK) {
                qm_plan_snaps(snaps);
                for (k = 0; k < QM_N; k++)
                    for (i = 0; i < 3; i++) put(snaps[k][i]);
            }
        } else {
            y.yaw = QM_REPLAY_YAW[3 * n_update];
            y.yaw_rate = QM_REPLAY_YAW[3 * n_update + 1];
            y.yaw_acc = QM_REPLAY_YAW[3 * n_update + 2];
            n_update++;
            t0 = QM_TICK();
            code = qm_update(QM_REPLAY_T[e], &m, &y, &cmd);
            t1 = QM_TICK();
            printf("U");
            if (code == QM_OK) {
                for (i = 0; i < 4; i++) put(cmd.rpm[i]);
                put(cmd.thrust);
                for (i = 0; i < 3; i++) put(cmd.torque_B[i]);
            }
        }
        printf(" code=%d ticks=%lu\n", code, QM_TICKS(t0, t1));
    }
    printf("done %d\n", QM_REPLAY_N);
    return 0;
}
