/*
 * quadmpc_proposed.h -- the controller "@CONTROLLER@" of quadmpc for the vehicle "@VEHICLE@",
 * exported by `quadmpc export-c` (quadmpc @QUADMPC_VERSION@). Do not edit: regenerate.
 *
 * Xu et al., Drones 2023, 7, 557, Fig. 2: the linear MPC on snap (Sec. 3.1) at the plan
 * rate, and at the attitude rate differential flatness (Sec. 3.3), the attitude law of
 * Eq. (27) (Sec. 3.2), the allocation of Eq. (43) (Sec. 3.4) and the motor lead
 * (quadmpc's docs/design/allocation-and-motors.md "Motor lag"). The same arithmetic as quadmpc's
 * MPCController (compiled step), its QP solved by the vendored DAQP @DAQP_VERSION@ on
 * the same QP as quadmpc's Python backend.
 *
 * Not exported: the measurement guard (quadmpc's control/guard.py). This library takes
 * its measurements as they come; with the guard's gates never exceeded (a flight without
 * sensor faults) the guard passes every measurement through unchanged.
 *
 * Frames and units (as quadmpc.interfaces): _W world frame (z up), _B body frame, R_WB the
 * rotation from body to world stored row by row (R_WB[3*i + j] is row i, column j).
 * Times s, positions m, velocities m/s, accelerations m/s^2, rates rad/s, angular
 * accelerations rad/s^2, thrust N, torque N m, motor speeds RPM.
 *
 * Memory: static only, no heap. DAQP's setup of the axis QP ran at export: its factors are
 * const tables (qm_tables.c), and one DAQP workspace on static arrays serves the three axes
 * (per axis only its constraint states are kept, the warm start). No recursion in the law;
 * DAQP's working-set pivoting is recursive (daqp_pivot_last).
 * libm: @LIBM@ only.
 *
 * Rates: call qm_plan every QM_PLAN_PERIOD seconds (before qm_update at the same t) and
 * qm_update every QM_DT seconds; the motor lead assumes QM_DT.
 */
#ifndef QUADMPC_PROPOSED_H
#define QUADMPC_PROPOSED_H

#ifdef __cplusplus
extern "C" {
#endif

#include "qm_config.h"

/* Horizon of the MPC (steps), its sample time and the attitude step (s). */
#define QM_N @N@
extern const real_t QM_PLAN_PERIOD;
extern const real_t QM_DT;

/* Return codes. */
#define QM_OK 0
#define QM_ERR_NONFINITE 1      /* the attitude law produced a non-finite torque or thrust */
#define QM_ERR_ALLOCATION 2     /* the allocation's active set did not terminate (a bug) */
#define QM_ERR_INPUT 3          /* a NaN or inf among the inputs (nothing was changed) */
#define QM_ERR_NO_PLAN 4        /* qm_update before the first qm_plan */
#define QM_ERR_SETUP 5          /* called before qm_init */

/* One measurement (Table 6's channels). */
typedef struct {
    real_t p_W[3];     /* position, m, world */
    real_t v_W[3];     /* velocity, m/s, world */
    real_t a_W[3];     /* kinematic acceleration, m/s^2, world */
    real_t R_WB[9];    /* attitude, body to world, row by row */
    real_t w_B[3];     /* body rates, rad/s, body */
} qm_measurement_t;

/* The reference at one attitude step: yaw and its derivatives. */
typedef struct {
    real_t yaw;        /* rad */
    real_t yaw_rate;   /* rad/s */
    real_t yaw_acc;    /* rad/s^2 */
} qm_yaw_t;

/* What qm_update returns (quadmpc.interfaces.Command). */
typedef struct {
    real_t rpm[4];        /* commanded motor speeds, RPM (hold until the next qm_update) */
    real_t thrust;        /* desired collective thrust, N */
    real_t torque_B[3];   /* desired body torque, N m */
    real_t R_WB_des[9];   /* desired attitude, row by row */
    real_t w_B_des[3];    /* desired body rates, rad/s */
    real_t dw_B_des[3];   /* desired body angular acceleration, rad/s^2 */
    real_t p_W_des[3];    /* the plan at t: position m, velocity m/s, acceleration m/s^2 */
    real_t v_W_des[3];
    real_t a_W_des[3];
    int saturated;        /* the allocation sits at a motor limit */
    int solver_ok;        /* every axis QP of the last plan was solved */
    int mpc_failures;     /* failed axis solves since qm_init / qm_reset */
} qm_command_t;

/* Lay out the QP workspaces and reset the state; QM_OK or QM_ERR_SETUP. Call once. */
int qm_init(void);

/* Forget the plan, the previous snap and the motor model's state (motors at hover). */
void qm_reset(void);

/* The MPC at time t (s): ref_positions[k] is the reference position (m, world) at
 * t + (k + 1) QM_PLAN_PERIOD, k = 0 ... QM_N - 1 (Gamma of Eq. 11). QM_OK or QM_ERR_INPUT. */
int qm_plan(real_t t, const qm_measurement_t *meas, const real_t ref_positions[][3]);

/* One attitude step at time t (s): fills *out; QM_OK or an error code (the motor model's
 * state is unchanged on an error). */
int qm_update(real_t t, const qm_measurement_t *meas, const qm_yaw_t *yaw, qm_command_t *out);

/* Diagnostics of the last qm_plan: per axis 1 if the unconstrained shortcut settled it, the
 * DAQP exit flag of its last solve (0 if none) and its iterations. */
void qm_plan_info(int shortcut[3], int exitflag[3], int iterations[3]);

/* The last plan: returns its start time t0 (s) and writes its snaps (m/s^4, world) over
 * [t0 + k QM_PLAN_PERIOD, t0 + (k + 1) QM_PLAN_PERIOD), k = 0 ... QM_N - 1, per axis. */
real_t qm_plan_snaps(real_t snaps[][3]);

/* The acceleration box (Eqs. 16-17, m/s^2, world) of the last plan's stages k + 1 ... k + QM_N
 * per axis: the fixed box at every stage, or the adaptive box of that plan. */
void qm_plan_box(real_t lo[][3], real_t hi[][3]);

/* The jerk box's half-widths (m/s^3, the same on every axis) of the last plan's stages
 * k + 1 ... k + QM_N (MPCSettings.rate_limit), or infinity in an export without a jerk box. */
void qm_plan_jerk_box(real_t J[]);

#ifdef __cplusplus
}
#endif

#endif /* QUADMPC_PROPOSED_H */
