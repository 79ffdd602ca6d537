/* qm_robust_mathf.h -- the float32 build's atan2 and hypot for robust's per-step C
 * (qm_robust_mathf.c), so that a host and a microcontroller, whose libm round these
 * differently, compute the same bits. Written by quadmpc.export; do not edit. */
#ifndef QM_ROBUST_MATHF_H
#define QM_ROBUST_MATHF_H
float qm_atan2f(float y, float x);
float qm_hypotf(float x, float y);
#endif
