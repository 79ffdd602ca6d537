/*
 * qm_robust_replay.c -- replays recorded inputs (qm_robust_replay_data.c) into robust's
 * per-step C (qm_robust_filters_step: guard, filters, Eq. (27), thrust) and prints every
 * step's torque and thrust as the hex of their bits, with the guard's code, one line per
 * step, so that two builds compare bit for bit. With QM_REPLAY_SYSTICK (a Cortex-M image)
 * each line also gives the SysTick ticks the call took ("ticks="; under qemu -icount shift=0
 * the emulated clock's ticks at 1 ns per instruction). Written by quadmpc.export; do not edit.
 */
#include <stdio.h>
#include <string.h>
#include "quadmpc_robust_filters.h"

extern const int QM_RR_N;
extern const real_t QM_RR_IN[];   /* per step: t, raw (26), rpm (4), R_des (9), w_des, dw_des, a_plan (3 each), T_flat */
#define QM_RR_ROW 50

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
    int e, i, code;
    qm_rf_meas_t m;
    real_t tq[3], T, since;
    unsigned long t0, t1;
#ifdef QM_REPLAY_SYSTICK
    QM_SYST_RVR = 0xFFFFFFul;   /* the largest reload, the core clock, no interrupt */
    QM_SYST_CVR = 0;
    QM_SYST_CSR = 5ul;
#endif
    qm_guard_reset();
    qm_estimator_reset();
    for (e = 0; e < QM_RR_N; e++) {
        const real_t *r = QM_RR_IN + QM_RR_ROW * e;
        memcpy(&m, r + 1, sizeof(m));
        t0 = QM_TICK();
        code = qm_robust_filters_step(r[0], &m, r + 27, r + 31, r + 40, r + 43, r + 46, r[49], tq, &T, &since);
        t1 = QM_TICK();
        printf("U");
        if (code == QM_R_KERNEL_OK) {
            for (i = 0; i < 3; i++) put(tq[i]);
            put(T);
        }
        printf(" code=%d ticks=%lu\n", code, QM_TICKS(t0, t1));
    }
    printf("done %d\n", QM_RR_N);
    return 0;
}
