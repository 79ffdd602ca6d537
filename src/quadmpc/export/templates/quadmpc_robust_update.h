/*
 * quadmpc_robust_update.h -- robust's whole attitude step for the vehicle "@VEHICLE@", exported
 * by quadmpc (quadmpc @QUADMPC_VERSION@), given a plan. Do not edit: regenerate.
 *
 * qm_robust_update is control/robust.py's robust_step: the measurement guard, the filters on
 * the channels it accepts, flatness (Sec. 3.3) of the plan less the disturbance estimate d at t
 * and one step ahead, the thrust law, Eq. (27) with the tilt/heading error minus J alpha_d,
 * Eq. (43) within the speeds the motors reach by the next step, and the motor lead. Its
 * flatness, Eq. (43)'s active set and the lead are quadmpc_proposed.c's (this library compiles
 * that file into its own), the guard, filters, attitude law and thrust
 * quadmpc_robust_filters.c's. robust's plan (the reference shaper, the thrust ball, cost
 * "reference") is not exported: qm_robust_set_plan takes a plan computed elsewhere.
 * Units and frames as quadmpc_proposed.h; static memory only.
 */
#ifndef QUADMPC_ROBUST_UPDATE_H
#define QUADMPC_ROBUST_UPDATE_H

#ifdef __cplusplus
extern "C" {
#endif

#include "quadmpc_proposed.h"
#include "quadmpc_robust_filters.h"

/* Ready the attitude step without proposed's plan (its QP workspace is not laid out, so a
 * --gc-sections link keeps no MPC); QM_OK. Or qm_init, which also readies qm_plan. */
int qm_robust_init(void);

/* qm_init or qm_robust_init (once), then this: the guard, the filters, the motor model (at hover), no plan. */
void qm_robust_reset(void);

/* The motor model's predicted speeds (RPM) and their rates (RPM/s), which the plan reads. */
void qm_robust_motors(real_t rpm_pred[4], real_t rpm_rate[4]);

/* The plan the attitude steps follow: its start t0 (s), sample time Ts (s), the state x(k) per
 * axis [p, v, a, j] (m, m/s, m/s^2, m/s^3) and the snaps (m/s^4) of its QM_N intervals. */
int qm_robust_set_plan(real_t t0, real_t Ts, const real_t x0[3][4], const real_t snaps[][3]);

/* One attitude step at t (s) from the raw measurement (valid[] as it arrived) and the
 * reference's yaw: fills *out. QM_OK, QM_ERR_NO_PLAN, QM_ERR_SETUP, QM_ERR_NONFINITE,
 * QM_ERR_ALLOCATION, or the guard's stop code (QM_R_SENSOR_FAULT_BASE + 4 channel + reason,
 * QM_R_MOTOR_FAULT_BASE + 2 motor + off, QM_R_LOST_TRACKING_BASE + channel) with *fault_since
 * the time the fault was first seen (s); the motor model is unchanged on an error. */
int qm_robust_update(real_t t, const qm_rf_meas_t *raw, const qm_yaw_t *yaw, qm_command_t *out, real_t *fault_since);

#ifdef __cplusplus
}
#endif

#endif /* QUADMPC_ROBUST_UPDATE_H */
