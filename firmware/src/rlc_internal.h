/* Shared between the core's translation units; not part of the API. */
#ifndef RLC_INTERNAL_H
#define RLC_INTERNAL_H
#include "rlc_core.h"

#define RLC_PI 3.14159265358979323846
#define RLC_TWO_PI 6.28318530717958647692
#define RPM_PER_RAD_S (60.0 / RLC_TWO_PI)
/* Ramps and brakes use this fraction of the acceleration limit, so that float32 rounding
 * of the commanded speed never makes one control-loop step exceed the limit. */
#define RLC_ACCEL_MARGIN 0.999
/* Relative tolerance of the plan check: 8 float32 ulps (2^-24 each). */
#define RLC_LIMIT_SLACK (8.0 / 16777216.0)

float rlc_wrap_pi(float a);
float rlc_wrap_2pi(float a);
void rlc_ack_init(rlc_ack_t *ack, uint16_t plan_id, rlc_stage_t stage, uint8_t sys, uint8_t comp);
void rlc_reject(rlc_ack_t *ack, rlc_reason_t reason, uint8_t rotor, double value, double limit, const char *text);
/* Brake every rotor's deviation to 0 at the acceleration limit; the plan is over. */
void rlc_brake(rlc_core_t *core, uint64_t now_us, rlc_state_t reported);
void rlc_post_event(rlc_core_t *core, uint16_t plan_id, rlc_stage_t stage, rlc_reason_t reason,
                    double value, double limit, const char *text);
/* Shortest ramp (s) from (psi, v0) by delta to rate v1 for every rotor; 0 if none fits. */
double rlc_min_ramp_s(const rlc_core_t *core, const float *delta, const float *v0, const float *v1);
/* Ramp coefficients a2, a3 from psi0, v0 to psi_plan0 (unwrapped target) over span s. */
void rlc_hermite(rlc_core_t *core, float span);
#endif
