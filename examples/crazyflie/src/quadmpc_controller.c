/*
 * quadmpc_controller.c -- quadmpc's "proposed" controller (Xu et al., Drones 2023, 7, 557) as the
 * Crazyflie firmware's out-of-tree controller (stabilizer.controller = 6, ControllerTypeOot).
 *
 * The firmware calls controllerOutOfTree every tick of its 1 kHz loop. This file runs the
 * export's qm_update every QM_DT seconds and qm_plan every QM_PLAN_PERIOD seconds (both whole
 * numbers of ticks, checked by controllerOutOfTreeTest) and holds its output in between.
 * Units and frames: cf_convert.h. Output: controlModeForceTorque, thrustSi (N) and torque (N m,
 * body frame), the wrench of the export's commanded motor speeds (cf_wrench_from_rpm: motor
 * limits, allocation and motor lead included) or, with -DCF_QM_WRENCH_FROM_RPM=0, the
 * attitude law's desired thrust and torque before allocation.
 *
 * The controller is active while the setpoint commands z (mode.z != modeDisable): the first
 * active tick resets the export and starts its clock at 0; a setpoint without z (the
 * commander's stop, the supervisor's null setpoint) or an error of the export gives zero thrust
 * and torque and ends the activation.
 */
#include <string.h>
#include "controller.h"
#include "cf_convert.h"

#ifndef CF_QM_WRENCH_FROM_RPM
#define CF_QM_WRENCH_FROM_RPM 1
#endif

/* How long the reference extrapolates the setpoint's acceleration (s), cf_reference_positions. */
#ifndef CF_QM_ACCEL_HORIZON
#define CF_QM_ACCEL_HORIZON 0.5
#endif

static struct {
    int ready;                 /* qm_init succeeded */
    uint32_t ticks_update, ticks_plan;
    int active;
    stabilizerStep_t tick0;    /* the tick of t = 0 */
    real_t yaw_hold;
    control_t out;             /* held between updates */
    int last_error;            /* the export's last error code (QM_OK if none) */
    uint32_t errors;           /* errors since init */
    real_t rpm[4];             /* the export's last commanded motor speeds, RPM */
} cf_qm;

static void cf_qm_zero(control_t *c)
{
    memset(c, 0, sizeof(*c));
    c->controlMode = controlModeForceTorque;
}

void controllerOutOfTreeInit(void)
{
    memset(&cf_qm, 0, sizeof(cf_qm));
    cf_qm.ready = qm_init() == QM_OK;
    cf_qm.ticks_update = cf_ticks(QM_DT, RATE_MAIN_LOOP);
    cf_qm.ticks_plan = cf_ticks(QM_PLAN_PERIOD, RATE_MAIN_LOOP);
    cf_qm_zero(&cf_qm.out);
}

bool controllerOutOfTreeTest(void)
{
    return cf_qm.ready && cf_qm.ticks_update > 0 && cf_qm.ticks_plan > 0
        && cf_qm.ticks_plan % cf_qm.ticks_update == 0;
}

static void cf_qm_fail(control_t *control, int code)
{
    cf_qm.last_error = code;
    cf_qm.errors++;
    cf_qm.active = 0;
    cf_qm_zero(&cf_qm.out);
    *control = cf_qm.out;
}

void controllerOutOfTree(control_t *control, const setpoint_t *setpoint, const sensorData_t *sensors,
                         const state_t *state, const stabilizerStep_t stabilizerStep)
{
    if (!controllerOutOfTreeTest() || setpoint->mode.z == modeDisable) {
        cf_qm.active = 0;
        cf_qm_zero(&cf_qm.out);
        *control = cf_qm.out;
        return;
    }
    qm_measurement_t meas;
    if (!cf_qm.active) {
        qm_reset();
        cf_qm.active = 1;
        cf_qm.tick0 = stabilizerStep;
        cf_rot_from_quat(&state->attitudeQuaternion, meas.R_WB);
        cf_qm.yaw_hold = cf_yaw_of_rot(meas.R_WB);
    }
    uint32_t k = stabilizerStep - cf_qm.tick0;
    if (k % cf_qm.ticks_update != 0) {
        *control = cf_qm.out;
        return;
    }
    cf_measurement(state, sensors, &meas);
    real_t t = (real_t)k / (real_t)RATE_MAIN_LOOP;
    if (k % cf_qm.ticks_plan == 0) {
        static real_t ref[QM_N][3];
        cf_reference_positions(setpoint, &meas, (real_t)CF_QM_ACCEL_HORIZON, ref);
        int rc = qm_plan(t, &meas, (const real_t (*)[3])ref);
        if (rc != QM_OK) { cf_qm_fail(control, rc); return; }
    }
    qm_yaw_t yaw;
    cf_yaw_reference(setpoint, QM_DT, &cf_qm.yaw_hold, &yaw);
    qm_command_t cmd;
    int rc = qm_update(t, &meas, &yaw, &cmd);
    if (rc != QM_OK) { cf_qm_fail(control, rc); return; }
    real_t thrust, torque[3];
#if CF_QM_WRENCH_FROM_RPM
    if (cf_wrench_from_rpm(cmd.rpm, &thrust, torque) != 0) { cf_qm_fail(control, QM_ERR_NONFINITE); return; }
#else
    thrust = cmd.thrust;
    torque[0] = cmd.torque_B[0]; torque[1] = cmd.torque_B[1]; torque[2] = cmd.torque_B[2];
#endif
    cf_qm.last_error = QM_OK;
    for (int i = 0; i < 4; i++) cf_qm.rpm[i] = cmd.rpm[i];
    cf_qm.out.controlMode = controlModeForceTorque;
    cf_qm.out.thrustSi = (float)thrust;
    cf_qm.out.torqueX = (float)torque[0];
    cf_qm.out.torqueY = (float)torque[1];
    cf_qm.out.torqueZ = (float)torque[2];
    *control = cf_qm.out;
}

#ifdef CF_QM_HOST_TEST
/* For the host test: the export's last error, the error count and the last motor speeds. */
int cf_qm_last_error(void) { return cf_qm.last_error; }
uint32_t cf_qm_errors(void) { return cf_qm.errors; }
void cf_qm_last_rpm(double rpm[4]) { for (int i = 0; i < 4; i++) rpm[i] = cf_qm.rpm[i]; }
#endif
