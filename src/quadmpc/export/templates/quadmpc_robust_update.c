/*
 * quadmpc_robust_update.c -- robust's attitude step (quadmpc_robust_update.h). It compiles
 * quadmpc_proposed.c into this translation unit, so that flatness (flat_core), the plan's
 * evaluation (plan_core), Eq. (43)'s active set and the motor lead are that file's, unchanged;
 * build this file instead of quadmpc_proposed.c. Transcribed from robust.robust_step,
 * robust_desired_nb, controllers.finish_nb and reachable_core, allocation.allocate_core and
 * allocation.roll_pitch_thrust_nb.
 */
#include "quadmpc_proposed.c"
#include "quadmpc_robust_update.h"

/* controllers.reachable_core: per-motor bounds on the squared speeds the lead reaches by t + dt */
static void reachable(real_t *lo, real_t *hi)
{
    int i;
    for (i = 0; i < 4; i++) {
        real_t base, a, b;
        if (!QM_LEAD_ENABLED) {
            lo[i] = QM_LEAD_OMEGA_MIN * QM_LEAD_OMEGA_MIN;
            hi[i] = QM_LEAD_OMEGA_MAX * QM_LEAD_OMEGA_MAX;
            continue;
        }
        base = S.rpm_pred[i] * QM_LEAD_DECAY;
        a = rclip(base + QM_LEAD_OMEGA_MIN * (1 - QM_LEAD_DECAY), QM_LEAD_OMEGA_MIN, QM_LEAD_OMEGA_MAX);
        b = rclip(base + QM_LEAD_OMEGA_MAX * (1 - QM_LEAD_DECAY), QM_LEAD_OMEGA_MIN, QM_LEAD_OMEGA_MAX);
        lo[i] = a * a;
        hi[i] = b * b;
    }
}

/* allocation.roll_pitch_thrust_nb: the thrust (N) moved into the range at which Eq. (3) gives the
 * roll and pitch torques tx, ty (N m) with every squared speed in [omega_min^2, omega_max^2];
 * lowered to its top, raised to its bottom but at most to raise_to, kept where the range is empty */
static real_t roll_pitch_thrust(real_t tx, real_t ty, real_t T, real_t raise_to)
{
    real_t lo = -(real_t)INFINITY, hi = (real_t)INFINITY;
    int i;
    for (i = 0; i < 4; i++) {
        real_t u0 = QM_D_INV[4 * i] * tx + QM_D_INV[4 * i + 1] * ty, d = QM_D_INV[4 * i + 3];
        if (d > 0) {
            lo = rmax(lo, (QM_U_LO - u0) / d);
            hi = rmin(hi, (QM_U_HI - u0) / d);
        } else if (d < 0) {
            lo = rmax(lo, (QM_U_HI - u0) / d);
            hi = rmin(hi, (QM_U_LO - u0) / d);
        }
    }
    if (lo > hi) return T;
    if (T < lo) return rmax(T, rmin(lo, raise_to));
    return rmin(T, hi);
}

/* allocation.allocate_core with per-motor bounds u_lo, u_hi (RPM^2) */
static int allocate_within(const real_t *tq, real_t T, const real_t *u_lo, const real_t *u_hi, real_t *omega,
                           int *saturated)
{
    real_t b[4], u[4];
    int i, inside = 1;
    b[0] = tq[0];
    b[1] = tq[1];
    b[2] = tq[2];
    b[3] = T;
    mat4_vec(QM_D_INV, b, u);           /* Eq. (3) inverted */
    for (i = 0; i < 4; i++)
        if (!(u[i] > u_lo[i] && u[i] < u_hi[i])) inside = 0;   /* strict: on a limit is saturated */
    *saturated = 0;
    if (!inside) {
        real_t c[4], lo[4], hi[4], x[4];
        int state[4];
        for (i = 0; i < 4; i++) {
            c[i] = QM_W_SQRT[i] * b[i];
            lo[i] = u_lo[i] / QM_ALLOC_SCALE;
            hi[i] = u_hi[i] / QM_ALLOC_SCALE;
        }
        if (!active_set(c, lo, hi, x, state)) return QM_ERR_ALLOCATION;
        for (i = 0; i < 4; i++) {
            if (state[i] < 0) u[i] = u_lo[i];   /* bound values exactly */
            else if (state[i] > 0) u[i] = u_hi[i];
            else u[i] = rclip(x[i] * QM_ALLOC_SCALE, u_lo[i], u_hi[i]);
            if (state[i] != 0) *saturated = 1;
        }
    }
    for (i = 0; i < 4; i++) omega[i] = QM_SQRT(u[i]);
    return QM_OK;
}

int qm_robust_init(void)
{
    qm_robust_reset();
    S.ready = 1;
    return QM_OK;
}

void qm_robust_reset(void)
{
    qm_reset();
    qm_guard_reset();
    qm_estimator_reset();
}

void qm_robust_motors(real_t rpm_pred[4], real_t rpm_rate[4])
{
    int i;
    for (i = 0; i < 4; i++) {
        rpm_pred[i] = S.rpm_pred[i];
        rpm_rate[i] = S.rpm_rate[i];
    }
}

int qm_robust_set_plan(real_t t0, real_t Ts, const real_t x0[3][4], const real_t snaps[][3])
{
    int i, c, k;
    if (!S.ready) return QM_ERR_SETUP;
    if (!finite(t0) || !finite(Ts) || !(Ts > 0)) return QM_ERR_INPUT;
    for (i = 0; i < 3; i++)
        for (c = 0; c < 4; c++)
            if (!finite(x0[i][c])) return QM_ERR_INPUT;
    for (k = 0; k < N; k++)
        for (i = 0; i < 3; i++)
            if (!finite(snaps[k][i])) return QM_ERR_INPUT;
    S.plan_t0 = t0;
    S.plan_Ts = Ts;
    for (i = 0; i < 3; i++)
        for (c = 0; c < 4; c++) S.plan_x0[i][c] = x0[i][c];
    for (k = 0; k < N; k++)
        for (i = 0; i < 3; i++) S.plan_snaps[k][i] = snaps[k][i];
    S.have_plan = 1;
    return QM_OK;
}

int qm_robust_update(real_t t, const qm_rf_meas_t *raw, const qm_yaw_t *yaw, qm_command_t *out, real_t *fault_since)
{
    qm_guard_state_t *g = qm_guard_state();
    qm_estimator_state_t *e = qm_estimator_state();
    real_t p[3], v[3], a[3], j[3], s[3], a_[3], c[3], R_des[9], tq[3], lo[4], hi[4], omega[4], T, h;
    flat_t f, fl;
    qm_yaw_t yl;
    int i, code, saturated;
    if (!S.ready) return QM_ERR_SETUP;
    if (!S.have_plan) return QM_ERR_NO_PLAN;
    code = qm_guard_step(t, raw, S.rpm_pred, fault_since);
    if (code != QM_R_KERNEL_OK) return code;
    for (i = 0; i < 5; i++)   /* the guard's own buffer of this step: the accepted channels */
        g->meas.valid[i] = g->since[i] != g->since[i] ? raw->valid[i] : 0;
    qm_estimator_update(t, &g->meas, S.rpm_pred);
    /* robust_desired_nb: the plan through flatness with d subtracted, at t ... */
    plan_core(t, p, v, a, j, s);
    for (i = 0; i < 3; i++) a_[i] = a[i] - e->d[i];
    flat_core(a_, j, s, yaw, &f);
    for (i = 0; i < 3; i++) {
        R_des[3 * i + 0] = f.x_b[i];   /* columns x_b, y_b, z_b */
        R_des[3 * i + 1] = f.y_b[i];
        R_des[3 * i + 2] = f.z_b[i];
        out->w_B_des[i] = f.w[i];
        out->dw_B_des[i] = f.dw[i];
        out->p_W_des[i] = p[i];
        out->v_W_des[i] = v[i];
        out->a_W_des[i] = a[i];
        S.y_prev[i] = f.y_b[i];
    }
    for (i = 0; i < 9; i++) out->R_WB_des[i] = R_des[i];
    S.have_prev = 1;
    /* ... and one step ahead (the feed-forward the motor lead realises at the end of the step),
     * the yaw there the reference's at t continued by its rate and acceleration */
    h = QM_DT;
    plan_core(t + h, p, v, a, j, s);
    for (i = 0; i < 3; i++) a_[i] = a[i] - e->d[i];
    yl.yaw = yaw->yaw + h * (yaw->yaw_rate + (real_t)0.5 * h * yaw->yaw_acc);
    yl.yaw_rate = yaw->yaw_rate + h * yaw->yaw_acc;
    yl.yaw_acc = yaw->yaw_acc;
    flat_core(a_, j, s, &yl, &fl);
    c[0] = a_[0];
    c[1] = a_[1];
    c[2] = a_[2] + QM_FLAT_G;
    T = fl.T;
    if (QM_SQRT(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) > QM_R_C_SMALL) T = rmax(qm_robust_thrust(c, e->R, e->w), 0);
    out->solver_ok = S.solver_ok;
    out->mpc_failures = S.n_failures;
    /* Eq. (27) on the estimate, minus J alpha_d (qm_robust_torque) */
    qm_robust_torque(e->R, e->w, R_des, f.w, fl.dw, e->alpha_d, tq);
    T = roll_pitch_thrust(tq[0], tq[1], T, QM_FLAT_MASS * QM_FLAT_G);   /* roll and pitch before the thrust */
    /* controllers.finish_nb: Eq. (43) within the reachable speeds, the motor lead */
    if (!(finite(tq[0]) && finite(tq[1]) && finite(tq[2]) && finite(T))) return QM_ERR_NONFINITE;
    reachable(lo, hi);
    code = allocate_within(tq, T, lo, hi, omega, &saturated);
    if (code != QM_OK) return code;
    lead(omega, out->rpm);
    for (i = 0; i < 3; i++) out->torque_B[i] = tq[i];
    out->thrust = T;
    out->saturated = saturated;
    return QM_OK;
}
