/*
 * qm_daqp_snapshot.c -- run on the host by `quadmpc export-c`, never on the target: DAQP's own
 * setup of the axis QP (the Hessian of Eq. (21), the N simple bounds on U of Eq. (19), the N
 * acceleration rows of Eq. (17), with a jerk box its N jerk rows) in the export's number type, printed so that the export
 * keeps its constant part (M = A R^-1 normalised, R^-1, the row scaling, the constraint states
 * and the workspace state) as const tables in flash. The target never factorises H.
 * Written by quadmpc.export; do not edit.
 */
#include <stdio.h>
#include <string.h>
#include "quadmpc_proposed.h"
#include "qm_tables.h"
#include "types.h"
#include "constants.h"
#include "api.h"
#include "utils.h"

#define N QM_N
#if QM_JERK_BOX
#define NROWS (3 * QM_N)
#else
#define NROWS (2 * QM_N)
#endif

static void put(const char *name, const c_float *x, int n)
{
    int k;
    printf("%s %d", name, n);
    for (k = 0; k < n; k++) printf(" %a", (double)x[k]);
    printf("\n");
}

int main(void)
{
    static DAQPWorkspace w;
    static DAQPSettings s;
    static DAQPProblem p;
    static c_float f[N], bu[NROWS], bl[NROWS];
    static int sense[NROWS];
    int k, flag;
    memset(&w, 0, sizeof(w));
    daqp_default_settings(&s);
    w.settings = &s;
    for (k = 0; k < NROWS; k++) {
        bu[k] = (c_float)DAQP_INF;
        bl[k] = -(c_float)DAQP_INF;
    }
    memset(&p, 0, sizeof(p));
    p.n = N;
    p.m = NROWS;
    p.ms = N;
    p.H = (c_float *)QM_HESSIAN;
    p.A = (c_float *)QM_PA;
    p.f = f;
    p.bupper = bu;
    p.blower = bl;
    p.sense = sense;
    flag = setup_daqp_main(&p, &w, NULL, 0);
    printf("FLAG %d\nSTATE %d\nN_PROX %d\nN_ACTIVE %d\nNULLS %d %d %d %d %d %d\n", flag, w.state, w.n_prox,
           w.n_active, w.RinvD == NULL, w.bnb == NULL, w.hierarchy == NULL, w.avi == NULL, w.eq == NULL,
           w.Rinv != NULL && w.M != NULL && w.scaling != NULL && w.v != NULL && w.Mu != NULL);
    printf("SENSE %d", NROWS);
    for (k = 0; k < NROWS; k++) printf(" %d", w.sense[k]);
    printf("\n");
    put("M", w.M, (NROWS - N) * N);
    put("RINV", w.Rinv, N * (N + 1) / 2);
    put("SCALING", w.scaling, NROWS);
    return 0;
}
