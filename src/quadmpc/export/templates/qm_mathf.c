/*
 * qm_mathf.c -- sinf, cosf, acosf and tanhf in IEEE single arithmetic only (+, -, *, /, sqrtf,
 * floorf: correctly rounded or exact on every IEEE machine), so that every build of the
 * float32 export computes the same bits: libm's versions of these four differ between glibc
 * and newlib in the last bit. The polynomials are Cephes' single-precision ones (S. L.
 * Moshier, Cephes Math Library: sinf.c, asinf.c, tanhf.c, expf.c), with its argument
 * reductions; errors within 2 ulp on the ranges quadmpc uses (tests/test_export_c.py
 * measures them against double precision). Written by quadmpc.export; do not edit.
 */
#include <math.h>
#include "qm_mathf.h"

/* pi/2 in three parts (Cody and Waite): k * QM_PIO2_1 is exact for |k| < 2^12 */
#define QM_PIO2_1 1.5703125f
#define QM_PIO2_2 4.83751296997e-4f
#define QM_PIO2_3 7.54978995489e-8f
#define QM_2OPI 0.636619772368f

static float sin_poly(float r)      /* sin(r), |r| <= pi/4 */
{
    float z = r * r;
    return ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f) * z * r + r;
}

static float cos_poly(float r)      /* cos(r), |r| <= pi/4 */
{
    float z = r * r;
    return ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f) * z * z
           - 0.5f * z + 1.0f;
}

/* x = k pi/2 + r, |r| <= pi/4 (about), k mod 4 in *q */
static float reduce(float x, int *q)
{
    float k = floorf(x * QM_2OPI + 0.5f);
    *q = (int)(k - 4.0f * floorf(k * 0.25f));
    return ((x - k * QM_PIO2_1) - k * QM_PIO2_2) - k * QM_PIO2_3;
}

float qm_sinf(float x)
{
    int q;
    float r = reduce(x, &q);
    switch (q) {
    case 0: return sin_poly(r);
    case 1: return cos_poly(r);
    case 2: return -sin_poly(r);
    default: return -cos_poly(r);
    }
}

float qm_cosf(float x)
{
    int q;
    float r = reduce(x, &q);
    switch (q) {
    case 0: return cos_poly(r);
    case 1: return -sin_poly(r);
    case 2: return -cos_poly(r);
    default: return sin_poly(r);
    }
}

static float asin_poly(float y)     /* asin(y), |y| <= 0.5 */
{
    float z = y * y;
    return ((((4.2163199048e-2f * z + 2.4181311049e-2f) * z + 4.5470025998e-2f) * z + 7.4953002686e-2f) * z
            + 1.6666752422e-1f) * z * y + y;
}

float qm_acosf(float x)             /* x in [-1, 1] (the caller clips) */
{
    if (x > 0.5f) return 2.0f * asin_poly(sqrtf(0.5f * (1.0f - x)));
    if (x < -0.5f) return 2.0f * (QM_PIO2_1 + (QM_PIO2_2 + QM_PIO2_3)) - 2.0f * asin_poly(sqrtf(0.5f * (1.0f + x)));
    return (QM_PIO2_1 + (QM_PIO2_2 + QM_PIO2_3)) - asin_poly(x);
}

static float exp_pos(float x)       /* e^x for 0 <= x <= 88 */
{
    float k = floorf(x * 1.44269504089f + 0.5f), r, p, s = 1.0f;
    int n;
    r = (x - k * 0.693359375f) + k * 2.12194440e-4f;
    p = ((((1.9875691500e-4f * r + 1.3981999507e-3f) * r + 8.3334519073e-3f) * r + 4.1665795894e-2f) * r
         + 1.6666665459e-1f) * r + 5.0000001201e-1f;
    p = p * r * r + r + 1.0f;
    for (n = (int)k; n > 0; n--) s *= 2.0f;   /* 2^k, exact */
    return p * s;
}

float qm_tanhf(float x)
{
    float a = x < 0 ? -x : x, t;
    if (a >= 9.0f) return x < 0 ? -1.0f : 1.0f;   /* 1 - tanh(9) is below half an ulp of 1 */
    if (a < 0.625f) {
        float z = x * x;
        return ((((-5.70498872745e-3f * z + 2.06390887954e-2f) * z - 5.37397155531e-2f) * z + 1.33314422036e-1f) * z
                - 3.33332819422e-1f) * z * x + x;
    }
    t = 1.0f - 2.0f / (exp_pos(2.0f * a) + 1.0f);
    return x < 0 ? -t : t;
}
