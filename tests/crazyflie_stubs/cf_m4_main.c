/* Cortex-M4F image of examples/crazyflie for tests/test_crazyflie_app.py: the app's objects as its
 * Kbuild lists them, linked with the export and run on qemu (semihosting). It initialises the
 * out-of-tree controller as the firmware does, steps it at rest at a hover setpoint through one
 * plan period of ticks and prints what the test checks: the self-test, the control mode, the
 * output's thrust and largest torque (hex bits of the floats) and the error count. */
#include <stdio.h>
#include <string.h>
#include "task.h"

int h_init(void);
int h_step(const float *s, const float *v, const int *modes, unsigned tick, double *out);
unsigned cf_qm_errors(void);

static unsigned long bits(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof(b));
    return (unsigned long)b;
}

void vTaskDelay(const TickType_t xTicksToDelay) { (void)xTicksToDelay; }   /* appMain is not run */

int main(void)
{
    /* the state: at (0, 0, 1) m, at rest, level (quaternion x, y, z, w = 0, 0, 0, 1) */
    static const float s[19] = {0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0};
    static const float sp[15] = {0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1};
    static const int modes[5] = {1, 1, 1, 1, 0};   /* modeAbs for x, y, z, yaw; no quaternion */
    double out[4];
    float thrust, torque = 0;
    int ok = h_init(), mode = -1, tick, i;
    for (tick = 1000; tick < 1100; tick++) mode = h_step(s, sp, modes, (unsigned)tick, out);
    thrust = (float)out[0];
    for (i = 1; i < 4; i++) {
        float a = (float)(out[i] < 0 ? -out[i] : out[i]);
        if (a > torque) torque = a;
    }
    /* newlib-nano's printf has no floating-point conversions: the floats' bits in hex */
    printf("init=%d mode=%d thrust=%08lx torque=%08lx errors=%lu\n", ok, mode, bits(thrust), bits(torque),
           (unsigned long)cf_qm_errors());
    return 0;
}
