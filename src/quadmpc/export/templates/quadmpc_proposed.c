/*
 * quadmpc_proposed.c -- the controller of quadmpc_proposed.h. Exported by `quadmpc export-c`
 * from a template; every number of the vehicle, the MPC and the gains is in qm_tables.c,
 * generated from the Python objects. Do not edit: regenerate.
 *
 * Each function names the quadmpc function it transcribes (same formulas, same order of
 * operations, same branches), so that the two agree to round-off (tests/test_export_c.py).
 */
#include <float.h>
#include <math.h>
#include <string.h>
#include "quadmpc_proposed.h"
#include "qm_tables.h"
#include "types.h"
#include "constants.h"
#include "api.h"
#include "utils.h"

#define N QM_N
#if QM_JERK_BOX
#define NROWS (3 * QM_N)   /* quadmpc's rows: the acceleration box, the snap box, the jerk box */
#else
#define NROWS (2 * QM_N)   /* quadmpc's rows: the acceleration box (Eq. 17), the snap box (Eq. 19) */
#endif

/* ------------------------------------------------------------------------------------ */
/* State (quadmpc's CascadeState and LinearMPC's memory), all static.                    */
/* ------------------------------------------------------------------------------------ */
static struct {
    real_t y_prev[3];
    int have_prev;              /* HAVE_PREV */
    real_t rpm_pred[4];         /* MotorLead.rpm, RPM */
    real_t rpm_rate[4];         /* MotorLead.rate, RPM/s */
    int have_plan;
    real_t plan_t0, plan_Ts;
    real_t plan_x0[3][4];       /* the plan's x(k) per axis: [p, v, a, j] (Plan.states()[0]) */
    real_t plan_accel[N + 1][3];   /* the plan's accelerations at its samples (Plan.states()[:, :, 2]) */
    real_t plan_snaps[N][3];
    real_t u_prev[3];           /* LinearMPC._u_prev */
    int have_prev_snaps;        /* LinearMPC._prev_snaps is not None (and _prev_states) */
    int solver_ok;
    int n_failures;
    int shortcut[3], exitflag[3], iterations[3];
    int qp_prev[3];             /* the axis's previous plan was a DAQP solve (its working set is kept) */
    int ready;
} S;

/* DAQP: one workspace for the three axis QPs, solved one after the other. Its constant part
 * (M, R^-1, the scaling: DAQP's setup of the axis QP, run on the host at export) is in flash;
 * per axis only the constraint states are kept, from which the next solve of that axis starts
 * (the warm start of quadmpc's DAQPSolver, one daqp.Model per axis). Row order of the axis
 * QP in DAQP: the N simple bounds on U (Eq. 19) first, then the N acceleration rows (Eq. 17),
 * then (with a jerk box) the N jerk rows. */
static DAQPWorkspace qp_work;
static DAQPSettings qp_settings;
static DAQPProblem qp_prob;
static c_float qp_f[N], qp_bu[NROWS], qp_bl[NROWS];
static c_float wk_lam[N + 1], wk_lam_star[N + 1], wk_D[N + 1], wk_xldl[N + 1], wk_zldl[N + 1];
static c_float wk_L[(N + 1) * (N + 2) / 2];
static c_float wk_u[N], wk_xold[N], wk_v[N], wk_Mu[NROWS - N], wk_dupper[NROWS], wk_dlower[NROWS];
static int wk_WS[N + 1], wk_prox_mask[N], wk_sense[NROWS];
static unsigned short qp_axis_sense[3][NROWS];   /* DAQP's constraint states per axis */
static c_float qp_x_out[N];

/* Scratch of qm_plan. */
static real_t w_lim[N][3];       /* predicted |c|, then the snap half-widths, per stage and axis */
static real_t w_afree[N];        /* free response a(k+1..k+N) = Ma x(k) of the axis in hand */
static c_float w_l[NROWS], w_u[NROWS];
static c_float w_ustar[N];       /* the unconstrained minimiser U* of the axis in hand */
static real_t w_apred[N];        /* the accelerations a(k+1..k+N) of U*'s states */
#if QM_JERK_BOX
static real_t w_jlim[N];         /* the jerk box's half-widths per stage (the same on every axis), m/s^3 */
static real_t w_jfree[N];        /* free response j(k+1..k+N) = Mj x(k) of the axis in hand */
static real_t w_jpred[N];        /* the jerks j(k+1..k+N) of U*'s states */
/* model_run's jerk output (NULL: none) and, with check, the jerk box w_jlim */
#define QM_JERK_PARAM , real_t *j_out
#define QM_JERK_ARG(p) , p
#else
#define QM_JERK_PARAM
#define QM_JERK_ARG(p)
#endif
#if QM_BOX_ADAPTIVE
/* constraints.adaptive_accel_box: the acceleration box per stage and axis, m/s^2 */
static real_t w_alo[N][3], w_ahi[N][3];
#define QM_BOX_STRIDE 3
#define QM_BOX_LO(i) (&w_alo[0][i])
#define QM_BOX_HI(i) (&w_ahi[0][i])
#else
#define QM_BOX_STRIDE 0   /* the fixed box: the same bounds at every stage */
#define QM_BOX_LO(i) (&QM_ACCEL_LO[i])
#define QM_BOX_HI(i) (&QM_ACCEL_HI[i])
#endif

static real_t rmax(real_t a, real_t b) { return b > a ? b : a; }   /* Python's max(a, b) */
static real_t rmin(real_t a, real_t b) { return b < a ? b : a; }   /* Python's min(a, b) */
static real_t rclip(real_t x, real_t lo, real_t hi)               /* np.clip of a float */
{
    if (x < lo) x = lo;
    if (x > hi) x = hi;
    return x;
}
static int finite(real_t x) { return x == x && x - x == 0; }

#if defined(__GNUC__)
#define QM_NOINLINE __attribute__((noinline))   /* a hot loop keeps its registers */
#else
#define QM_NOINLINE
#endif

/* ------------------------------------------------------------------------------------ */
/* The QP backend: backends.DAQPSolver on DAQP's LDP, without its setup on the target.    */
/* ------------------------------------------------------------------------------------ */
/* The workspace DAQP's allocate_daqp_workspace, allocate_daqp_ldp and setup_daqp_ldp leave
 * (api.c), on static arrays and the const tables of its setup. */
static void qp_workspace_init(void)
{
    DAQPWorkspace *w = &qp_work;
    int k;
    memset(w, 0, sizeof(*w));
    daqp_default_settings(&qp_settings);
    qp_settings.iter_limit = QM_QP_MAX_ITER;
    w->settings = &qp_settings;
    memset(&qp_prob, 0, sizeof(qp_prob));
    qp_prob.n = N;
    qp_prob.m = NROWS;
    qp_prob.ms = N;
    qp_prob.H = NULL;                              /* factorised at export: R^-1 is in QM_DAQP_RINV */
    qp_prob.A = (c_float *)QM_PA;                  /* read by DAQP's refinement of x */
    qp_prob.f = qp_f;
    qp_prob.bupper = qp_bu;
    qp_prob.blower = qp_bl;
    qp_prob.sense = NULL;
    w->qp = &qp_prob;
    w->n = N;
    w->m = NROWS;
    w->ms = N;
    w->lam = wk_lam;
    w->lam_star = wk_lam_star;
    w->WS = wk_WS;
    w->D = wk_D;
    w->xldl = wk_xldl;
    w->zldl = wk_zldl;
    w->L = wk_L;
    for (k = 0; k < N; k++) wk_u[k] = 0;
    w->u = wk_u;
    w->x = wk_u;
    w->xold = wk_xold;
    for (k = 0; k < N; k++) wk_prox_mask[k] = 0;
    w->prox_mask = wk_prox_mask;
    w->n_prox = 0;
    w->outer_iter = 1;
    w->scaling = (c_float *)QM_DAQP_SCALING;       /* DAQP reads M, R^-1 and the scaling only */
    w->M = (c_float *)QM_DAQP_M;
    w->Rinv = (c_float *)QM_DAQP_RINV;
    w->RinvD = NULL;
    w->Mu = wk_Mu;
    w->dupper = wk_dupper;
    w->dlower = wk_dlower;
    w->sense = wk_sense;
    w->v = wk_v;
    w->state = QM_DAQP_STATE;
    reset_daqp_workspace(w);
}

static void qp_reset_axis(int i)     /* DAQPSolver._new_model: the constraint states after setup */
{
    int k;
    for (k = 0; k < NROWS; k++) qp_axis_sense[i][k] = (unsigned short)QM_DAQP_SENSE0[k];
}

/* The warm start of axis i's solve: the working set of its previous plan's solve moved
 * QM_WS_SHIFT stages earlier (the plan period in samples: stage k + shift of the previous plan
 * is stage k of this one), in each block of DAQP's rows (the N snap bounds, then the N
 * acceleration rows); the last stages keep the previous plan's last stage's state. Without a
 * previous DAQP solve (the shortcut or the fallback settled the axis) the solve starts from
 * setup's states. DAQP's dual active-set method reaches the same minimiser from any working set
 * (it drops a constraint whose multiplier is negative), so only the iterations depend on it. */
static void qp_warm_start(int i)
{
    int b, k;
    if (!S.qp_prev[i]) {
        qp_reset_axis(i);
        return;
    }
    for (b = 0; b < NROWS; b += N) {
        unsigned short *s = qp_axis_sense[i] + b;
        for (k = 0; k < N; k++) s[k] = k + QM_WS_SHIFT < N ? s[k + QM_WS_SHIFT] : s[N - 1];
    }
}

/* DAQP's d = S (b + A R^-1 v) of its LDP (daqp_update_d), from A R^-1 v = -A U*: U* on the
 * simple bounds, Pa U* = a(U*) - a_free on the acceleration rows (the states of U*, Eq. 9),
 * instead of DAQP's (2N x N) product with M. */
static void ldp_d(DAQPWorkspace *w)
{
    int k;
    w->reuse_ind = 0;
    for (k = 0; k < N; k++) {
        const c_float s = QM_DAQP_SCALING[k], sg = QM_DAQP_SCALING[N + k];
        const c_float au = w_apred[k] - w_afree[k];
        wk_dupper[k] = (qp_bu[k] - w_ustar[k]) * s;
        wk_dlower[k] = (qp_bl[k] - w_ustar[k]) * s;
        wk_dupper[N + k] = (qp_bu[N + k] - au) * sg;
        wk_dlower[N + k] = (qp_bl[N + k] - au) * sg;
#if QM_JERK_BOX
        {   /* Pj U* = j(U*) - j_free on the jerk rows */
            const c_float sj = QM_DAQP_SCALING[2 * N + k], ju = w_jpred[k] - w_jfree[k];
            wk_dupper[2 * N + k] = (qp_bu[2 * N + k] - ju) * sj;
            wk_dlower[2 * N + k] = (qp_bl[2 * N + k] - ju) * sj;
        }
#endif
    }
}

/* ldp2qp_solution: x = R^-1 (u - v) (in place: DAQP's x is its u), with rinv_apply_neg's
 * four partial sums instead of daqp_apply_Rinv's one; the multipliers scaled back. */
static void rinv_apply_neg(const c_float *v, c_float *y);
static void qp_solution(DAQPWorkspace *w)
{
    int k;
    for (k = 0; k < N; k++) w->x[k] = w->v[k] - w->u[k];
    rinv_apply_neg(w->x, w->x);   /* row i reads entries i.. and writes entry i: in place is exact */
    for (k = 0; k < w->n_active; k++) w->lam_star[k] *= w->scaling[w->WS[k]];
}

/* Whether x meets every active row of the working set to the round-off of evaluating it:
 * |a_i' x - b_i| <= gamma(N + 1) (|a_i|' |x| + |b_i|), with gamma(n) = n u / (1 - n u) and u
 * the unit round-off of c_float (the forward error bound of the residual's own evaluation).
 * DAQP's refinement of x (daqp_refine_primal) is a Newton step on exactly these residuals: a
 * residual below that bound is indistinguishable from zero, so the step it would take is
 * round-off too, and it is skipped. The KKT conditions' other parts hold on exit of daqp_ldp
 * (stationarity by x = R^-1 (u - v), dual feasibility and the inactive rows by its last
 * iteration). Row order: DAQP's (N snap bounds, then the general rows of QM_PA). */
static int active_rows_hold(const DAQPWorkspace *w)
{
    const c_float u = (c_float)(sizeof(c_float) == sizeof(float) ? FLT_EPSILON : DBL_EPSILON) / 2;
    const c_float g = (N + 1) * u / (1 - (N + 1) * u);
    int i, j;
    for (i = 0; i < w->n_active; i++) {
        const int id = w->WS[i];
        const c_float b = (wk_sense[id] & DAQP_LOWER) ? qp_bl[id] : qp_bu[id];
        c_float ax, mag;
        if (id < N) {
            ax = w->x[id];
            mag = ax < 0 ? -ax : ax;
        } else {
            const c_float *row = QM_PA + (id - N) * N;
            ax = 0;
            mag = 0;
            for (j = 0; j < N; j++) {
                const c_float t = row[j] * w->x[j];
                ax += t;
                mag += t < 0 ? -t : t;
            }
        }
        if ((ax - b < 0 ? b - ax : ax - b) > g * (mag + (b < 0 ? -b : b))) return 0;
    }
    return 1;
}

/* daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d) and daqp_solve for this LDP (no equality
 * elimination, branch and bound, hierarchy, AVI or proximal term: the setup at export found
 * none), starting from axis i's constraint states. q is in qp_f and v = R^-T q in the
 * workspace (linear_term); l, u in quadmpc's row order (Eq. 17, then Eq. 19). */
static int qp_update_solve(int i, const c_float *l, const c_float *u, DAQPResult *res)
{
    DAQPWorkspace *w = &qp_work;
    int k, flag;
    for (k = 0; k < N; k++) {   /* DAQP wants finite bounds; DAQP_INF is its "no bound" */
        qp_bl[k] = rmax(l[N + k], -(c_float)DAQP_INF);   /* np.maximum: a NaN stays (checked before) */
        qp_bu[k] = rmin(u[N + k], (c_float)DAQP_INF);
        qp_bl[N + k] = rmax(l[k], -(c_float)DAQP_INF);
        qp_bu[N + k] = rmin(u[k], (c_float)DAQP_INF);
#if QM_JERK_BOX
        qp_bl[2 * N + k] = rmax(l[2 * N + k], -(c_float)DAQP_INF);   /* the jerk rows keep their place */
        qp_bu[2 * N + k] = rmin(u[2 * N + k], (c_float)DAQP_INF);
#endif
    }
    for (k = 0; k < NROWS; k++) wk_sense[k] = qp_axis_sense[i][k];
    reset_daqp_workspace(w);
    w->state &= ~(DAQP_STATE_UNCONSTRAINED | DAQP_STATE_NOISE_FLOOR);
    memset(res, 0, sizeof(*res));
    res->x = qp_x_out;
    res->lam = NULL;                               /* the multipliers are not used */
    flag = daqp_check_bounds(w, qp_bu, qp_bl);
    if (flag < 0) {
        reset_daqp_workspace(w);
        return flag;
    }
    ldp_d(w);
    flag = daqp_reactivate_constraints(w);
    if (flag < 0) return flag;
    w->outer_iter = 1;
    res->exitflag = daqp_ldp(w);
    if (res->exitflag > 0) {
        qp_solution(w);
        if (!active_rows_hold(w)) daqp_refine_primal(w);
        if ((w->state & DAQP_STATE_NOISE_FLOOR) && daqp_violates_hard(w)) res->exitflag = DAQP_EXIT_OPTIMAL_INEXACT;
    }
    daqp_extract_result(res, w);
    for (k = 0; k < NROWS; k++) qp_axis_sense[i][k] = (unsigned short)wk_sense[k];
    return 0;
}

/* DAQPSolver.solve: returns 1 if solved, writes U. */
static int qp_solve(int i, const c_float *l, const c_float *u, c_float *U)
{
    DAQPResult res;
    int k, flag = qp_update_solve(i, l, u, &res);
    if (flag < 0) {
        S.exitflag[i] = flag;
        return 0;
    }
    if (res.exitflag != 1 && res.exitflag != -1) {   /* not infeasible: retry once from scratch */
        qp_reset_axis(i);
        qp_update_solve(i, l, u, &res);
    }
    S.exitflag[i] = res.exitflag;
    S.iterations[i] = res.iter;
    for (k = 0; k < N; k++) U[k] = qp_x_out[k];
    return res.exitflag == 1;
}

/* ------------------------------------------------------------------------------------ */
/* The MPC: LinearMPC.solve for box="fixed" or "adaptive", snap_box="thrust-aligned", cost="increment". */
/* ------------------------------------------------------------------------------------ */
/* x(k+1) = A x(k) + B u(k) for one axis (Eq. 9), the sums of _kernel.propagate in its order;
 * A of Eq. (10) is upper triangular (the generator refuses another), so its zero terms are
 * left out. y may be x. */
static void model_step(const real_t *x, real_t u, real_t *y)
{
    const real_t *A = QM_MODEL_A, *B = QM_MODEL_B;
    real_t x0 = x[0], x1 = x[1], x2 = x[2], x3 = x[3];
    y[0] = B[0] * u + A[0] * x0 + A[1] * x1 + A[2] * x2 + A[3] * x3;
    y[1] = B[1] * u + A[5] * x1 + A[6] * x2 + A[7] * x3;
    y[2] = B[2] * u + A[10] * x2 + A[11] * x3;
    y[3] = B[3] * u + A[15] * x3;
}

/* N steps of Eq. (9) from x0 with the snaps U (NULL: zero), model_step's sums with A and B
 * held in registers: the positions into p_out, the accelerations into a_out[k * a_stride]
 * (either may be NULL); with check, 0 as soon as an acceleration leaves the box of Eq. (17),
 * [lo[k * box_stride], hi[k * box_stride]] at stage k + 1. With a jerk box also the jerks into
 * j_out (or NULL), and with check 0 as soon as a jerk leaves [-w_jlim[k], w_jlim[k]]
 * (_kernel.unconstrained's jerk rows). */
static int model_run(const real_t *x0, const c_float *U, real_t *p_out, real_t *a_out, int a_stride, int check,
                     const real_t *lo, const real_t *hi, int box_stride QM_JERK_PARAM)
{
    const real_t *A = QM_MODEL_A, *B = QM_MODEL_B;
    const real_t a00 = A[0], a01 = A[1], a02 = A[2], a03 = A[3], a11 = A[5], a12 = A[6], a13 = A[7];
    const real_t a22 = A[10], a23 = A[11], a33 = A[15], b0 = B[0], b1 = B[1], b2 = B[2], b3 = B[3];
    real_t s0 = x0[0], s1 = x0[1], s2 = x0[2], s3 = x0[3];
    int k;
#if !QM_BOX_ADAPTIVE
    const real_t lo0 = check ? lo[0] : 0, hi0 = check ? hi[0] : 0;
    (void)box_stride;
#endif
    for (k = 0; k < N; k++) {
        real_t u = U != NULL ? U[k] : 0;
        real_t y0 = b0 * u + a00 * s0 + a01 * s1 + a02 * s2 + a03 * s3;
        real_t y1 = b1 * u + a11 * s1 + a12 * s2 + a13 * s3;
        real_t y2 = b2 * u + a22 * s2 + a23 * s3;
        s3 = b3 * u + a33 * s3;
        s0 = y0;
        s1 = y1;
        s2 = y2;
        if (p_out != NULL) p_out[k] = s0;
        if (a_out != NULL) a_out[k * a_stride] = s2;
#if QM_JERK_BOX
        if (j_out != NULL) j_out[k] = s3;
        if (check && (s3 < 0 ? -s3 : s3) > w_jlim[k]) return 0;
#endif
        if (check) {
#if QM_BOX_ADAPTIVE
            if (s2 < lo[k * box_stride] || s2 > hi[k * box_stride]) return 0;
#else
            if (s2 < lo0 || s2 > hi0) return 0;   /* the fixed box, held in registers */
#endif
        }
    }
    return 1;
}

/* The state of the stored plan at sample k of axis i: x0 propagated by its snaps (Plan.states) */
static void plan_state(int k, int i, real_t *s)
{
    int c, j;
    for (c = 0; c < 4; c++) s[c] = S.plan_x0[i][c];
    for (j = 0; j < k; j++) model_step(s, S.plan_snaps[j][i], s);
}

/* U of axis i becomes the plan's: its snaps, and with states the accelerations a(k..k+N) of
 * its states (unconstrained_axis has them already) */
static void store_axis(int i, const real_t (*x)[4], const c_float *U, int states)
{
    int r;
    if (states) model_run(x[i], U, NULL, &S.plan_accel[1][i], 3, 0, NULL, NULL, 0 QM_JERK_ARG(NULL));
    S.plan_accel[0][i] = x[i][2];
    for (r = 0; r < N; r++) S.plan_snaps[r][i] = U[r];
    S.u_prev[i] = U[0];
}

/* v = R^-T q into DAQP's workspace (daqp_update_v's v for its normalised R^-1 of the N simple
 * bounds: R^-1 row j is scaled by scaling[j]), four rows of the packed R^-1 per sweep */
static QM_NOINLINE void rinv_t_apply(const c_float *q, c_float *v)
{
    const c_float *R = QM_DAQP_RINV, *sc = QM_DAQP_SCALING;   /* row j at R: its N - j entries */
    int i, j;
    for (i = 0; i < N; i++) v[i] = 0;
    for (j = 0; j + 3 < N; j += 4) {
        const c_float f0 = q[j] / sc[j], f1 = q[j + 1] / sc[j + 1], f2 = q[j + 2] / sc[j + 2];
        const c_float f3 = q[j + 3] / sc[j + 3];
        const c_float *r0 = R, *r1 = r0 + (N - j), *r2 = r1 + (N - j - 1), *r3 = r2 + (N - j - 2);
        v[j] += r0[0] * f0;
        v[j + 1] += r0[1] * f0 + r1[0] * f1;
        v[j + 2] += r0[2] * f0 + r1[1] * f1 + r2[0] * f2;
        r0 += 3;
        r1 += 2;
        r2 += 1;
        for (i = j + 3; i < N; i++) v[i] += *r0++ * f0 + *r1++ * f1 + *r2++ * f2 + *r3++ * f3;
        R = r3;
    }
    for (; j < N; j++) {
        const c_float f = q[j] / sc[j];
        for (i = j; i < N; i++) v[i] += *R++ * f;
    }
}

/* y = -R^-1 v (daqp_apply_Rinv of -v, the normalisation undone), four partial sums per row */
static QM_NOINLINE void rinv_apply_neg(const c_float *v, c_float *y)
{
    const c_float *R = QM_DAQP_RINV;
    int i, n;
    for (i = 0; i < N; i++) {
        c_float s0 = 0, s1 = 0, s2 = 0, s3 = 0;
        const c_float *vj = v + i;
        for (n = N - i; n >= 4; n -= 4) {
            s0 += R[0] * vj[0];
            s1 += R[1] * vj[1];
            s2 += R[2] * vj[2];
            s3 += R[3] * vj[3];
            R += 4;
            vj += 4;
        }
        for (; n > 0; n--) s0 += *R++ * *vj++;
        y[i] = -(((s0 + s1) + (s2 + s3)) / QM_DAQP_SCALING[i]);
    }
}

/* Eq. (21)'s linear term of axis i into qp_f, q = -2 Pp' G1 (Gamma - Mp x(k)) + q_u u(k-1),
 * with Pp' y = B' mu by the adjoint of Eq. (9): mu(N) = 0, mu(j-1) = A' mu(j) + e_p y(j) (the
 * j-th position row of Pp is e_p' A^(j-1-l) B, Eq. 12); and the free response of Eq. (12),
 * x(k+1) = A x(k) with U = 0, its accelerations Ma x(k) into w_afree. Then DAQP's v = R^-T q
 * and the unconstrained minimiser U* into w_ustar. */
static void linear_term(int i, const real_t (*ref)[3], const real_t (*x)[4])
{
    const real_t *A = QM_MODEL_A, *B = QM_MODEL_B;
    const real_t a00 = A[0], a01 = A[1], a02 = A[2], a03 = A[3], a11 = A[5], a12 = A[6], a13 = A[7];
    const real_t a22 = A[10], a23 = A[11], a33 = A[15], b0 = B[0], b1 = B[1], b2 = B[2], b3 = B[3];
    const real_t up = S.u_prev[i];
    real_t p_free[N], m0 = 0, m1 = 0, m2 = 0, m3 = 0;
    int k;
    model_run(x[i], NULL, p_free, w_afree, 1, 0, NULL, NULL, 0 QM_JERK_ARG(w_jfree));
    for (k = N - 1; k >= 0; k--) {                 /* mu = A' mu + e_p y, A upper triangular */
        real_t n3 = a03 * m0 + a13 * m1 + a23 * m2 + a33 * m3;
        real_t n2 = a02 * m0 + a12 * m1 + a22 * m2;
        real_t n1 = a01 * m0 + a11 * m1;
        m0 = a00 * m0 + QM_G1[k] * (ref[k][i] - p_free[k]);
        m1 = n1;
        m2 = n2;
        m3 = n3;
        qp_f[k] = -2 * (b0 * m0 + b1 * m1 + b2 * m2 + b3 * m3) + QM_Q_U[k] * up;
    }
    rinv_t_apply(qp_f, wk_v);
    rinv_apply_neg(wk_v, w_ustar);                 /* U* = -H^-1 q = -R^-1 v */
}

/* _kernel.unconstrained for axis i: whether U* (linear_term) meets every bound of Eq. (19),
 * then of Eq. (17) (the accelerations of its states) and of the jerk box (its jerks); if it
 * does, it is the axis's plan. */
static int unconstrained_axis(int i, const real_t (*x)[4])
{
    int r;
    for (r = 0; r < N; r++) {
        real_t U = w_ustar[r];
        if ((U < 0 ? -U : U) > w_lim[r][i]) return 0;
    }
    if (!model_run(x[i], w_ustar, NULL, &S.plan_accel[1][i], 3, 1, QM_BOX_LO(i), QM_BOX_HI(i), QM_BOX_STRIDE
                   QM_JERK_ARG(NULL)))
        return 0;
    store_axis(i, x, w_ustar, 0);
    return 1;
}

/* _kernel.predicted_thrust_accel (use_ref=True) */
static void predicted_thrust_accel(const real_t (*ref)[3])
{
    int r, i;
    const real_t h2 = QM_TS * QM_TS;
    for (r = 0; r < N; r++) {
        int k = r < 1 ? 1 : r;
        int kp = r + 2 < N ? r + 2 : N;
        if (k > N - 2) k = N - 2;
        for (i = 0; i < 3; i++) {
            real_t c = (ref[k + 1][i] - 2 * ref[k][i] + ref[k - 1][i]) / h2;
            if (i == 2) c += QM_G;
            c = c < 0 ? -c : c;
            if (S.have_prev_snaps) {
                real_t cp = S.plan_accel[kp][i] + (i == 2 ? QM_G : 0);
                c = rmax(c, cp < 0 ? -cp : cp);
            }
            w_lim[r][i] = c;
        }
    }
}

#if QM_JERK_BOX
/* LinearMPC.jerk_bounds: per stage rate_limit max(|c|, thrust_min / m), c the previous plan's
 * thrust acceleration one step on (predicted_thrust_accel with use_ref=False), the reference's
 * at the first solve; the same half-width on every axis. Before any axis of this plan is stored. */
static void jerk_bounds(const real_t (*ref)[3])
{
    int r, i;
    const real_t h2 = QM_TS * QM_TS;
    for (r = 0; r < N; r++) {
        int k = r < 1 ? 1 : r;
        int kp = r + 2 < N ? r + 2 : N;
        real_t c[3], n;
        if (k > N - 2) k = N - 2;
        for (i = 0; i < 3; i++) {
            real_t ci;
            if (S.have_prev_snaps) {
                ci = S.plan_accel[kp][i] + (i == 2 ? QM_G : 0);
            } else {
                ci = (ref[k + 1][i] - 2 * ref[k][i] + ref[k - 1][i]) / h2;
                if (i == 2) ci += QM_G;
            }
            c[i] = ci < 0 ? -ci : ci;
        }
        n = QM_SQRT(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        w_jlim[r] = QM_RATE_LIMIT * rmax(n, QM_JERK_FLOOR);
    }
}
#endif

#if QM_BOX_ADAPTIVE
/* constraints.adaptive_accel_box from the predicted |c| per stage (w_lim, before
 * thrust_aligned_limits overwrites it), in numpy's order of operations: d = |c| / Tm, scaled to
 * norm QM_ADAPTIVE_MAX_SHARE when larger; shares s_i = sqrt(d_i^2 + (1 - |d|^2) / 3); the box
 * [-s Tm, s Tm], its z bounds on c_z = a_z + g with c_z >= thrust_min / m upright (inverted:
 * c_z in [-s_z Tm, s_z Tm]). */
static void adaptive_box(void)
{
    int r, i;
    for (r = 0; r < N; r++) {
        real_t d[3], norm, slack;
        for (i = 0; i < 3; i++) d[i] = w_lim[r][i] / QM_ADAPTIVE_TM;
        norm = QM_SQRT(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        if (norm > QM_ADAPTIVE_MAX_SHARE) {
            real_t f = QM_ADAPTIVE_MAX_SHARE / rmax(norm, QM_TINY);
            for (i = 0; i < 3; i++) d[i] = d[i] * f;
        }
        slack = 1 - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        for (i = 0; i < 3; i++) {
            w_ahi[r][i] = QM_SQRT(d[i] * d[i] + slack / 3) * QM_ADAPTIVE_TM;
            w_alo[r][i] = -w_ahi[r][i];
        }
#if !QM_INVERTED
        w_alo[r][2] = QM_ADAPTIVE_CZ_MIN;
#endif
        w_ahi[r][2] -= QM_G;
        w_alo[r][2] -= QM_G;
    }
}
#endif

/* _kernel.thrust_aligned_limits: the snap half-widths from the |c| of each stage, in place */
static void thrust_aligned_limits(real_t Sb, real_t rot)
{
    int r, i;
    for (r = 0; r < N; r++) {
        real_t c[3];
        real_t n = QM_SQRT(w_lim[r][0] * w_lim[r][0] + w_lim[r][1] * w_lim[r][1] + w_lim[r][2] * w_lim[r][2]);
        real_t m = rmax(n, QM_NORM_FLOOR);
        for (i = 0; i < 3; i++) c[i] = w_lim[r][i];
        for (i = 0; i < 3; i++) {
            real_t d = c[i] / m;
            w_lim[r][i] = Sb * d + n * rot * QM_SQRT(rmin(rmax(1 - d * d, 0), 1));
        }
    }
}

/* _kernel.snap_bounds and constraints.snap_bound: S = max(S_hi, -S_lo, 0), Eqs. (19)-(20) */
static real_t snap_bound(const real_t *w, const real_t *wd)
{
    int i;
    real_t hi = 0, lo = 0, k;
    for (i = 0; i < 4; i++) {
        real_t d2 = wd[i] * wd[i];
        hi += w[i] * QM_K_M * (QM_OMEGA_MAX - w[i]) + d2;
        lo += w[i] * QM_K_M * (QM_OMEGA_MIN - w[i]) + d2;
    }
    k = 2 * QM_K_F / QM_MASS;
    hi = k * hi;
    lo = k * lo;
    return rmax(rmax(hi, -lo), 0);
}

/* _kernel.qp_axis: the bounds of axis i, quadmpc's row order (Eq. 17, Eq. 19, the jerk box);
 * q in qp_f and the free response in w_afree and w_jfree (linear_term) */
static void qp_axis(int i)
{
    int r;
    for (r = 0; r < N; r++) {
        real_t a_free = w_afree[r];
        w_l[r] = QM_BOX_LO(i)[r * QM_BOX_STRIDE] - a_free;   /* Eq. (17) */
        w_u[r] = QM_BOX_HI(i)[r * QM_BOX_STRIDE] - a_free;
        w_l[N + r] = -w_lim[r][i];                 /* Eq. (19) */
        w_u[N + r] = w_lim[r][i];
#if QM_JERK_BOX
        w_l[2 * N + r] = -w_jlim[r] - w_jfree[r];  /* the jerk box */
        w_u[2 * N + r] = w_jlim[r] - w_jfree[r];
#endif
    }
}

static int valid_qp(void)       /* fallback.invalid_qp_data == "" */
{
    int r;
    for (r = 0; r < N; r++)
        if (!finite(qp_f[r])) return 0;
    for (r = 0; r < NROWS; r++)
        if (w_l[r] != w_l[r] || w_u[r] != w_u[r] || w_l[r] > w_u[r]) return 0;
    return 1;
}

/* fallback.recover_axis with relax_acceleration_box: the acceleration box dropped on the
 * leading stages, in place (QM_RELAXED_STAGES grows, so each retry keeps the previous one's) */
static void recover_axis(int i, int relax, c_float *U)
{
    int r, j, any_finite = 0;
    if (relax) {
        for (r = 0; r < N; r++)
            if (finite(w_l[r])) any_finite = 1;
    }
    if (relax && any_finite) {
        for (j = 0; j < QM_N_RELAXED; j++) {
            int m = QM_RELAXED_STAGES[j];
            int ok;
            for (r = 0; r < m; r++) {
                w_l[r] = -(c_float)INFINITY;
                w_u[r] = (c_float)INFINITY;
#if QM_JERK_BOX
                w_l[2 * N + r] = -(c_float)INFINITY;   /* the jerk box goes with it */
                w_u[2 * N + r] = (c_float)INFINITY;
#endif
            }
            ok = qp_solve(i, w_l, w_u, U);
            for (r = 0; ok && r < N; r++)
                if (!finite(U[r])) ok = 0;
            if (ok) return;
        }
    }
    if (S.have_prev_snaps) {                       /* fallback.shifted */
        for (r = 0; r < N - 1; r++) U[r] = S.plan_snaps[r + 1][i];
        U[N - 1] = S.plan_snaps[N - 1][i];
    } else {
        for (r = 0; r < N; r++) U[r] = 0;
    }
}

/* plan.plan_core: (p, v, a, j, s) of the stored plan at t, each per axis */
static void plan_core(real_t t, real_t p[3], real_t v[3], real_t a[3], real_t j[3], real_t s[3])
{
    int i, k, ks;
    real_t kf = QM_FLOOR((t - S.plan_t0) / S.plan_Ts + QM_SAMPLE_EPS);
    real_t tau;
    if (!(kf >= 0)) kf = 0;   /* also NaN */
    if (kf > N) kf = (real_t)N;
    k = (int)kf;
    tau = t - (S.plan_t0 + k * S.plan_Ts);
    ks = k < N - 1 ? k : N - 1;
    for (i = 0; i < 3; i++) {   /* plan_axis_nb: exactly its Horner forms */
        real_t st[4], p0, v0, a0, j0, sn;
        plan_state(k, i, st);
        p0 = st[0];
        v0 = st[1];
        a0 = st[2];
        j0 = st[3];
        sn = S.plan_snaps[ks][i];
        p[i] = p0 + tau * (v0 + tau * (a0 / 2 + tau * (j0 / 6 + tau * sn / 24)));
        v[i] = v0 + tau * (a0 + tau * (j0 / 2 + tau * sn / 6));
        a[i] = a0 + tau * (j0 + tau * sn / 2);
        j[i] = j0 + tau * sn;
        s[i] = sn;
    }
}

static int meas_finite(const qm_measurement_t *m)
{
    int i;
    for (i = 0; i < 3; i++)
        if (!finite(m->p_W[i]) || !finite(m->v_W[i]) || !finite(m->a_W[i]) || !finite(m->w_B[i])) return 0;
    for (i = 0; i < 9; i++)
        if (!finite(m->R_WB[i])) return 0;
    return 1;
}

int qm_plan(real_t t, const qm_measurement_t *meas, const real_t ref_positions[][3])
{
    real_t x[3][4];
    real_t pp[3], vv[3], aa[3], jj[3], ss[3];
    int i, r, c, failed = 0;
    real_t Sb;
    if (!S.ready) return QM_ERR_SETUP;
    /* MPCController._initial_accel_jerk: the previous plan's a and j at t, the measured a
     * and zero jerk at the first solve */
    if (S.have_plan) {
        plan_core(t, pp, vv, aa, jj, ss);
    } else {
        for (i = 0; i < 3; i++) {
            aa[i] = meas->a_W[i];
            jj[i] = 0;
        }
    }
    for (i = 0; i < 3; i++) {   /* x(k) per axis: [p, v, a, j] */
        x[i][0] = meas->p_W[i];
        x[i][1] = meas->v_W[i];
        x[i][2] = aa[i];
        x[i][3] = jj[i];
    }
    /* linear_mpc._inputs: every input finite (NonFiniteInput) */
    for (i = 0; i < 3; i++)
        for (r = 0; r < 4; r++)
            if (!finite(x[i][r])) return QM_ERR_INPUT;
    for (r = 0; r < N; r++)
        for (i = 0; i < 3; i++)
            if (!finite(ref_positions[r][i])) return QM_ERR_INPUT;
    for (i = 0; i < 4; i++)
        if (!finite(S.rpm_pred[i]) || !finite(S.rpm_rate[i])) return QM_ERR_INPUT;

    Sb = snap_bound(S.rpm_pred, S.rpm_rate);                 /* Eq. (19) at the motors' state */
    predicted_thrust_accel(ref_positions);                   /* LinearMPC.stage_bounds */
#if QM_JERK_BOX
    jerk_bounds(ref_positions);
#endif
#if QM_BOX_ADAPTIVE
    adaptive_box();
#endif
    thrust_aligned_limits(Sb, QM_ROTATION_LIMIT);
    /* Each axis in turn (the axes' QPs are independent): the unconstrained minimiser when it
     * meets every bound (exact without an active constraint), else DAQP, else the fallback.
     * The previous plan of an axis is kept until its own new plan is stored. */
    for (i = 0; i < 3; i++) {
        c_float U[N];
        int ok, bad;
        S.shortcut[i] = 0;
        S.exitflag[i] = 0;
        S.iterations[i] = 0;
        linear_term(i, ref_positions, (const real_t (*)[4])x);
        if (QM_SHORTCUT && unconstrained_axis(i, (const real_t (*)[4])x)) {
            S.shortcut[i] = 1;
            S.qp_prev[i] = 0;
            continue;
        }
        qp_axis(i);
        model_run(x[i], w_ustar, NULL, w_apred, 1, 0, NULL, NULL, 0 QM_JERK_ARG(w_jpred));
        bad = !valid_qp();
        ok = 0;
        if (!bad) {
            qp_warm_start(i);
            ok = qp_solve(i, w_l, w_u, U);
            for (r = 0; ok && r < N; r++)
                if (!finite(U[r])) ok = 0;
        }
        S.qp_prev[i] = ok;
        if (!ok) {
            recover_axis(i, !bad, U);
            failed++;
        }
        store_axis(i, (const real_t (*)[4])x, U, 1);
    }
    S.n_failures += failed;
    S.solver_ok = failed == 0;
    for (i = 0; i < 3; i++)
        for (c = 0; c < 4; c++) S.plan_x0[i][c] = x[i][c];
    S.plan_t0 = t;
    S.plan_Ts = QM_TS;
    S.have_plan = 1;
    S.have_prev_snaps = 1;
    return QM_OK;
}

real_t qm_plan_snaps(real_t snaps[][3])
{
    int r, i;
    for (r = 0; r < N; r++)
        for (i = 0; i < 3; i++) snaps[r][i] = S.plan_snaps[r][i];
    return S.plan_t0;
}

void qm_plan_box(real_t lo[][3], real_t hi[][3])
{
    int r, i;
    for (r = 0; r < N; r++)
        for (i = 0; i < 3; i++) {
            lo[r][i] = QM_BOX_LO(i)[r * QM_BOX_STRIDE];
            hi[r][i] = QM_BOX_HI(i)[r * QM_BOX_STRIDE];
        }
}

void qm_plan_jerk_box(real_t J[])
{
    int r;
    for (r = 0; r < N; r++) {
#if QM_JERK_BOX
        J[r] = w_jlim[r];
#else
        J[r] = (real_t)INFINITY;
#endif
    }
}

void qm_plan_info(int shortcut[3], int exitflag[3], int iterations[3])
{
    int i;
    for (i = 0; i < 3; i++) {
        shortcut[i] = S.shortcut[i];
        exitflag[i] = S.exitflag[i];
        iterations[i] = S.iterations[i];
    }
}

/* ------------------------------------------------------------------------------------ */
/* Flatness (Sec. 3.3): flatness.flat_core, upright branch (use_prev False); in inverted  */
/* flight after the first step flat_transported_nb (the heading transported).            */
/* ------------------------------------------------------------------------------------ */
static real_t dot3(const real_t *u, const real_t *v) { return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]; }
static void cross3(const real_t *u, const real_t *v, real_t *o)
{
    real_t o0 = u[1] * v[2] - u[2] * v[1], o1 = u[2] * v[0] - u[0] * v[2], o2 = u[0] * v[1] - u[1] * v[0];
    o[0] = o0;
    o[1] = o1;
    o[2] = o2;
}
static real_t norm3(const real_t *u) { return QM_SQRT(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]); }
static void mat_cols_vec(const real_t *c0, const real_t *c1, const real_t *c2, const real_t *v, real_t *o)
{
    o[0] = c0[0] * v[0] + c1[0] * v[1] + c2[0] * v[2];
    o[1] = c0[1] * v[0] + c1[1] * v[1] + c2[1] * v[2];
    o[2] = c0[2] * v[0] + c1[2] * v[1] + c2[2] * v[2];
}
static real_t reg_div(real_t num, real_t c, real_t eps) { return num * c / (c * c + eps * eps); }

typedef struct {
    real_t T, x_b[3], y_b[3], z_b[3], w[3], dw[3];
} flat_t;

#if QM_INVERTED
/* flatness.flat_transported_nb after z_b and T (acrobatic flight, Eqs. 35-36 and 39-41 with the
 * heading carried along): y_b the previous y_b made orthogonal to z_b, no turn about z_b
 * (w_z = dw_z = 0). No division by cos(theta): pitch 90 degrees is a regular point here. */
static void flat_transported(const real_t *j, const real_t *s, real_t T, flat_t *f)
{
    const real_t mass = QM_FLAT_MASS;
    real_t nz, pz, yb[3], n, zj, mT, h[3], T_dot, w_W[3], mj[3], ms[3], T_ddot, wh[3], tT, zeta[3];
    int k;
    nz = norm3(f->z_b);
    for (k = 0; k < 3; k++) f->z_b[k] = f->z_b[k] / nz;
    pz = dot3(S.y_prev, f->z_b);
    for (k = 0; k < 3; k++) yb[k] = S.y_prev[k] - pz * f->z_b[k];
    n = norm3(yb);
    if (n < QM_TRANSPORT_FLOOR) {   /* y_prev along the thrust: any y_b orthogonal to z_b continues */
        const real_t e_x[3] = {1, 0, 0};
        cross3(f->z_b, e_x, yb);
        n = norm3(yb);
    }
    for (k = 0; k < 3; k++) f->y_b[k] = yb[k] / n;
    cross3(f->y_b, f->z_b, f->x_b);
    zj = dot3(f->z_b, j);                                          /* Eq. (36) */
    mT = mass / T;
    for (k = 0; k < 3; k++) h[k] = mT * (j[k] - zj * f->z_b[k]);
    T_dot = mass * zj;
    f->w[0] = -dot3(h, f->y_b);
    f->w[1] = dot3(h, f->x_b);
    f->w[2] = 0;
    mat_cols_vec(f->x_b, f->y_b, f->z_b, f->w, w_W);
    for (k = 0; k < 3; k++) {
        mj[k] = mass * j[k];
        ms[k] = mass * s[k];
    }
    T_ddot = dot3(h, mj) + dot3(f->z_b, ms);                       /* Eq. (40) */
    cross3(w_W, h, wh);
    tT = 2 * T_dot;
    for (k = 0; k < 3; k++) zeta[k] = (ms[k] - T_ddot * f->z_b[k] - tT * h[k] - T * wh[k]) / T;
    f->dw[0] = -dot3(zeta, f->y_b);                                /* Eq. (41) */
    f->dw[1] = dot3(zeta, f->x_b);
    f->dw[2] = 0;
    f->T = T;
}
#endif

static void flat_core(const real_t *a, const real_t *j, const real_t *s, const qm_yaw_t *Y, flat_t *f)
{
    const real_t mass = QM_FLAT_MASS;
    real_t cx = a[0] + 0, cy = a[1] + 0, cz = a[2] + QM_FLAT_G;   /* c = a + g e3 */
    real_t c_norm, T, cyaw, syaw, x_c[3], y_c[3], n[3], n_norm, xc_xb, xc_zb, yc_yb;
    real_t zj, mT, h[3], T_dot, w_x, w_y, w_z, w_W[3], mj[3], ms[3], T_ddot, wh[3], tT, zeta[3];
    real_t dw_x, dw_y, w_x_ey[3], dy_b[3], r2, ddx_c[3], wc[3], Rwc[3], num;
    int k;
#if QM_INVERTED
    const int transport = S.have_prev;                            /* use_prev and transport */
#else
    const int transport = 0;
#endif
    if (!transport && cz < QM_C_MIN) cz = QM_C_MIN;                /* the upright clamp */
    c_norm = QM_SQRT(cx * cx + cy * cy + cz * cz);
    T = mass * rmax(c_norm, QM_C_MIN);
    if (c_norm > 0) {                                              /* Eq. (35) */
        f->z_b[0] = cx / c_norm;
        f->z_b[1] = cy / c_norm;
        f->z_b[2] = cz / c_norm;
    } else if (!transport) {
        f->z_b[0] = 0;
        f->z_b[1] = 0;
        f->z_b[2] = 1;
    } else {   /* no thrust direction: cross(cross(y_prev, e3), y_prev) */
        const real_t e3[3] = {0, 0, 1};
        real_t t1[3];
        cross3(S.y_prev, e3, t1);
        cross3(t1, S.y_prev, f->z_b);
    }
#if QM_INVERTED
    if (transport) {
        flat_transported(j, s, T, f);
        return;
    }
#endif
    cyaw = QM_COS(Y->yaw);
    syaw = QM_SIN(Y->yaw);
    x_c[0] = cyaw;
    x_c[1] = syaw;
    x_c[2] = 0;
    cross3(f->z_b, x_c, n);
    n_norm = norm3(n);
    if (n_norm > QM_EPS_AXIS) {
        for (k = 0; k < 3; k++) f->y_b[k] = n[k] / n_norm;          /* Eq. (35) */
    } else {
        real_t ref[3], rz, yb[3], nb;
        ref[0] = -syaw;
        ref[1] = cyaw;
        ref[2] = 0;
        rz = dot3(ref, f->z_b);
        for (k = 0; k < 3; k++) yb[k] = ref[k] - rz * f->z_b[k];
        nb = norm3(yb);
        for (k = 0; k < 3; k++) f->y_b[k] = yb[k] / nb;
    }
    cross3(f->y_b, f->z_b, f->x_b);

    y_c[0] = -syaw;
    y_c[1] = cyaw;
    y_c[2] = 0;
    xc_xb = dot3(x_c, f->x_b);
    xc_zb = dot3(x_c, f->z_b);
    yc_yb = dot3(y_c, f->y_b);

    /* Eq. (36): first derivative (first_derivative_nb) */
    zj = dot3(f->z_b, j);
    mT = mass / T;
    for (k = 0; k < 3; k++) h[k] = mT * (j[k] - zj * f->z_b[k]);
    T_dot = mass * zj;
    w_x = -dot3(h, f->y_b);
    w_y = dot3(h, f->x_b);
    w_z = reg_div(Y->yaw_rate * yc_yb + w_x * xc_zb, xc_xb, QM_EPS_COS);   /* Eq. (38) */
    f->w[0] = w_x;
    f->w[1] = w_y;
    f->w[2] = w_z;
    mat_cols_vec(f->x_b, f->y_b, f->z_b, f->w, w_W);

    /* Eqs. (39)-(41): second derivative (second_derivative_nb) */
    for (k = 0; k < 3; k++) {
        mj[k] = mass * j[k];
        ms[k] = mass * s[k];
    }
    T_ddot = dot3(h, mj) + dot3(f->z_b, ms);                       /* Eq. (40) */
    cross3(w_W, h, wh);
    tT = 2 * T_dot;
    for (k = 0; k < 3; k++) zeta[k] = (ms[k] - T_ddot * f->z_b[k] - tT * h[k] - T * wh[k]) / T;
    dw_x = -dot3(zeta, f->y_b);                                    /* Eq. (41) */
    dw_y = dot3(zeta, f->x_b);

    /* Eq. (42): second derivative of x_c . y_b = 0 */
    w_x_ey[0] = -w_z;
    w_x_ey[1] = 0;
    w_x_ey[2] = w_x;
    mat_cols_vec(f->x_b, f->y_b, f->z_b, w_x_ey, dy_b);
    r2 = Y->yaw_rate * Y->yaw_rate;
    for (k = 0; k < 3; k++) ddx_c[k] = Y->yaw_acc * y_c[k] - r2 * x_c[k];
    cross3(f->w, w_x_ey, wc);
    mat_cols_vec(f->x_b, f->y_b, f->z_b, wc, Rwc);
    num = dot3(ddx_c, f->y_b) + 2 * Y->yaw_rate * dot3(y_c, dy_b) + dot3(x_c, Rwc) + dw_x * xc_zb;
    f->dw[0] = dw_x;
    f->dw[1] = dw_y;
    f->dw[2] = reg_div(num, xc_xb, QM_EPS_COS);                    /* Eq. (42) */
    f->T = T;
}

/* ------------------------------------------------------------------------------------ */
/* Eq. (27): attitude.torque_core with so3.rotation_error_nb and so3.angle_log_nb.       */
/* ------------------------------------------------------------------------------------ */
static void angle_log(const real_t *e, real_t *theta_out, real_t *xi)
{
    real_t ct = (real_t)0.5 * (e[0] + e[4] + e[8] - 1);
    real_t theta = QM_ACOS(rmin(1, rmax(-1, ct)));
    real_t sw[3], f;
    sw[0] = (real_t)0.5 * (e[7] - e[5]);   /* sin(theta) n */
    sw[1] = (real_t)0.5 * (e[2] - e[6]);
    sw[2] = (real_t)0.5 * (e[3] - e[1]);
    *theta_out = theta;
    if (theta < QM_LOG_SMALL) {
        f = 1 + theta * theta / 6;
        xi[0] = f * sw[0];
        xi[1] = f * sw[1];
        xi[2] = f * sw[2];
        return;
    }
    if (QM_PI - theta > QM_LOG_NEAR_PI) {
        f = theta / QM_SIN(theta);
        xi[0] = f * sw[0];
        xi[1] = f * sw[1];
        xi[2] = f * sw[2];
        return;
    }
    {   /* near pi: the axis from the largest column of n n^T = (sym(R) - cos I) / (1 - cos) */
        real_t cc = rmin(1, rmax(-1, ct)), den = 1 - cc;
        real_t b00 = (e[0] - cc) / den, b11 = (e[4] - cc) / den, b22 = (e[8] - cc) / den;
        real_t s01 = (real_t)0.5 * (e[1] + e[3]) / den, s02 = (real_t)0.5 * (e[2] + e[6]) / den;
        real_t s12 = (real_t)0.5 * (e[5] + e[7]) / den;
        real_t best = b00, col[3], r, nv[3], nn;
        int k = 0;
        if (best == best) {
            if (b11 > best || b11 != b11) {
                k = 1;
                best = b11;
            }
            if (best == best && (b22 > best || b22 != b22)) {
                k = 2;
                best = b22;
            }
        }
        if (k == 0) {
            col[0] = b00; col[1] = s01; col[2] = s02;
        } else if (k == 1) {
            col[0] = s01; col[1] = b11; col[2] = s12;
        } else {
            col[0] = s02; col[1] = s12; col[2] = b22;
        }
        r = QM_SQRT(rmax(best, QM_TINY));
        nv[0] = col[0] / r;
        nv[1] = col[1] / r;
        nv[2] = col[2] / r;
        nn = norm3(nv);
        nv[0] /= nn;
        nv[1] /= nn;
        nv[2] /= nn;
        if (dot3(nv, sw) < 0) {
            nv[0] = -nv[0];
            nv[1] = -nv[1];
            nv[2] = -nv[2];
        }
        xi[0] = theta * nv[0];
        xi[1] = theta * nv[1];
        xi[2] = theta * nv[2];
    }
}

static void torque(const real_t *R, const real_t *w, const flat_t *f, real_t *tq)
{
    real_t e[9], theta, xi[3], w_e[3], Jw[3], cr[3], zeta_J[3], robust, dw_cmd[3];
    const real_t *J = QM_INERTIA;
    int i;
    for (i = 0; i < 3; i++) {   /* R_e = R^T R^d (Eq. 24): e_ij = (column i of R) . d_j */
        real_t ri[3];
        ri[0] = R[0 + i];
        ri[1] = R[3 + i];
        ri[2] = R[6 + i];
        e[3 * i + 0] = dot3(ri, f->x_b);
        e[3 * i + 1] = dot3(ri, f->y_b);
        e[3 * i + 2] = dot3(ri, f->z_b);
    }
    angle_log(e, &theta, xi);                                     /* Eqs. (25), (28) */
    for (i = 0; i < 3; i++) w_e[i] = f->w[i] - w[i];              /* Eq. (26) */
    for (i = 0; i < 3; i++) Jw[i] = J[3 * i] * w[0] + J[3 * i + 1] * w[1] + J[3 * i + 2] * w[2];
    cross3(w, Jw, cr);
    for (i = 0; i < 3; i++) zeta_J[i] = -cr[i];                    /* J zeta, Eq. (23) */
    robust = (theta * QM_SQRT(dot3(f->w, f->w)) + QM_K2 * theta * theta)
             / (dot3(w_e, w_e) + QM_W_REG * QM_W_REG);
    for (i = 0; i < 3; i++)
        dw_cmd[i] = f->dw[i] + QM_H_MAX * QM_TANH(w_e[i] / QM_SIGN_BOUNDARY) + QM_K1 * w_e[i]
                    + robust * w_e[i] + QM_K_R * xi[i];
    for (i = 0; i < 3; i++) {                                      /* Eq. (27) */
        real_t Jd = J[3 * i] * dw_cmd[0] + J[3 * i + 1] * dw_cmd[1] + J[3 * i + 2] * dw_cmd[2];
        tq[i] = Jd - zeta_J[i];
    }
}

/* ------------------------------------------------------------------------------------ */
/* Eq. (43): allocation.allocate_core and active_set_nb.                                 */
/* ------------------------------------------------------------------------------------ */
static void mat4_vec(const real_t *M, const real_t *v, real_t *o)
{
    int r;
    for (r = 0; r < 4; r++) o[r] = M[4 * r] * v[0] + M[4 * r + 1] * v[1] + M[4 * r + 2] * v[2] + M[4 * r + 3] * v[3];
}

static int active_set(const real_t *c, const real_t *lo, const real_t *hi, real_t *x, int *state)
{
    real_t c_norm = QM_SQRT(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3]);
    real_t tol = QM_MULT_RTOL * QM_NORM_A * (QM_NORM_A + c_norm);
    int i, it;
    mat4_vec(QM_ALLOC_A_INV, c, x);   /* feasible start: the unconstrained minimiser clipped */
    for (i = 0; i < 4; i++) {
        state[i] = 0;
        if (x[i] <= lo[i]) {
            x[i] = lo[i];
            state[i] = -1;
        } else if (x[i] >= hi[i]) {
            x[i] = hi[i];
            state[i] = 1;
        }
    }
    for (it = 0; it < QM_ALLOC_MAX_ITER; it++) {
        int mask = 0, jj;
        real_t Ax[4], rr[4], worst;
        for (i = 0; i < 4; i++)
            if (state[i] == 0) mask |= 1 << i;
        if (mask) {
            const real_t *M = QM_FACES + 32 * mask;
            real_t x_new[4] = {0, 0, 0, 0}, alpha = 1;
            int k = 0, block = -1, side = 0;
            for (i = 0; i < 4; i++) {   /* minimiser on the face; rows of M by free rank */
                if (state[i] == 0) {
                    const real_t *Mk = M + 8 * k;
                    x_new[i] = Mk[0] * c[0] + Mk[1] * c[1] + Mk[2] * c[2] + Mk[3] * c[3]
                               + Mk[4] * x[0] + Mk[5] * x[1] + Mk[6] * x[2] + Mk[7] * x[3];
                    k++;
                }
            }
            for (i = 0; i < 4; i++) {   /* ratio test against the bounds */
                real_t a;
                int sd;
                if (state[i] != 0) continue;
                if (x_new[i] < lo[i]) {
                    a = (lo[i] - x[i]) / (x_new[i] - x[i]);
                    sd = -1;
                } else if (x_new[i] > hi[i]) {
                    a = (hi[i] - x[i]) / (x_new[i] - x[i]);
                    sd = 1;
                } else {
                    continue;
                }
                a = rmax(a, 0);
                if (a < alpha) {
                    alpha = a;
                    block = i;
                    side = sd;
                }
            }
            if (block >= 0) {           /* step to the first bound hit */
                for (i = 0; i < 4; i++)
                    if (state[i] == 0) x[i] = x[i] + alpha * (x_new[i] - x[i]);
                x[block] = side < 0 ? lo[block] : hi[block];
                state[block] = side;
                continue;
            }
            for (i = 0; i < 4; i++)
                if (state[i] == 0) x[i] = x_new[i];
        }
        mat4_vec(QM_ALLOC_A, x, Ax);    /* at the minimiser of the face: the multipliers */
        for (i = 0; i < 4; i++) rr[i] = Ax[i] - c[i];
        jj = -1;
        worst = -tol;
        for (i = 0; i < 4; i++) {
            const real_t *A = QM_ALLOC_A;
            real_t grad_i = A[i] * rr[0] + A[4 + i] * rr[1] + A[8 + i] * rr[2] + A[12 + i] * rr[3];
            real_t lam = (real_t)state[i] * -grad_i;
            if (state[i] != 0 && lam < worst) {
                jj = i;
                worst = lam;
            }
        }
        if (jj < 0) return 1;
        state[jj] = 0;                  /* release the most violated bound */
    }
    return 0;
}

static int allocate(const real_t *tq, real_t T, real_t *omega, int *saturated)
{
    real_t b[4], u[4];
    int i, inside = 1;
    b[0] = tq[0];
    b[1] = tq[1];
    b[2] = tq[2];
    b[3] = T;
    mat4_vec(QM_D_INV, b, u);           /* Eq. (3) inverted */
    for (i = 0; i < 4; i++)
        if (!(u[i] > QM_U_LO && u[i] < QM_U_HI)) inside = 0;   /* strict: on a limit is saturated */
    *saturated = 0;
    if (!inside) {
        real_t c[4], lo[4], hi[4], x[4];
        int state[4];
        for (i = 0; i < 4; i++) {
            c[i] = QM_W_SQRT[i] * b[i];
            lo[i] = QM_U_LO / QM_ALLOC_SCALE;
            hi[i] = QM_U_HI / QM_ALLOC_SCALE;
        }
        if (!active_set(c, lo, hi, x, state)) return QM_ERR_ALLOCATION;
        for (i = 0; i < 4; i++) {
            if (state[i] < 0) u[i] = QM_U_LO;   /* bound values exactly */
            else if (state[i] > 0) u[i] = QM_U_HI;
            else u[i] = rclip(x[i] * QM_ALLOC_SCALE, QM_U_LO, QM_U_HI);
            if (state[i] != 0) *saturated = 1;
        }
    }
    for (i = 0; i < 4; i++) omega[i] = QM_SQRT(u[i]);
    return QM_OK;
}

/* controllers.lead_core: the command that brings the predicted speed to omega_des by t + dt */
static void lead(const real_t *rpm_des, real_t *cmd)
{
    int i;
    for (i = 0; i < 4; i++) {
        real_t ci, nw;
        if (QM_LEAD_ENABLED) ci = (rpm_des[i] - S.rpm_pred[i] * QM_LEAD_DECAY) / (1 - QM_LEAD_DECAY);
        else ci = rpm_des[i];
        ci = rclip(ci, QM_LEAD_OMEGA_MIN, QM_LEAD_OMEGA_MAX);
        nw = ci + (S.rpm_pred[i] - ci) * QM_LEAD_DECAY;
        S.rpm_rate[i] = (nw - S.rpm_pred[i]) / QM_LEAD_DT;
        S.rpm_pred[i] = nw;
        cmd[i] = ci;
    }
}

/* controllers.mpc_step after the guard: plan -> flatness -> Eq. (27) -> Eq. (43) -> lead */
int qm_update(real_t t, const qm_measurement_t *meas, const qm_yaw_t *yaw, qm_command_t *out)
{
    real_t p[3], v[3], a[3], j[3], s[3], tq[3], omega[4];
    flat_t f;
    int i, code, saturated;
    if (!S.ready) return QM_ERR_SETUP;
    if (!S.have_plan) return QM_ERR_NO_PLAN;
    if (!meas_finite(meas) || !finite(yaw->yaw) || !finite(yaw->yaw_rate) || !finite(yaw->yaw_acc) || !finite(t))
        return QM_ERR_INPUT;
    plan_core(t, p, v, a, j, s);
    flat_core(a, j, s, yaw, &f);
    for (i = 0; i < 3; i++) {
        out->R_WB_des[3 * i + 0] = f.x_b[i];   /* columns x_b, y_b, z_b */
        out->R_WB_des[3 * i + 1] = f.y_b[i];
        out->R_WB_des[3 * i + 2] = f.z_b[i];
        out->w_B_des[i] = f.w[i];
        out->dw_B_des[i] = f.dw[i];
        out->p_W_des[i] = p[i];
        out->v_W_des[i] = v[i];
        out->a_W_des[i] = a[i];
        S.y_prev[i] = f.y_b[i];
    }
    S.have_prev = 1;
    out->solver_ok = S.solver_ok;
    out->mpc_failures = S.n_failures;
    torque(meas->R_WB, meas->w_B, &f, tq);
    if (!(finite(tq[0]) && finite(tq[1]) && finite(tq[2]) && finite(f.T))) return QM_ERR_NONFINITE;
    code = allocate(tq, f.T, omega, &saturated);
    if (code != QM_OK) return code;
    lead(omega, out->rpm);
    for (i = 0; i < 3; i++) out->torque_B[i] = tq[i];
    out->thrust = f.T;
    out->saturated = saturated;
    return QM_OK;
}

void qm_reset(void)
{
    int i;
    memset(&S.y_prev, 0, sizeof(S.y_prev));
    S.have_prev = 0;
    for (i = 0; i < 4; i++) {
        S.rpm_pred[i] = QM_HOVER_RPM[i];
        S.rpm_rate[i] = 0;
    }
    S.have_plan = 0;
    S.have_prev_snaps = 0;
    for (i = 0; i < 3; i++) {
        S.u_prev[i] = 0;
        S.qp_prev[i] = 0;
    }
    S.solver_ok = 1;
    S.n_failures = 0;
}

int qm_init(void)
{
    int i;
    S.ready = 0;
    qp_workspace_init();
    for (i = 0; i < 3; i++) qp_reset_axis(i);
    qm_reset();
    S.ready = 1;
    return QM_OK;
}
