/*
 * quadmpc_robust_filters.h -- the per-step parts of quadmpc's controller "robust" for the vehicle
 * "@VEHICLE@", exported by quadmpc (quadmpc @QUADMPC_VERSION@). Do not edit: regenerate.
 *
 * Beyond Xu et al., Drones 2023, 7, 557 (quadmpc's docs/design/robust.md): the measurement
 * guard (control/guard.py, guard_nb), the two Kalman filters of the kinematics with the
 * disturbance as an integrating state (control/estimation.py, estimator_update_nb and
 * StateEstimator.predict), Eq. (27) with the tilt/heading split of the attitude error and the
 * disturbance torque (control/robust.py, robust_torque_nb, tilt_yaw_error_nb) and the thrust
 * for the planned thrust acceleration (thrust_nb). The same formulas, order of operations and
 * branches as the numba kernels; every number of the vehicle and the settings is in
 * qm_robust_tables.c, generated from the Python objects.
 *
 * Not here: robust's plan (the reference shaper, the thrust ball, cost "reference"), its
 * flatness with the estimate and its allocation.
 *
 * Frames and units (as quadmpc.interfaces): _W world (z up), _B body, R_WB body to world row
 * by row. s, m, m/s, m/s^2, rad, rad/s, rad/s^2, N, N m, RPM.
 * Memory: static only, no heap, no recursion. libm: @LIBM@ only.
 */
#ifndef QUADMPC_ROBUST_FILTERS_H
#define QUADMPC_ROBUST_FILTERS_H

#ifdef __cplusplus
extern "C" {
#endif

#include "qm_config.h"
#include "qm_robust_tables.h"

#define QM_R_NAN ((real_t)NAN)
#define QM_R_INF ((real_t)INFINITY)

/* One measurement with its validity per channel (position, velocity, acceleration, attitude,
 * rate; 1 arrived, 0 not): quadmpc.interfaces.MeasurementBuffers. */
typedef struct {
    real_t p_W[3];
    real_t v_W[3];
    real_t a_W[3];
    real_t R_WB[9];
    real_t w_B[3];
    real_t valid[5];
} qm_rf_meas_t;

/* The guard's state (control/guard.py GuardState, the same fields; NaN marks "not set"). */
typedef struct {
    qm_rf_meas_t meas;         /* the values to use at the current step */
    qm_rf_meas_t prev;         /* those of the previous step */
    qm_rf_meas_t raw_prev;     /* the previous raw measurement */
    real_t since[5], reason[5], good[5], t_ok[5];
    real_t tau_prev[3], a_model[3], residual[3], L0[3], integral[3], drive[3];
    real_t thrust_residual[2], motor_since[4], t_last, code[2], saturation[2], saturated_before[5];
} qm_guard_state_t;

/* The filters' state (control/estimation.py EstimatorState, without the compiled scratch). */
typedef struct {
    real_t p[3], v[3], d[3], P_t[9], R[9], w[3], alpha_d[3], P_r[9], u_prev[3], tau_prev[3];
    real_t eta, b[3], P_s[16], u_hist[QM_R_HIST][3], u_head, t_last, initialised;
} qm_estimator_state_t;

/* Guard codes (quadmpc.interfaces): QM_R_KERNEL_OK, or a sensor-fault, motor-fault or
 * lost-tracking stop code; *fault_since the time the fault was first seen, s. */
void qm_guard_reset(void);
int qm_guard_step(real_t t, const qm_rf_meas_t *raw, const real_t rpm_pred[4], real_t *fault_since);
qm_guard_state_t *qm_guard_state(void);

/* The filters: update with a measurement (its valid[] marks the channels to use) and the
 * motor speeds the motor model predicts at t; predict p, v at t from the last update. */
void qm_estimator_reset(void);
void qm_estimator_update(real_t t, const qm_rf_meas_t *m, const real_t rpm_pred[4]);
void qm_estimator_predict(real_t t, real_t p[3], real_t v[3]);
qm_estimator_state_t *qm_estimator_state(void);

/* sizeof of qm_rf_meas_t, qm_guard_state_t, qm_estimator_state_t (a caller's mirror checks its layout). */
void qm_robust_filters_sizes(int sizes[3]);

/* Eq. (27) with the tilt/heading error, w^d and dw^d (desired frame) taken into the body frame,
 * minus J alpha_d: the body torque tq (N m). R, R_des row by row. */
void qm_robust_torque(const real_t R[9], const real_t w[3], const real_t R_des[9], const real_t w_des[3],
                      const real_t dw_des[3], const real_t alpha_d[3], real_t tq[3]);

/* The collective thrust (N) for the thrust acceleration c (m/s^2, world) planned for the end of
 * the step, with the attitude estimate R and rates w (robust.thrust_nb, the settings' mode). */
real_t qm_robust_thrust(const real_t c[3], const real_t R[9], const real_t w[3]);

/* One step of the parts above as robust_step chains them: the guard, the filters on the
 * channels it accepts, Eq. (27) on the estimate with the given desired attitude, rates and
 * angular acceleration (from flatness), and the thrust for c = a_plan - d + g e3 (a_plan the
 * plan's acceleration one step ahead, d the disturbance estimate), max(thrust, 0), or T_flat
 * (flatness's thrust) where |c| <= QM_R_C_SMALL. Returns the guard's code; tq and *T are
 * written only when it is QM_R_KERNEL_OK. */
int qm_robust_filters_step(real_t t, const qm_rf_meas_t *raw, const real_t rpm_pred[4], const real_t R_des[9],
                           const real_t w_des[3], const real_t dw_des[3], const real_t a_plan[3], real_t T_flat,
                           real_t tq[3], real_t *T, real_t *fault_since);

#ifdef __cplusplus
}
#endif

#endif /* QUADMPC_ROBUST_FILTERS_H */
