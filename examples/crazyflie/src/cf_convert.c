/* cf_convert.c -- see cf_convert.h. */
#include <math.h>
#include "cf_convert.h"
#include "qm_tables.h"
#include "physicalConstants.h"

/* libm on real_t: float functions in a float32 export (no double arithmetic on the MCU) */
#ifdef QM_FLOAT32
#define CF_SQRT sqrtf
#define CF_SIN sinf
#define CF_COS cosf
#define CF_ATAN2 atan2f
#define CF_FLOOR floorf
#define CF_FABS fabsf
#else
#define CF_SQRT sqrt
#define CF_SIN sin
#define CF_COS cos
#define CF_ATAN2 atan2
#define CF_FLOOR floor
#define CF_FABS fabs
#endif

/* degrees to radians: pi / 180 */
#define CF_DEG2RAD ((real_t)0.017453292519943295769)

void cf_rot_from_quat(const quaternion_t *q, real_t R[9])
{
    real_t x = q->x, y = q->y, z = q->z, w = q->w;
    real_t n = CF_SQRT(x * x + y * y + z * z + w * w);
    if (n > (real_t)0) { x /= n; y /= n; z /= n; w /= n; } else { x = y = z = 0; w = 1; }
    R[0] = 1 - 2 * (y * y + z * z); R[1] = 2 * (x * y - w * z);     R[2] = 2 * (x * z + w * y);
    R[3] = 2 * (x * y + w * z);     R[4] = 1 - 2 * (x * x + z * z); R[5] = 2 * (y * z - w * x);
    R[6] = 2 * (x * z - w * y);     R[7] = 2 * (y * z + w * x);     R[8] = 1 - 2 * (x * x + y * y);
}

void cf_rot_from_legacy_euler(const attitude_t *att, real_t R[9])
{
    /* kalman_core.c: state->attitude.pitch = -pitch * RAD_TO_DEG; R = Rz(yaw) Ry(pitch) Rx(roll) */
    real_t r = (real_t)att->roll * CF_DEG2RAD, p = -(real_t)att->pitch * CF_DEG2RAD;
    real_t yw = (real_t)att->yaw * CF_DEG2RAD;
    real_t cr = CF_COS(r), sr = CF_SIN(r), cp = CF_COS(p), sp = CF_SIN(p), cy = CF_COS(yw), sy = CF_SIN(yw);
    R[0] = cy * cp; R[1] = cy * sp * sr - sy * cr; R[2] = cy * sp * cr + sy * sr;
    R[3] = sy * cp; R[4] = sy * sp * sr + cy * cr; R[5] = sy * sp * cr - cy * sr;
    R[6] = -sp;     R[7] = cp * sr;                R[8] = cp * cr;
}

real_t cf_yaw_of_rot(const real_t R[9])
{
    return CF_ATAN2(-R[1], R[4]);
}

void cf_measurement(const state_t *state, const sensorData_t *sensors, qm_measurement_t *m)
{
    const real_t g = (real_t)GRAVITY_MAGNITUDE;
    m->p_W[0] = state->position.x; m->p_W[1] = state->position.y; m->p_W[2] = state->position.z;
    m->v_W[0] = state->velocity.x; m->v_W[1] = state->velocity.y; m->v_W[2] = state->velocity.z;
    /* state->acc: R * (accelerometer, g) - e3, i.e. the kinematic acceleration in g */
    m->a_W[0] = (real_t)state->acc.x * g; m->a_W[1] = (real_t)state->acc.y * g;
    m->a_W[2] = (real_t)state->acc.z * g;
    cf_rot_from_quat(&state->attitudeQuaternion, m->R_WB);
    /* the gyro is in the right-handed body frame (controller_lee.c uses it unchanged) */
    m->w_B[0] = (real_t)sensors->gyro.x * CF_DEG2RAD;
    m->w_B[1] = (real_t)sensors->gyro.y * CF_DEG2RAD;
    m->w_B[2] = (real_t)sensors->gyro.z * CF_DEG2RAD;
}

void cf_reference_positions(const setpoint_t *sp, const qm_measurement_t *m, real_t accel_horizon,
                            real_t ref[][3])
{
    const stab_mode_t mode[3] = {sp->mode.x, sp->mode.y, sp->mode.z};
    const real_t p[3] = {sp->position.x, sp->position.y, sp->position.z};
    const real_t v[3] = {sp->velocity.x, sp->velocity.y, sp->velocity.z};
    const real_t a[3] = {sp->acceleration.x, sp->acceleration.y, sp->acceleration.z};
    for (int k = 0; k < QM_N; k++) {
        real_t tau = (real_t)(k + 1) * QM_PLAN_PERIOD;
        real_t ta = tau < accel_horizon ? tau : accel_horizon;
        for (int i = 0; i < 3; i++) {
            if (mode[i] == modeAbs) {
                ref[k][i] = p[i] + v[i] * tau + a[i] * (ta * ta / 2 + ta * (tau - ta));
            } else if (mode[i] == modeVelocity) {
                ref[k][i] = m->p_W[i] + v[i] * tau;
            } else {
                ref[k][i] = m->p_W[i];
            }
        }
    }
}

void cf_yaw_reference(const setpoint_t *sp, real_t dt, real_t *yaw_hold, qm_yaw_t *yaw)
{
    yaw->yaw_acc = 0;
    if (sp->mode.yaw == modeAbs) {
        yaw->yaw = (real_t)sp->attitude.yaw * CF_DEG2RAD;
        yaw->yaw_rate = (real_t)sp->attitudeRate.yaw * CF_DEG2RAD;
    } else if (sp->mode.yaw == modeVelocity) {
        yaw->yaw_rate = (real_t)sp->attitudeRate.yaw * CF_DEG2RAD;
        yaw->yaw = *yaw_hold + yaw->yaw_rate * dt;
    } else if (sp->mode.quat == modeAbs) {
        real_t R[9];
        cf_rot_from_quat(&sp->attitudeQuaternion, R);
        yaw->yaw = cf_yaw_of_rot(R);
        yaw->yaw_rate = (real_t)sp->attitudeRate.yaw * CF_DEG2RAD;
    } else {
        yaw->yaw = *yaw_hold;
        yaw->yaw_rate = 0;
    }
    *yaw_hold = yaw->yaw;
}

int cf_wrench_from_rpm(const real_t rpm[4], real_t *thrust, real_t torque_B[3])
{
    real_t A[4][5];
    for (int i = 0; i < 4; i++) {
        for (int j = 0; j < 4; j++) A[i][j] = QM_D_INV[4 * i + j];
        A[i][4] = rpm[i] * rpm[i];
    }
    for (int c = 0; c < 4; c++) {
        int piv = c;
        for (int i = c + 1; i < 4; i++) if (CF_FABS(A[i][c]) > CF_FABS(A[piv][c])) piv = i;
        if (!(CF_FABS(A[piv][c]) > (real_t)0)) return 1;
        if (piv != c) for (int j = 0; j < 5; j++) { real_t s = A[c][j]; A[c][j] = A[piv][j]; A[piv][j] = s; }
        for (int i = c + 1; i < 4; i++) {
            real_t f = A[i][c] / A[c][c];
            for (int j = c; j < 5; j++) A[i][j] -= f * A[c][j];
        }
    }
    real_t x[4];
    for (int i = 3; i >= 0; i--) {
        real_t s = A[i][4];
        for (int j = i + 1; j < 4; j++) s -= A[i][j] * x[j];
        x[i] = s / A[i][i];
    }
    torque_B[0] = x[0]; torque_B[1] = x[1]; torque_B[2] = x[2];   /* D^-1 maps [tau_x, tau_y, tau_z, T] */
    *thrust = x[3];
    return 0;
}

uint32_t cf_ticks(real_t period_s, uint32_t rate_hz)
{
    real_t n = period_s * (real_t)rate_hz;
    real_t r = CF_FLOOR(n + (real_t)0.5);
    if (!(r >= 1) || CF_FABS(n - r) > (real_t)1e-6 * r) return 0;
    return (uint32_t)r;
}
