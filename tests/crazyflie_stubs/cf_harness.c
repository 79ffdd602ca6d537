/* Host harness of examples/crazyflie for tests/test_crazyflie_app.py: fills the firmware's structs
 * by field name from flat arrays (ctypes-friendly) and returns the app's results as doubles. */
#include <string.h>
#include "cf_convert.h"
#include "controller.h"

/* s: position[3] m, velocity[3] m/s, acc[3] g, quaternion x, y, z, w, attitude roll, pitch, yaw
 * deg (legacy), gyro[3] deg/s: 19 floats */
static void fill(const float *s, state_t *st, sensorData_t *se)
{
    memset(st, 0, sizeof(*st));
    memset(se, 0, sizeof(*se));
    st->position.x = s[0]; st->position.y = s[1]; st->position.z = s[2];
    st->velocity.x = s[3]; st->velocity.y = s[4]; st->velocity.z = s[5];
    st->acc.x = s[6]; st->acc.y = s[7]; st->acc.z = s[8];
    st->attitudeQuaternion.x = s[9]; st->attitudeQuaternion.y = s[10];
    st->attitudeQuaternion.z = s[11]; st->attitudeQuaternion.w = s[12];
    st->attitude.roll = s[13]; st->attitude.pitch = s[14]; st->attitude.yaw = s[15];
    se->gyro.x = s[16]; se->gyro.y = s[17]; se->gyro.z = s[18];
}

/* sp: position[3], velocity[3], acceleration[3], attitude.yaw deg, attitudeRate.yaw deg/s,
 * quaternion x, y, z, w: 15 floats; modes: x, y, z, yaw, quat */
static void fill_sp(const float *v, const int *modes, setpoint_t *sp)
{
    memset(sp, 0, sizeof(*sp));
    sp->position.x = v[0]; sp->position.y = v[1]; sp->position.z = v[2];
    sp->velocity.x = v[3]; sp->velocity.y = v[4]; sp->velocity.z = v[5];
    sp->acceleration.x = v[6]; sp->acceleration.y = v[7]; sp->acceleration.z = v[8];
    sp->attitude.yaw = v[9]; sp->attitudeRate.yaw = v[10];
    sp->attitudeQuaternion.x = v[11]; sp->attitudeQuaternion.y = v[12];
    sp->attitudeQuaternion.z = v[13]; sp->attitudeQuaternion.w = v[14];
    sp->mode.x = (stab_mode_t)modes[0]; sp->mode.y = (stab_mode_t)modes[1]; sp->mode.z = (stab_mode_t)modes[2];
    sp->mode.yaw = (stab_mode_t)modes[3]; sp->mode.quat = (stab_mode_t)modes[4];
}

int h_qm_n(void) { return QM_N; }
double h_plan_period(void) { return QM_PLAN_PERIOD; }
double h_dt(void) { return QM_DT; }
int h_real_size(void) { return (int)sizeof(real_t); }

/* out: p[3], v[3], a[3], R_WB[9], w_B[3] */
void h_measurement(const float *s, double *out)
{
    state_t st; sensorData_t se; qm_measurement_t m;
    fill(s, &st, &se);
    cf_measurement(&st, &se, &m);
    for (int i = 0; i < 3; i++) { out[i] = m.p_W[i]; out[3 + i] = m.v_W[i]; out[6 + i] = m.a_W[i]; out[18 + i] = m.w_B[i]; }
    for (int i = 0; i < 9; i++) out[9 + i] = m.R_WB[i];
}

void h_rot_from_legacy_euler(const float *s, double *R)
{
    state_t st; sensorData_t se; real_t r[9];
    fill(s, &st, &se);
    cf_rot_from_legacy_euler(&st.attitude, r);
    for (int i = 0; i < 9; i++) R[i] = r[i];
}

void h_yaw_reference(const float *v, const int *modes, double dt, double *hold, double *out)
{
    setpoint_t sp; qm_yaw_t y; real_t h = (real_t)*hold;
    fill_sp(v, modes, &sp);
    cf_yaw_reference(&sp, (real_t)dt, &h, &y);
    *hold = h; out[0] = y.yaw; out[1] = y.yaw_rate; out[2] = y.yaw_acc;
}

void h_reference_positions(const float *v, const int *modes, const float *s, double horizon, double *out)
{
    setpoint_t sp; state_t st; sensorData_t se; qm_measurement_t m;
    static real_t ref[QM_N][3];
    fill_sp(v, modes, &sp);
    fill(s, &st, &se);
    cf_measurement(&st, &se, &m);
    cf_reference_positions(&sp, &m, (real_t)horizon, ref);
    for (int k = 0; k < QM_N; k++) for (int i = 0; i < 3; i++) out[3 * k + i] = ref[k][i];
}

int h_wrench_from_rpm(const double *rpm, double *out)
{
    real_t w[4] = {(real_t)rpm[0], (real_t)rpm[1], (real_t)rpm[2], (real_t)rpm[3]}, T, tau[3];
    int rc = cf_wrench_from_rpm(w, &T, tau);
    out[0] = T; out[1] = tau[0]; out[2] = tau[1]; out[3] = tau[2];
    return rc;
}

unsigned h_ticks(double period, unsigned rate) { return cf_ticks((real_t)period, rate); }

int h_init(void) { controllerOutOfTreeInit(); return controllerOutOfTreeTest(); }

/* One firmware tick: out = thrustSi, torqueX, torqueY, torqueZ; returns controlMode. */
int h_step(const float *s, const float *v, const int *modes, unsigned tick, double *out)
{
    state_t st; sensorData_t se; setpoint_t sp; control_t c;
    fill(s, &st, &se);
    fill_sp(v, modes, &sp);
    memset(&c, 0x7f, sizeof(c));
    controllerOutOfTree(&c, &sp, &se, &st, (stabilizerStep_t)tick);
    out[0] = c.thrustSi; out[1] = c.torqueX; out[2] = c.torqueY; out[3] = c.torqueZ;
    return (int)c.controlMode;
}
