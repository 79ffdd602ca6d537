/*
 * qm_robust_mathf.c -- atan2f and hypotf in IEEE single arithmetic only (+, -, *, /, sqrtf:
 * correctly rounded on every IEEE machine), so that every build of robust's float32 C computes
 * the same bits (glibc's and newlib's atan2f and hypotf differ in the last bit). The arc
 * tangent is Cephes' single-precision one (S. L. Moshier, Cephes Math Library: atanf.c, its
 * reduction by tan(3 pi/8) and tan(pi/8)); hypot is sqrtf(x^2 + y^2), exact to one rounding of
 * each operation (no overflow guard: the law takes it of unit-vector components). Errors
 * within 3 ulp (tests/test_export_c_robust.py measures them). Written by quadmpc.export; do not edit.
 */
#include <math.h>
#include "qm_robust_mathf.h"

#define QM_T3PO8 2.414213562373095f   /* tan(3 pi/8) */
#define QM_TPO8 0.4142135623730950f   /* tan(pi/8) */
#define QM_PIO2F 1.5707963267948966f
#define QM_PIO4F 0.7853981633974483f
#define QM_PIF 3.141592653589793f

static float atanf_cephes(float xx)
{
    float x = xx < 0 ? -xx : xx, y, z;
    if (x > QM_T3PO8) {
        y = QM_PIO2F;
        x = -1.0f / x;
    } else if (x > QM_TPO8) {
        y = QM_PIO4F;
        x = (x - 1.0f) / (x + 1.0f);
    } else {
        y = 0.0f;
    }
    z = x * x;
    y += (((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z - 3.33329491539e-1f) * z * x + x;
    return xx < 0 ? -y : y;
}

float qm_atan2f(float y, float x)
{
    float z;
    if (x != x || y != y) return x + y;
    if (x == 0.0f) {
        if (y > 0.0f) return QM_PIO2F;
        if (y < 0.0f) return -QM_PIO2F;
        return (1.0f / x < 0.0f) ? (1.0f / y < 0.0f ? -QM_PIF : QM_PIF) : y;   /* the signed zeros */
    }
    if (y == 0.0f) {
        if (x > 0.0f) return y;
        return 1.0f / y < 0.0f ? -QM_PIF : QM_PIF;
    }
    z = atanf_cephes(y / x);
    if (x < 0.0f) z = y < 0.0f ? z - QM_PIF : z + QM_PIF;
    return z;
}

float qm_hypotf(float x, float y) { return sqrtf(x * x + y * y); }
