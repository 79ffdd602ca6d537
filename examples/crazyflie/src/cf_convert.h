/*
 * cf_convert.h -- the Crazyflie firmware's units and frames to quadmpc's export (quadmpc_proposed.h).
 *
 * Firmware side (stabilizer_types.h): positions m, velocities m/s, state->acc in g with gravity
 * removed (world frame), sensors->gyro deg/s (body frame, x forward, y left, z up),
 * state->attitude deg in the legacy CF2 convention where pitch is inverted,
 * state->attitudeQuaternion body to world stored x, y, z, w; setpoint attitude deg, attitude
 * rates deg/s, acceleration m/s^2.
 * quadmpc side (quadmpc.interfaces): SI units, rad, rad/s, world z up, R_WB body to world row
 * by row. The body and world frames are the same axes on both sides; only units, the legacy
 * pitch sign and the quaternion's storage order differ.
 */
#ifndef CF_CONVERT_H
#define CF_CONVERT_H

#include "stabilizer_types.h"
#include "quadmpc_proposed.h"

/* R_WB (row by row) of the firmware's attitude quaternion (x, y, z, w; normalised here). */
void cf_rot_from_quat(const quaternion_t *q, real_t R_WB[9]);

/* R_WB of the firmware's Euler angles (deg; yaw-pitch-roll, Z-Y-X, legacy pitch sign). */
void cf_rot_from_legacy_euler(const attitude_t *att, real_t R_WB[9]);

/* The heading of R_WB in Eq. (35)'s sense: the yaw psi with x_c = [cos psi, sin psi, 0]
 * orthogonal to the body y axis, atan2(-R[0][1], R[1][1]) (rad). */
real_t cf_yaw_of_rot(const real_t R_WB[9]);

/* The export's measurement from the firmware's estimate and sensors: p, v, a = acc * g
 * (GRAVITY_MAGNITUDE), R_WB from the quaternion, w_B = gyro in rad/s. */
void cf_measurement(const state_t *state, const sensorData_t *sensors, qm_measurement_t *m);

/* The reference positions of qm_plan at t + (k + 1) QM_PLAN_PERIOD, k = 0 ... QM_N - 1, from the
 * one setpoint the firmware has, per axis by its mode:
 *   modeAbs:      p + v tau + a (tau^2 / 2) for tau <= accel_horizon, then constant velocity
 *                 v + a accel_horizon (the setpoint's velocity and acceleration; s);
 *   modeVelocity: the measured position + v tau;
 *   modeDisable:  the measured position (the MPC brakes that axis to rest).
 * accel_horizon (s) >= 0. */
void cf_reference_positions(const setpoint_t *sp, const qm_measurement_t *m, real_t accel_horizon,
                            real_t ref_positions[][3]);

/* The yaw reference: mode.yaw == modeAbs: attitude.yaw (deg -> rad) and attitudeRate.yaw;
 * modeVelocity: *yaw_hold advanced by attitudeRate.yaw * dt; else mode.quat == modeAbs: the
 * heading of attitudeQuaternion and attitudeRate.yaw; otherwise *yaw_hold, at rest. Rates in
 * deg/s -> rad/s; yaw acceleration 0. *yaw_hold becomes the yaw returned. */
void cf_yaw_reference(const setpoint_t *sp, real_t dt, real_t *yaw_hold, qm_yaw_t *yaw);

/* Collective thrust (N) and body torque (N m) of commanded motor speeds (RPM): the vehicle's
 * own map, the inverse of Eq. (43)'s D^-1 (QM_D_INV), solved by Gaussian elimination with
 * partial pivoting. Returns 0, or 1 if D^-1 is singular to working precision. */
int cf_wrench_from_rpm(const real_t rpm[4], real_t *thrust, real_t torque_B[3]);

/* The number of firmware ticks (rate_hz, e.g. RATE_MAIN_LOOP) in period_s, or 0 if period_s is
 * not a whole number of ticks (within 1e-6 of one). */
uint32_t cf_ticks(real_t period_s, uint32_t rate_hz);

#endif /* CF_CONVERT_H */
