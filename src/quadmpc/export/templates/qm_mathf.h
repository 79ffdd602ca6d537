/* qm_mathf.h -- the float32 build's sine, cosine, arc cosine and hyperbolic tangent
 * (qm_mathf.c), so that a host and a microcontroller, whose libm round these differently,
 * compute the same bits. Written by quadmpc.export; do not edit. */
#ifndef QM_MATHF_H
#define QM_MATHF_H
float qm_sinf(float x);
float qm_cosf(float x);
float qm_acosf(float x);
float qm_tanhf(float x);
#endif
