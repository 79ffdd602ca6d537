/*
 * quadmpc_robust_filters.c -- robust's guard, filters, attitude law and thrust
 * (quadmpc_robust_filters.h). Transcribed from the numba kernels function by function: the
 * same formulas, order of operations and branches. Generated numbers: qm_robust_tables.c.
 */
#include "quadmpc_robust_filters.h"

static qm_guard_state_t G_;
static qm_estimator_state_t S_;


static real_t rmax(real_t a, real_t b) { return b > a ? b : a; }   /* Python's max(a, b) */
static real_t rmin(real_t a, real_t b) { return b < a ? b : a; }   /* Python's min(a, b) */
static real_t rabs(real_t x) { return x < 0 ? -x : x; }
static int is_nan(real_t x) { return x != x; }
static int finite(real_t x) { return x == x && x - x == 0; }
static real_t dot3(const real_t *u, const real_t *v) { return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]; }
static void cross3(const real_t *u, const real_t *v, real_t *o)   /* numpy's np.cross */
{
    real_t o0 = u[1] * v[2] - u[2] * v[1], o1 = u[2] * v[0] - u[0] * v[2], o2 = u[0] * v[1] - u[1] * v[0];
    o[0] = o0;
    o[1] = o1;
    o[2] = o2;
}
static void mat_vec3(const real_t *M, const real_t *v, real_t *o)   /* M (3, 3) row by row */
{
    real_t o0 = M[0] * v[0] + M[1] * v[1] + M[2] * v[2];
    real_t o1 = M[3] * v[0] + M[4] * v[1] + M[5] * v[2];
    real_t o2 = M[6] * v[0] + M[7] * v[1] + M[8] * v[2];
    o[0] = o0;
    o[1] = o1;
    o[2] = o2;
}
static void matmul3(const real_t *A, const real_t *B, real_t *O)   /* O = A B, row by row */
{
    int i, j;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) O[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

/* so3.exp_so3_tuple: I + a K + b K K (Rodrigues), row by row */
static void exp_so3(real_t p0, real_t p1, real_t p2, real_t *E)
{
    real_t theta2 = p0 * p0 + p1 * p1 + p2 * p2, a, b, K[3][3];
    int i, j;
    if (theta2 < QM_R_EXP_SMALL) {
        a = 1 - theta2 / 6;
        b = (real_t)0.5 - theta2 / 24;
    } else {
        real_t theta = QM_SQRT(theta2);
        a = QM_SIN(theta) / theta;
        b = (1 - QM_COS(theta)) / theta2;
    }
    K[0][0] = 0; K[0][1] = -p2; K[0][2] = p1;
    K[1][0] = p2; K[1][1] = 0; K[1][2] = -p0;
    K[2][0] = -p1; K[2][1] = p0; K[2][2] = 0;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            real_t kk = K[i][0] * K[0][j] + K[i][1] * K[1][j] + K[i][2] * K[2][j];
            E[3 * i + j] = ((i == j ? 1 : 0) + a * K[i][j]) + b * kk;
        }
}

/* so3.angle_log_nb: (theta, log R) of the rotation with entries e (row by row) */
static void angle_log(const real_t *e, real_t *theta_out, real_t *xi)
{
    real_t ct = (real_t)0.5 * (e[0] + e[4] + e[8] - 1);
    real_t theta = QM_ACOS(rmin(1, rmax(-1, ct)));
    real_t sw[3], f;
    sw[0] = (real_t)0.5 * (e[7] - e[5]);   /* sin(theta) n */
    sw[1] = (real_t)0.5 * (e[2] - e[6]);
    sw[2] = (real_t)0.5 * (e[3] - e[1]);
    *theta_out = theta;
    if (theta < QM_R_LOG_SMALL) {
        f = 1 + theta * theta / 6;
        xi[0] = f * sw[0];
        xi[1] = f * sw[1];
        xi[2] = f * sw[2];
        return;
    }
    if (QM_R_PI - theta > QM_R_LOG_NEAR_PI) {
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
        r = QM_SQRT(rmax(best, QM_R_TINY));
        nv[0] = col[0] / r;
        nv[1] = col[1] / r;
        nv[2] = col[2] / r;
        nn = QM_SQRT(dot3(nv, nv));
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

/* ------------------------------------------------------------------------------------ */
/* The measurement guard: guard.guard_nb                                                  */
/* ------------------------------------------------------------------------------------ */
enum { CH_POSITION, CH_VELOCITY, CH_ACCELERATION, CH_ATTITUDE, CH_RATE };
enum { REASON_OFF, REASON_GARBAGE, REASON_STUCK };

static void copy_n(real_t *dst, const real_t *src, int n)
{
    int i;
    for (i = 0; i < n; i++) dst[i] = src[i];
}

static void copy_meas(const qm_rf_meas_t *src, qm_rf_meas_t *dst)
{
    copy_n(dst->p_W, src->p_W, 3);
    copy_n(dst->v_W, src->v_W, 3);
    copy_n(dst->a_W, src->a_W, 3);
    copy_n(dst->R_WB, src->R_WB, 9);
    copy_n(dst->w_B, src->w_B, 3);
    copy_n(dst->valid, src->valid, 5);
}

/* guard._flat: channel c of a measurement as a flat array and its length */
static real_t *chan(qm_rf_meas_t *m, int c, int *n)
{
    *n = 3;
    if (c == CH_POSITION) return m->p_W;
    if (c == CH_VELOCITY) return m->v_W;
    if (c == CH_ACCELERATION) return m->a_W;
    if (c == CH_RATE) return m->w_B;
    *n = 9;
    return m->R_WB;
}

static int all_finite(const real_t *x, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!finite(x[i])) return 0;
    return 1;
}

static int same(const real_t *a, const real_t *b, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (a[i] != b[i]) return 0;
    return 1;
}

static int moved(const real_t *pred, const real_t *prev, int n)   /* guard._moved */
{
    real_t top = 0;
    int i;
    for (i = 0; i < n; i++) top = rmax(top, rabs(prev[i]));
    for (i = 0; i < n; i++)
        if (rabs(pred[i] - prev[i]) > QM_R_MOVED_RTOL * (1 + top)) return 1;
    return 0;
}

static real_t distance(int c, const real_t *raw, const real_t *pred)   /* guard._distance */
{
    real_t s = 0;
    int i;
    if (c == CH_ATTITUDE) {
        for (i = 0; i < 9; i++) s += pred[i] * raw[i];
        return QM_ACOS(rmin(1, rmax(-1, (real_t)0.5 * (s - 1))));
    }
    for (i = 0; i < 3; i++) {
        real_t d = raw[i] - pred[i];
        s += d * d;
    }
    return QM_SQRT(s);
}

static int verdict(int c, const real_t *raw, const real_t *raw_prev, const real_t *pred, const real_t *prev, int n,
                   real_t valid, real_t gate)
{
    if (valid == 0) return REASON_OFF;
    if (!all_finite(raw, n)) return REASON_GARBAGE;
    if (same(raw, raw_prev, n) && moved(pred, prev, n)) return REASON_STUCK;
    if (distance(c, raw, pred) > gate) return REASON_GARBAGE;
    return -1;
}

/* guard._decide: channel c gets raw if accepted, else the prediction */
static void decide(int c, real_t t, const qm_rf_meas_t *raw, const real_t *pred)
{
    qm_guard_state_t *s = &G_;
    int n;
    real_t *dst = chan(&s->meas, c, &n), *prev = chan(&s->prev, c, &n), *q = chan(&s->raw_prev, c, &n);
    const real_t *r = chan((qm_rf_meas_t *)raw, c, &n);
    real_t gate = QM_R_GATE[c] + QM_R_GATE_RATE[c] * (t - s->t_ok[c]);
    int reason = verdict(c, r, q, pred, prev, n, raw->valid[c], gate);
    if (reason < 0) {
        if (!is_nan(s->since[c])) {   /* rejected so far: taken again after a few good values */
            s->good[c] += 1;
            if (s->good[c] < QM_R_REACCEPT_STEPS) {
                copy_n(dst, pred, n);
                return;
            }
        }
        s->since[c] = QM_R_NAN;
        s->good[c] = 0;
        s->t_ok[c] = t;
        copy_n(dst, r, n);
        return;
    }
    s->good[c] = 0;
    if (is_nan(s->since[c])) {
        s->since[c] = t;
        s->reason[c] = (real_t)reason;
    }
    copy_n(dst, pred, n);
}

static int sensor_stop(real_t t, real_t *fault_since)   /* guard._sensor_stop */
{
    const qm_guard_state_t *s = &G_;
    int c;
    for (c = 0; c < 5; c++)
        if (!is_nan(s->since[c]) && QM_R_USES[c] != 0 && t - s->since[c] >= QM_R_MAX_PREDICT[c]) {
            if (!is_nan(s->saturated_before[c])) {   /* out of control first: the first cause */
                *fault_since = s->saturated_before[c];
                return QM_R_LOST_TRACKING_BASE + c;
            }
            *fault_since = s->since[c];
            return QM_R_SENSOR_FAULT_BASE + 4 * c + (int)s->reason[c];
        }
    return QM_R_KERNEL_OK;
}

static void saturation(real_t t, const real_t *rpm_pred)   /* guard._saturation */
{
    qm_guard_state_t *s = &G_;
    real_t *sat = s->saturation;
    int on = 0, i, long_enough;
    for (i = 0; i < 4; i++)
        if (rpm_pred[i] >= QM_R_OMEGA_HI || rpm_pred[i] <= QM_R_OMEGA_LO) on = 1;
    if (on) {
        if (is_nan(sat[0]) || t - sat[1] > QM_R_SATURATION_GAP) sat[0] = t;
        sat[1] = t;
    } else if (!is_nan(sat[0]) && t - sat[1] > QM_R_SATURATION_GAP) {
        sat[0] = QM_R_NAN;
    }
    long_enough = !is_nan(sat[0]) && t - sat[0] >= QM_R_SATURATION_LOST;
    for (i = 0; i < 5; i++)
        if (s->since[i] == t) s->saturated_before[i] = long_enough ? sat[0] : QM_R_NAN;
}

/* guard._motors: the momentum observer of the torque residual, the thrust residual, the motor
 * both point at */
static int motors(real_t t, int first, const real_t *u, const real_t *tau, real_t thrust, real_t *fault_since)
{
    qm_guard_state_t *s = &G_;
    const real_t *w = s->meas.w_B, *J = QM_R_J, *D = QM_R_D;
    real_t L[3], drive[3], *r = s->residual, rr, *tr = s->thrust_residual, thrust_change;
    int i, j;
    mat_vec3(J, w, L);
    drive[0] = tau[0] - (w[1] * L[2] - w[2] * L[1]);
    drive[1] = tau[1] - (w[2] * L[0] - w[0] * L[2]);
    drive[2] = tau[2] - (w[0] * L[1] - w[1] * L[0]);
    if (first) {
        for (i = 0; i < 3; i++) s->L0[i] = L[i];
    } else {
        for (i = 0; i < 3; i++) s->integral[i] += QM_R_DT * ((real_t)0.5 * (s->drive[i] + drive[i]) + r[i]);
    }
    for (i = 0; i < 3; i++) {
        s->drive[i] = drive[i];
        r[i] = QM_R_MOTOR_GAIN * (L[i] - s->L0[i] - s->integral[i]);
    }
    rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    if (!first) {
        const real_t *Rm = s->meas.R_WB, *a = s->meas.a_W;
        real_t seen = QM_R_MASS * (a[0] * Rm[2] + a[1] * Rm[5] + (a[2] + QM_R_G) * Rm[8]) - thrust;
        tr[0] += QM_R_MOTOR_THRUST_ALPHA * (seen - tr[0]);
        tr[1] += QM_R_MOTOR_BASELINE_ALPHA * (tr[0] - tr[1]);
    }
    thrust_change = tr[0] - tr[1];
    for (j = 0; j < 4; j++) {
        real_t d0 = u[j] * D[j], d1 = u[j] * D[4 + j], d2 = u[j] * D[8 + j];   /* motor j's torque */
        real_t dd = d0 * d0 + d1 * d1 + d2 * d2, rd = r[0] * d0 + r[1] * d1 + r[2] * d2;
        real_t lost = dd > 0 ? -rd / dd : 0;
        int fits = rr > 0 && rd * rd >= QM_R_MOTOR_FIT * dd * rr;
        if (fits && QM_R_MOTOR_THRUST_AGREE < QM_R_INF) {   /* the thrust says the same share missing */
            real_t tj = D[12 + j] * u[j];
            fits = tj > 0 && rabs(-thrust_change / tj - lost) <= QM_R_MOTOR_THRUST_AGREE * lost;
        }
        if (u[j] >= QM_R_MOTOR_MIN_U && lost >= QM_R_MOTOR_STOP_SHARE && fits) {
            if (is_nan(s->motor_since[j])) {
                s->motor_since[j] = t;
            } else if (t - s->motor_since[j] >= QM_R_MOTOR_CONFIRM) {
                *fault_since = s->motor_since[j];
                return QM_R_MOTOR_FAULT_BASE + 2 * j + (lost >= QM_R_MOTOR_OFF_SHARE ? 1 : 0);
            }
        } else {
            s->motor_since[j] = QM_R_NAN;
        }
    }
    return QM_R_KERNEL_OK;
}

int qm_guard_step(real_t t, const qm_rf_meas_t *raw, const real_t rpm_pred[4], real_t *fault_since)
{
    qm_guard_state_t *s = &G_;
    const real_t *D = QM_R_D;
    qm_rf_meas_t *m = &s->meas, *p = &s->prev;
    real_t u[4], tau[3], thrust;
    int first, code = QM_R_KERNEL_OK, c, i, j;
    if (s->t_last == t) {   /* idempotent per time */
        *fault_since = s->code[1];
        return (int)s->code[0];
    }
    first = is_nan(s->t_last);
    s->t_last = t;
    for (i = 0; i < 4; i++) u[i] = rpm_pred[i] * rpm_pred[i];
    for (i = 0; i < 3; i++) tau[i] = D[4 * i] * u[0] + D[4 * i + 1] * u[1] + D[4 * i + 2] * u[2] + D[4 * i + 3] * u[3];
    thrust = D[12] * u[0] + D[13] * u[1] + D[14] * u[2] + D[15] * u[3];
    if (first) {
        copy_meas(raw, m);
        for (i = 0; i < 3; i++) s->a_model[i] = thrust * raw->R_WB[3 * i + 2] / QM_R_MASS - (i == 2 ? QM_R_G : 0);
        for (c = 0; c < 5; c++) {
            int n;
            const real_t *x = chan((qm_rf_meas_t *)raw, c, &n);
            s->t_ok[c] = t;
            if (raw->valid[c] != 0 && all_finite(x, n)) continue;
            s->since[c] = t;
            s->reason[c] = raw->valid[c] == 0 ? REASON_OFF : REASON_GARBAGE;
            if (c == CH_ACCELERATION) {   /* the thrust model stands in */
                copy_n(m->a_W, s->a_model, 3);
            } else if (code == QM_R_KERNEL_OK && QM_R_USES[c] != 0) {   /* nothing to predict from */
                code = QM_R_SENSOR_FAULT_BASE + 4 * c + (int)s->reason[c];
                *fault_since = t;
            }
        }
    } else {
        const real_t dt = QM_R_DT, h = (real_t)0.5 * QM_R_DT, *w = p->w_B, *J = QM_R_J, *Ji = QM_R_J_INV;
        real_t pred[9], L[3], dr[3], E[9];
        /* rate: Eq. (22) with the predicted torque, trapezoid over the step */
        mat_vec3(J, w, L);
        dr[0] = (real_t)0.5 * (s->tau_prev[0] + tau[0]) - (w[1] * L[2] - w[2] * L[1]);
        dr[1] = (real_t)0.5 * (s->tau_prev[1] + tau[1]) - (w[2] * L[0] - w[0] * L[2]);
        dr[2] = (real_t)0.5 * (s->tau_prev[2] + tau[2]) - (w[0] * L[1] - w[1] * L[0]);
        for (i = 0; i < 3; i++) pred[i] = w[i] + dt * (Ji[3 * i] * dr[0] + Ji[3 * i + 1] * dr[1] + Ji[3 * i + 2] * dr[2]);
        decide(CH_RATE, t, raw, pred);
        /* attitude: the rate integrated over the step */
        exp_so3(h * (w[0] + m->w_B[0]), h * (w[1] + m->w_B[1]), h * (w[2] + m->w_B[2]), E);
        for (i = 0; i < 3; i++)
            for (j = 0; j < 3; j++)
                pred[3 * i + j] = p->R_WB[3 * i] * E[j] + p->R_WB[3 * i + 1] * E[3 + j] + p->R_WB[3 * i + 2] * E[6 + j];
        decide(CH_ATTITUDE, t, raw, pred);
        /* acceleration: the thrust model, the last residual held */
        for (i = 0; i < 3; i++) {
            real_t a_model = thrust * m->R_WB[3 * i + 2] / QM_R_MASS - (i == 2 ? QM_R_G : 0);
            pred[i] = p->a_W[i] + (a_model - s->a_model[i]);
            s->a_model[i] = a_model;
        }
        decide(CH_ACCELERATION, t, raw, pred);
        for (i = 0; i < 3; i++) pred[i] = p->v_W[i] + h * (p->a_W[i] + m->a_W[i]);
        decide(CH_VELOCITY, t, raw, pred);
        for (i = 0; i < 3; i++) pred[i] = p->p_W[i] + h * (p->v_W[i] + m->v_W[i]);
        decide(CH_POSITION, t, raw, pred);
        copy_n(m->valid, raw->valid, 5);
        saturation(t, rpm_pred);
        code = sensor_stop(t, fault_since);
    }
    if (code == QM_R_KERNEL_OK && QM_R_MOTOR_GAIN > 0) code = motors(t, first, u, tau, thrust, fault_since);
    copy_meas(m, p);
    copy_meas(raw, &s->raw_prev);
    for (i = 0; i < 3; i++) s->tau_prev[i] = tau[i];
    s->code[0] = (real_t)code;
    s->code[1] = code != QM_R_KERNEL_OK ? *fault_since : QM_R_NAN;
    return code;
}

void qm_guard_reset(void)   /* MeasurementGuard.reset */
{
    qm_guard_state_t *s = &G_;
    qm_rf_meas_t *mb[3];
    int i, k;
    mb[0] = &s->meas;
    mb[1] = &s->prev;
    mb[2] = &s->raw_prev;
    for (k = 0; k < 3; k++) {
        real_t *all = mb[k]->p_W;
        for (i = 0; i < 26; i++) all[i] = 0;
    }
    for (i = 0; i < 5; i++) {
        s->since[i] = QM_R_NAN;
        s->reason[i] = 0;
        s->good[i] = 0;
        s->t_ok[i] = 0;
        s->saturated_before[i] = QM_R_NAN;
    }
    for (i = 0; i < 3; i++) {
        s->tau_prev[i] = 0;
        s->a_model[i] = 0;
        s->residual[i] = 0;
        s->L0[i] = 0;
        s->integral[i] = 0;
        s->drive[i] = 0;
    }
    for (i = 0; i < 4; i++) s->motor_since[i] = QM_R_NAN;
    s->thrust_residual[0] = s->thrust_residual[1] = 0;
    s->code[0] = s->code[1] = 0;
    s->t_last = QM_R_NAN;
    s->saturation[0] = s->saturation[1] = QM_R_NAN;
}

qm_guard_state_t *qm_guard_state(void) { return &G_; }

/* ------------------------------------------------------------------------------------ */
/* The filters: estimation.estimator_update_nb, _split_nb, StateEstimator.predict         */
/* ------------------------------------------------------------------------------------ */
static void predict_cov(const real_t *F, const real_t *P, const real_t *Q, real_t *out)   /* F P F' + Q */
{
    real_t FP[9];
    int i, j;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) FP[3 * i + j] = F[3 * i] * P[j] + F[3 * i + 1] * P[3 + j] + F[3 * i + 2] * P[6 + j];
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            out[3 * i + j] = (FP[3 * i] * F[3 * j] + FP[3 * i + 1] * F[3 * j + 1] + FP[3 * i + 2] * F[3 * j + 2]) + Q[3 * i + j];
}

/* the Kalman update of state c of every axis; delta (3 axes, 3 states) row by row */
static void scalar_update(real_t *P, real_t *delta, int c, const real_t *innovation, real_t var)
{
    real_t S = P[4 * c] + var, K0 = P[c] / S, K1 = P[3 + c] / S, K2 = P[6 + c] / S, row[3];
    int i, j;
    for (i = 0; i < 3; i++) {
        real_t r = innovation[i];
        delta[3 * i] += r * K0;
        delta[3 * i + 1] += r * K1;
        delta[3 * i + 2] += r * K2;
    }
    for (j = 0; j < 3; j++) row[j] = P[3 * c + j];
    for (j = 0; j < 3; j++) {
        P[j] -= K0 * row[j];
        P[3 + j] -= K1 * row[j];
        P[6 + j] -= K2 * row[j];
    }
}

static void orthonormal(const real_t *M, real_t *out)   /* Gram-Schmidt: z, then x, y = z x x */
{
    real_t zn = QM_SQRT(M[2] * M[2] + M[5] * M[5] + M[8] * M[8]), z[3], x[3], y[3], xz, xn;
    int i;
    z[0] = M[2] / zn;
    z[1] = M[5] / zn;
    z[2] = M[8] / zn;
    xz = M[0] * z[0] + M[3] * z[1] + M[6] * z[2];
    for (i = 0; i < 3; i++) x[i] = M[3 * i] - xz * z[i];
    xn = QM_SQRT(x[0] * x[0] + x[1] * x[1] + x[2] * x[2]);
    for (i = 0; i < 3; i++) x[i] = x[i] / xn;
    cross3(z, x, y);
    for (i = 0; i < 3; i++) {
        out[3 * i] = x[i];
        out[3 * i + 1] = y[i];
        out[3 * i + 2] = z[i];
    }
}

static void split(const real_t *u_T)   /* StateEstimator._split: d = eta u_T + b */
{
    qm_estimator_state_t *s = &S_;
    real_t *P = s->P_s, x[4], Ph[4], K[4], eta_c;
    int i, r, c;
    for (i = 0; i < 4; i++) P[5 * i] += QM_R_SPLIT_Q[i];
    x[0] = s->eta;
    for (i = 0; i < 3; i++) x[1 + i] = s->b[i];
    for (i = 0; i < 3; i++) {   /* h = (u_T[i], e_i) */
        real_t hPh, hx, S, innov;
        for (r = 0; r < 4; r++) Ph[r] = P[4 * r] * u_T[i] + P[4 * r + 1 + i];
        hPh = u_T[i] * Ph[0] + Ph[1 + i];
        hx = u_T[i] * x[0] + x[1 + i];
        S = hPh + QM_R_SPLIT_R;
        for (r = 0; r < 4; r++) K[r] = Ph[r] / S;
        innov = s->d[i] - hx;
        for (r = 0; r < 4; r++) x[r] = x[r] + K[r] * innov;
        for (r = 0; r < 4; r++)
            for (c = 0; c < 4; c++) P[4 * r + c] = P[4 * r + c] - K[r] * Ph[c];
    }
    for (r = 0; r < 4; r++)
        for (c = r + 1; c < 4; c++) {
            real_t mm = (real_t)0.5 * (P[4 * r + c] + P[4 * c + r]);
            P[4 * r + c] = mm;
            P[4 * c + r] = mm;
        }
    eta_c = rmin(rmax(x[0], -QM_R_SCALE_LIMIT), QM_R_SCALE_LIMIT);
    if (eta_c != x[0]) {   /* projected onto the bound, b along with it */
        real_t step = (eta_c - x[0]) / P[0];
        for (r = 1; r < 4; r++) x[r] = x[r] + P[4 * r] * step;
    }
    s->eta = eta_c;
    for (i = 0; i < 3; i++) s->b[i] = x[1 + i];
}

void qm_estimator_update(real_t t, const qm_rf_meas_t *m, const real_t rpm_pred[4])
{
    qm_estimator_state_t *s = &S_;
    const real_t dt = QM_R_DT, *D = QM_R_D, *var = QM_R_VAR;
    real_t sq[4], wr[4], T, w[3], Jw[3], gyro[3], tau_m[3], ai[3], alpha[3], E[9], R_pred[9], P[9], delta[9], M[9];
    real_t w_pred[3], u[3], p_pred[3], v_pred[3], rr[3], uT[3];
    int ok[5], i, j, L = QM_R_HIST, head, old;
    for (i = 0; i < 4; i++) sq[i] = rpm_pred[i] * rpm_pred[i];
    for (i = 0; i < 4; i++) wr[i] = D[4 * i] * sq[0] + D[4 * i + 1] * sq[1] + D[4 * i + 2] * sq[2] + D[4 * i + 3] * sq[3];
    T = wr[3];
    ok[0] = m->valid[0] != 0 && all_finite(m->p_W, 3);
    ok[1] = m->valid[1] != 0 && all_finite(m->v_W, 3);
    ok[2] = m->valid[2] != 0 && all_finite(m->a_W, 3);
    ok[3] = m->valid[3] != 0 && all_finite(m->R_WB, 9);
    ok[4] = m->valid[4] != 0 && all_finite(m->w_B, 3);
    if (s->initialised == 0) {
        for (i = 0; i < 3; i++) {
            s->p[i] = ok[0] ? m->p_W[i] : 0;
            s->v[i] = ok[1] ? m->v_W[i] : 0;
            s->w[i] = ok[4] ? m->w_B[i] : 0;
            s->d[i] = 0;
            s->alpha_d[i] = 0;
            for (j = 0; j < 3; j++) {
                s->R[3 * i + j] = ok[3] ? m->R_WB[3 * i + j] : (i == j ? 1 : 0);
                s->P_t[3 * i + j] = 0;
                s->P_r[3 * i + j] = 0;
            }
        }
        s->P_t[0] = var[0];
        s->P_t[4] = var[1];
        s->P_t[8] = QM_R_VAR_D0;
        s->P_r[0] = var[3];
        s->P_r[4] = var[4];
        s->P_r[8] = QM_R_VAR_D0;
        s->eta = 0;
        for (i = 0; i < 4; i++)
            for (j = 0; j < 4; j++) s->P_s[4 * i + j] = i == j ? QM_R_SPLIT_P0[i] : 0;
        for (i = 0; i < 3; i++) {
            s->b[i] = 0;
            s->u_prev[i] = T / QM_R_MASS * s->R[3 * i + 2] - (i == 2 ? QM_R_G : 0);
            s->tau_prev[i] = wr[i];
            for (j = 0; j < L; j++) s->u_hist[j][i] = s->u_prev[i];
        }
        s->u_head = 0;
        s->t_last = t;
        s->initialised = 1;
        return;
    }
    if (!(t > s->t_last)) return;
    /* rotation: predict with Eq. (22), the torque by the trapezoid rule over the step */
    for (i = 0; i < 3; i++) w[i] = s->w[i];
    mat_vec3(QM_R_J, w, Jw);
    cross3(w, Jw, gyro);
    for (i = 0; i < 3; i++) tau_m[i] = (real_t)0.5 * (s->tau_prev[i] + wr[i]) - gyro[i];
    mat_vec3(QM_R_J_INV, tau_m, ai);
    for (i = 0; i < 3; i++) alpha[i] = ai[i] + s->alpha_d[i];
    exp_so3(dt * w[0] + (real_t)0.5 * dt * dt * alpha[0], dt * w[1] + (real_t)0.5 * dt * dt * alpha[1],
            dt * w[2] + (real_t)0.5 * dt * dt * alpha[2], E);
    matmul3(s->R, E, R_pred);
    for (i = 0; i < 3; i++) w_pred[i] = w[i] + dt * alpha[i];
    predict_cov(QM_R_F, s->P_r, QM_R_Q_R, P);
    for (i = 0; i < 9; i++) delta[i] = 0;
    if (ok[3]) {   /* innovation log(R_pred^T R_meas), body frame */
        real_t e[9], theta;
        for (i = 0; i < 3; i++)
            for (j = 0; j < 3; j++)
                e[3 * i + j] = R_pred[i] * m->R_WB[j] + R_pred[3 + i] * m->R_WB[3 + j] + R_pred[6 + i] * m->R_WB[6 + j];
        angle_log(e, &theta, rr);
        scalar_update(P, delta, 0, rr, var[3]);
    }
    if (ok[4]) {
        for (i = 0; i < 3; i++) rr[i] = m->w_B[i] - w_pred[i] - delta[3 * i + 1];
        scalar_update(P, delta, 1, rr, var[4]);
    }
    for (i = 0; i < 9; i++) s->P_r[i] = P[i];
    exp_so3(delta[0], delta[3], delta[6], E);
    matmul3(R_pred, E, M);
    orthonormal(M, s->R);
    for (i = 0; i < 3; i++) {
        s->w[i] = w_pred[i] + delta[3 * i + 1];
        s->alpha_d[i] = s->alpha_d[i] + delta[3 * i + 2];
    }
    /* translation: predict with the thrust acceleration, linear over the step */
    u[0] = T / QM_R_MASS * s->R[2];
    u[1] = T / QM_R_MASS * s->R[5];
    u[2] = T / QM_R_MASS * s->R[8] - QM_R_G;
    for (i = 0; i < 3; i++) {
        p_pred[i] = s->p[i] + dt * s->v[i] + dt * dt * (s->u_prev[i] / 3 + u[i] / 6 + (real_t)0.5 * s->d[i]);
        v_pred[i] = s->v[i] + dt * ((real_t)0.5 * (s->u_prev[i] + u[i]) + s->d[i]);
    }
    predict_cov(QM_R_F, s->P_t, QM_R_Q_T, P);
    for (i = 0; i < 9; i++) delta[i] = 0;
    if (ok[0]) {
        for (i = 0; i < 3; i++) rr[i] = m->p_W[i] - p_pred[i];
        scalar_update(P, delta, 0, rr, var[0]);
    }
    if (ok[1]) {
        for (i = 0; i < 3; i++) rr[i] = m->v_W[i] - (v_pred[i] + delta[3 * i + 1]);
        scalar_update(P, delta, 1, rr, var[1]);
    }
    /* the measured acceleration is that of the lag's steps ago: the ring's oldest row */
    head = ((int)s->u_head + 1) % L;
    for (i = 0; i < 3; i++) s->u_hist[head][i] = u[i];
    s->u_head = (real_t)head;
    old = (head + 1) % L;
    if (ok[2] && QM_R_USE_ACCEL) {
        for (i = 0; i < 3; i++) rr[i] = m->a_W[i] - s->u_hist[old][i] - (s->d[i] + delta[3 * i + 2]);
        scalar_update(P, delta, 2, rr, var[2]);
    }
    for (i = 0; i < 3; i++) {
        for (j = 0; j < 3; j++) s->P_t[3 * i + j] = P[3 * i + j];
        s->p[i] = p_pred[i] + delta[3 * i];
        s->v[i] = v_pred[i] + delta[3 * i + 1];
        s->d[i] = s->d[i] + delta[3 * i + 2];
    }
    uT[0] = u[0];
    uT[1] = u[1];
    uT[2] = u[2] + QM_R_G;
    split(uT);
    for (i = 0; i < 3; i++) {
        s->u_prev[i] = u[i];
        s->tau_prev[i] = wr[i];
    }
    s->t_last = t;
}

void qm_estimator_predict(real_t t, real_t p[3], real_t v[3])   /* StateEstimator.predict */
{
    const qm_estimator_state_t *s = &S_;
    real_t h = s->initialised != 0 ? rmax(t - s->t_last, 0) : 0;
    int i;
    for (i = 0; i < 3; i++) {
        real_t acc = s->u_prev[i] + s->d[i];
        p[i] = s->p[i] + h * (s->v[i] + (real_t)0.5 * h * acc);
        v[i] = s->v[i] + h * acc;
    }
}

void qm_estimator_reset(void)   /* StateEstimator.reset */
{
    qm_estimator_state_t *s = &S_;
    real_t *all = s->p;
    int i, n = (int)(sizeof(qm_estimator_state_t) / sizeof(real_t));
    for (i = 0; i < n; i++) all[i] = 0;
    s->R[0] = s->R[4] = s->R[8] = 1;
    s->t_last = -QM_R_INF;
}

qm_estimator_state_t *qm_estimator_state(void) { return &S_; }

void qm_robust_filters_sizes(int sizes[3])
{
    sizes[0] = (int)sizeof(qm_rf_meas_t);
    sizes[1] = (int)sizeof(qm_guard_state_t);
    sizes[2] = (int)sizeof(qm_estimator_state_t);
}

/* ------------------------------------------------------------------------------------ */
/* Eq. (27) with the tilt/heading error: robust.robust_torque_nb, tilt_yaw_error_nb       */
/* ------------------------------------------------------------------------------------ */
static void tilt_yaw_error(const real_t *R, const real_t *d0, const real_t *d2, real_t *xi, real_t *theta)
{
    real_t r[3][3], e[3], sn, alpha, ax[3], tilt[3], E[9], c0[3], y00, y10, psi;
    int i;
    for (i = 0; i < 3; i++) {   /* the columns of R */
        r[i][0] = R[i];
        r[i][1] = R[3 + i];
        r[i][2] = R[6 + i];
    }
    for (i = 0; i < 3; i++) e[i] = dot3(r[i], d2);                  /* R_e e3 */
    sn = QM_HYPOT(e[0], e[1]);
    alpha = QM_ATAN2(sn, e[2]);
    if (sn > QM_R_TILT_SMALL) {
        ax[0] = -e[1] / sn;
        ax[1] = e[0] / sn;
        ax[2] = 0;
    } else {
        ax[0] = e[2] < 0 ? 1 : 0;
        ax[1] = 0;
        ax[2] = 0;
    }
    for (i = 0; i < 3; i++) tilt[i] = alpha * ax[i];
    exp_so3(tilt[0], tilt[1], tilt[2], E);
    for (i = 0; i < 3; i++) c0[i] = dot3(r[i], d0);                 /* first column of R_e */
    y00 = E[0] * c0[0] + E[3] * c0[1] + E[6] * c0[2];                /* R_yaw = E^T R_e */
    y10 = E[1] * c0[0] + E[4] * c0[1] + E[7] * c0[2];
    psi = QM_ATAN2(y10, y00);
    xi[0] = tilt[0];
    xi[1] = tilt[1];
    xi[2] = tilt[2] + QM_R_YAW_SHARE * psi;
    *theta = QM_SQRT(dot3(xi, xi));
}

/* R^T R^d v: a vector of the desired body frame in the body frame */
static void transport(const real_t *R, const real_t *d0, const real_t *d1, const real_t *d2, const real_t *v,
                      real_t *o)
{
    real_t u[3];
    int i;
    for (i = 0; i < 3; i++) u[i] = d0[i] * v[0] + d1[i] * v[1] + d2[i] * v[2];
    for (i = 0; i < 3; i++) o[i] = R[i] * u[0] + R[3 + i] * u[1] + R[6 + i] * u[2];
}

void qm_robust_torque(const real_t R[9], const real_t w[3], const real_t R_des[9], const real_t w_des[3],
                      const real_t dw_des[3], const real_t alpha_d[3], real_t tq[3])
{
    const real_t *J = QM_R_J;
    real_t d0[3], d1[3], d2[3], xi[3], theta, w_d[3], dw_d[3], w_e[3], Jw[3], cr[3], robust, dw_cmd[3], Jd[3], Ja[3];
    int i;
    for (i = 0; i < 3; i++) {   /* the columns of R^d */
        d0[i] = R_des[3 * i];
        d1[i] = R_des[3 * i + 1];
        d2[i] = R_des[3 * i + 2];
    }
    tilt_yaw_error(R, d0, d2, xi, &theta);
    transport(R, d0, d1, d2, w_des, w_d);                            /* w^d, dw^d in the body frame */
    transport(R, d0, d1, d2, dw_des, dw_d);
    for (i = 0; i < 3; i++) w_e[i] = w_d[i] - w[i];                  /* Eq. (26) */
    mat_vec3(J, w, Jw);
    cross3(w, Jw, cr);                                               /* J zeta = -cr, Eq. (23) */
    robust = (theta * QM_SQRT(dot3(w_d, w_d)) + QM_R_K2 * theta * theta) / (dot3(w_e, w_e) + QM_R_W_REG * QM_R_W_REG);
    for (i = 0; i < 3; i++)
        dw_cmd[i] = dw_d[i] + QM_R_H_MAX * QM_TANH(w_e[i] / QM_R_SIGN_BOUNDARY) + QM_R_K1 * w_e[i] + robust * w_e[i]
                    + QM_R_K_R * xi[i];
    mat_vec3(J, dw_cmd, Jd);                                         /* Eq. (27) */
    mat_vec3(J, alpha_d, Ja);                                        /* the disturbance torque */
    for (i = 0; i < 3; i++) tq[i] = (Jd[i] - -cr[i]) - Ja[i];
}

/* robust._aligned_weight: the vertical weight kv while z_b is within 5 degrees of c, 1 beyond 10 */
static real_t aligned_weight(const real_t *c, const real_t *z, real_t kv)
{
    real_t n = QM_SQRT(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
    real_t cs = (c[0] * z[0] + c[1] * z[1] + c[2] * z[2]) / n;
    real_t share = rmin(1, rmax(0, (cs - QM_R_ALIGNED_COS_LO) / (QM_R_ALIGNED_COS_HI - QM_R_ALIGNED_COS_LO)));
    return 1 + (kv - 1) * share;
}

real_t qm_robust_thrust(const real_t c[3], const real_t R[9], const real_t w[3])
{
    const real_t mass = QM_R_MASS, dt = QM_R_DT;
    real_t e[3], z[3], n;
    int i;
    if (QM_R_THRUST_MODE == 0) return mass * QM_SQRT(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);   /* "flatness" */
    e[0] = dt * w[1];                                                /* z_b at the end of the step */
    e[1] = -dt * w[0];
    e[2] = 1;
    mat_vec3(R, e, z);
    n = QM_SQRT(z[0] * z[0] + z[1] * z[1] + z[2] * z[2]);
    for (i = 0; i < 3; i++) z[i] = z[i] / n;
    if (QM_R_THRUST_MODE == 2 && z[2] >= QM_R_VERTICAL_MIN_COS) return mass * c[2] / z[2];   /* "vertical" */
    if (QM_R_THRUST_MODE == 3) {                                     /* "weighted" */
        real_t kv = aligned_weight(c, z, QM_R_VERTICAL_WEIGHT);
        return mass * (kv * c[2] * z[2] + c[0] * z[0] + c[1] * z[1]) / (kv * z[2] * z[2] + z[0] * z[0] + z[1] * z[1]);
    }
    return mass * (c[0] * z[0] + c[1] * z[1] + c[2] * z[2]);         /* "projected" */
}

/* ------------------------------------------------------------------------------------ */
/* The chain of robust_step (without the plan, flatness and the allocation)               */
/* ------------------------------------------------------------------------------------ */
int qm_robust_filters_step(real_t t, const qm_rf_meas_t *raw, const real_t rpm_pred[4], const real_t R_des[9],
                           const real_t w_des[3], const real_t dw_des[3], const real_t a_plan[3], real_t T_flat,
                           real_t tq[3], real_t *T, real_t *fault_since)
{
    qm_guard_state_t *g = &G_;
    qm_estimator_state_t *s = &S_;
    real_t a_[3], c[3];
    int code = qm_guard_step(t, raw, rpm_pred, fault_since), i;
    if (code != QM_R_KERNEL_OK) return code;
    for (i = 0; i < 5; i++)   /* the guard's own buffer of this step: the accepted channels */
        g->meas.valid[i] = is_nan(g->since[i]) ? raw->valid[i] : 0;
    qm_estimator_update(t, &g->meas, rpm_pred);
    for (i = 0; i < 3; i++) a_[i] = a_plan[i] - s->d[i];
    c[0] = a_[0];
    c[1] = a_[1];
    c[2] = a_[2] + QM_R_G;
    *T = QM_SQRT(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) > QM_R_C_SMALL ? rmax(qm_robust_thrust(c, s->R, s->w), 0)
                                                                          : T_flat;
    qm_robust_torque(s->R, s->w, R_des, w_des, dw_des, s->alpha_d, tq);
    return code;
}
