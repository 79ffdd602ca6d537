/*
 * quadmpc_robust.c -- robust's whole step for the vehicle "@VEHICLE@", exported by quadmpc
 * (quadmpc @QUADMPC_VERSION@): the attitude step of quadmpc_robust_update.c (this file compiles
 * it into its own) and qm_robust_plan, control/robust.py's RobustController.plan: the filters'
 * estimate carried to t, the initial acceleration and jerk, the reference window (shifted when
 * t is one Ts later), the reference shaper (shaping.py's ReferenceShaper with its catch-up MPC)
 * and the tracking MPC (quadmpc_robust_plan.c), whose plan the attitude steps then follow.
 * Double precision; static memory only. Do not edit: regenerate.
 */
#include "quadmpc_robust_update.c"
#include "quadmpc_robust.h"

#if QM_N != QM_RP_N
#error "robust's plan and attitude step disagree on the horizon"
#endif

static struct {
    int have_window;              /* _reference_window's previous window */
    real_t window_t0, window[5][QM_N + 1][3];
    int have_t, catching_up, engaged, have_joined;   /* ReferenceShaper */
    real_t t, x[3][4], engaged_at, joined_at;
    real_t shaped[5][QM_N + 1][3];
} R;

static real_t rp_norm3(real_t a, real_t b, real_t c) { return QM_SQRT(a * a + b * b + c * c); }

static void shaper_reset(void)
{
    qm_lmpc_reset(&QM_RP_SHAPE, qm_rp_state(1), NULL);
    if (QM_RP_HAS_CATCHUP) qm_lmpc_reset(&QM_RP_CATCH, qm_rp_state(2), NULL);
    R.catching_up = 0;
    R.have_t = 0;
    R.engaged = 0;
    R.have_joined = 0;
}

void qm_robust_plan_reset(void)
{
    R.have_window = 0;
    qm_lmpc_reset(&QM_RP_TRACK, qm_rp_state(0), NULL);
    shaper_reset();
}

int qm_robust_plan_init(void)
{
    int flag = qm_rp_init();
    if (flag < 0) return QM_ERR_SETUP;
    qm_robust_plan_reset();
    return QM_OK;
}

/* ReferenceShaper._radius: the shaping MPC's thrust-ball radius at thrust scale k, m/s^2 */
static real_t radius(real_t k) { return k * QM_RP_SHAPE.thrust_fraction * QM_RP_SHAPE.thrust_max / QM_RP_SHAPE.mass; }

/* ReferenceShaper.shape: the window D shaped to the vehicle's limits (or D itself until started) */
static const real_t (*shape(real_t t, const real_t (*D)[QM_N + 1][3], const real_t *off, real_t k,
                            const real_t *p, const real_t *v))[QM_N + 1][3]
{
    const real_t Ts = QM_RP_SHAPE.Ts;
    const qm_lmpc_tables_t *T;
    qm_lmpc_state_t *s;
    int first, i, c, j;
    if (R.have_t && fabs(t - (R.t + Ts)) > 1e-9 * rmax(1.0, fabs(t))) shaper_reset();
    first = !R.have_t;
    R.t = t;
    R.have_t = 1;
    if (R.catching_up) {   /* joined: on the reference from here */
        if (rp_norm3(R.x[0][0] - D[0][0][0], R.x[1][0] - D[0][0][1], R.x[2][0] - D[0][0][2]) <= QM_RP_JOINED_P
            && rp_norm3(R.x[0][1] - D[1][0][0], R.x[1][1] - D[1][0][1], R.x[2][1] - D[1][0][2]) <= QM_RP_JOINED_V) {
            R.catching_up = 0;
            R.engaged = 0;
            R.joined_at = t;
            R.have_joined = 1;
        }
    }
    if (!R.engaged) {
        /* _feasible: the reference's thrust acceleration inside the ball */
        real_t c0 = D[2][0][0] + 0.0 - off[0], c1 = D[2][0][1] + 0.0 - off[1], c2 = D[2][0][2] + QM_RP_SHAPE.g - off[2];
        if (!(rp_norm3(c0, c1, c2) <= radius(k) * (1.0 + 1e-12))) return D;
        if (first && QM_RP_HAS_CATCHUP
            && rp_norm3(v[0] - D[1][0][0], v[1] - D[1][0][1], v[2] - D[1][0][2]) > QM_RP_FAR_SHARE * Ts * radius(k)) {
            qm_lmpc_reset(&QM_RP_CATCH, qm_rp_state(2), NULL);   /* from the vehicle: p, v, no a or j */
            for (i = 0; i < 3; i++) {
                R.x[i][0] = p[i];
                R.x[i][1] = v[i];
                R.x[i][2] = 0.0;
                R.x[i][3] = 0.0;
            }
            R.catching_up = 1;
            R.engaged = 1;
            R.engaged_at = t;
        }
    }
    if (!R.engaged) {   /* on the reference as if it had followed it: its state and its snap before t */
        qm_lmpc_reset(&QM_RP_SHAPE, qm_rp_state(1), D[4][0]);
        for (i = 0; i < 3; i++)
            for (c = 0; c < 4; c++) R.x[i][c] = D[c][0][i];
        R.engaged = 1;
        R.engaged_at = t;
    }
    T = R.catching_up ? &QM_RP_CATCH : &QM_RP_SHAPE;
    s = qm_rp_state(R.catching_up ? 2 : 1);
    if (qm_lmpc_solve(T, s, (const double(*)[4])R.x, D, off, k) != 0) return NULL;
    for (j = 0; j <= QM_N; j++)
        for (i = 0; i < 3; i++) {
            for (c = 0; c < 4; c++) R.shaped[c][j][i] = s->states[j][i][c];
            R.shaped[4][j][i] = s->snaps[j < QM_N ? j : QM_N - 1][i];
        }
    for (i = 0; i < 3; i++)
        for (c = 0; c < 4; c++) R.x[i][c] = s->states[1][i][c];   /* the state the first snap reaches */
    return (const real_t(*)[QM_N + 1][3])R.shaped;
}

int qm_robust_plan(real_t t, const qm_rf_meas_t *raw, const real_t D_new[5][QM_N + 1][3], real_t *fault_since)
{
    qm_estimator_state_t *e = qm_estimator_state();
    const real_t (*D)[QM_N + 1][3];
    real_t p[3], v[3], x[3][4], off[3], scale, Ts = QM_RP_TRACK.Ts;
    int i, c, j;
    qm_lmpc_state_t *s = qm_rp_state(0);
    if (!S.ready) return QM_ERR_SETUP;
    for (c = 0; c < 5; c++)
        for (j = 0; j <= QM_N; j++)
            for (i = 0; i < 3; i++)
                if (!finite(D_new[c][j][i])) return QM_ERR_INPUT;
    if (e->initialised == 0.0) {   /* before the first update: the filters initialised with meas */
        qm_guard_state_t *g = qm_guard_state();
        int code = qm_guard_step(t, raw, S.rpm_pred, fault_since);
        if (code != QM_R_KERNEL_OK) return code;
        for (i = 0; i < 5; i++) g->meas.valid[i] = g->since[i] != g->since[i] ? raw->valid[i] : 0;
        qm_estimator_update(t, &g->meas, S.rpm_pred);
    }
    qm_estimator_predict(t, p, v);
    for (i = 0; i < 3; i++) {
        x[i][0] = p[i];
        x[i][1] = v[i];
    }
    if (!S.have_plan) {   /* the first plan starts from the estimated acceleration, no jerk */
        for (i = 0; i < 3; i++) {
            x[i][2] = e->u_prev[i] + e->d[i];
            x[i][3] = 0.0;
        }
    } else {
        real_t pp[3], vv[3], a[3], jj[3], sn[3];
        plan_core(t, pp, vv, a, jj, sn);
        for (i = 0; i < 3; i++) {
            x[i][2] = a[i];
            x[i][3] = jj[i];
        }
    }
    /* _reference_window: shifted from the previous window when t is one Ts later */
    if (R.have_window && fabs(t - (R.window_t0 + Ts)) <= 1e-9 * rmax(1.0, fabs(t))) {
        for (c = 0; c < 5; c++)
            for (i = 0; i < 3; i++) {
                for (j = 0; j < QM_N; j++) R.window[c][j][i] = R.window[c][j + 1][i];
                R.window[c][QM_N][i] = D_new[c][QM_N][i];
            }
    } else {
        memcpy(R.window, D_new, sizeof(R.window));
    }
    R.window_t0 = t;
    R.have_window = 1;
    for (i = 0; i < 3; i++) off[i] = e->b[i];
    scale = 1.0 + e->eta;
    D = shape(t, (const real_t(*)[QM_N + 1][3])R.window, off, scale, p, v);
    if (D == NULL) return QM_ERR_INPUT;
    if (qm_lmpc_solve(&QM_RP_TRACK, s, (const double(*)[4])x, D, off, scale) != 0) return QM_ERR_INPUT;
    S.n_failures = s->n_failures;
    S.solver_ok = s->n_failed == 0;
    return qm_robust_set_plan(t, Ts, (const real_t(*)[4])x, (const real_t(*)[3])s->snaps);
}
