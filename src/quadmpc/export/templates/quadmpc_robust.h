/*
 * quadmpc_robust.h -- robust's whole step for the vehicle "@VEHICLE@", exported by quadmpc
 * (quadmpc @QUADMPC_VERSION@). Do not edit: regenerate.
 *
 * Once: qm_init() then qm_robust_plan_init(). Per flight: qm_robust_reset() and
 * qm_robust_plan_reset(). At each plan tick qm_robust_plan, at each attitude step
 * qm_robust_update (quadmpc_robust_update.h). Units and frames as quadmpc_proposed.h; double
 * precision; static memory only.
 */
#ifndef QUADMPC_ROBUST_H
#define QUADMPC_ROBUST_H

#ifdef __cplusplus
extern "C" {
#endif

#include "quadmpc_robust_update.h"
#include "quadmpc_robust_plan.h"

/* DAQP's setup of the tracking, shaping and catch-up MPCs' axis QPs; QM_OK or QM_ERR_SETUP. */
int qm_robust_plan_init(void);

/* Forget the reference window, the shaper's trajectory and the MPCs' memory. */
void qm_robust_plan_reset(void);

/* RobustController.plan at t (s): the raw measurement (used only before the filters' first
 * update) and the reference's position ... snap (m ... m/s^4, world frame) at t + k Ts,
 * k = 0 ... QM_N (only its last column is read when t is one Ts after the previous plan).
 * QM_OK, QM_ERR_SETUP, QM_ERR_INPUT, or the guard's stop code with *fault_since. */
int qm_robust_plan(real_t t, const qm_rf_meas_t *raw, const real_t D[5][QM_N + 1][3], real_t *fault_since);

#ifdef __cplusplus
}
#endif

#endif /* QUADMPC_ROBUST_H */
