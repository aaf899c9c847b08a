/*
 * rlc_angle.c: the shaft-angle tracker (what ROTORLOC_ROTOR_PHASE reports).
 *
 * ENCODER: a count latched by the ESC/encoder together with its timestamp (an index or
 * hall pulse is the case counts_per_rev = 1 per pulse train); the angle is absolute
 * (the zero is a mechanical mark) and its error does not grow.
 * ERPM: bidirectional DShot gives electrical rpm only; the mechanical angle is the
 * trapezoid integral of rpm / pole pairs, whose constant is unknown and whose error
 * grows like a random walk with every rpm quantisation and latency error.
 */
#include <math.h>

#include "rlc_core.h"
#include "rlc_internal.h"

void rlc_angle_init(rlc_angle_t *a, rlc_angle_source_t source, uint32_t counts_per_rev) {
    a->source = (uint8_t)source;
    a->have = 0;
    a->counts_per_rev = counts_per_rev ? counts_per_rev : 1;
    a->last_count = 0;
    a->t_us = 0;
    a->angle_rad = 0.0f;
    a->rate_rad_s = 0.0f;
}

void rlc_angle_latch_count(rlc_angle_t *a, uint64_t t_us, uint32_t count) {
    float per_count = (float)(RLC_TWO_PI / a->counts_per_rev);
    if (a->have && t_us > a->t_us) {
        int32_t moved = (int32_t)(count - a->last_count); /* the counter wraps at 2^32 */
        a->rate_rad_s = (float)(moved * (double)per_count / ((t_us - a->t_us) * 1e-6));
    }
    a->angle_rad = (float)(count % a->counts_per_rev) * per_count;
    a->last_count = count;
    a->t_us = t_us;
    if (a->have < 2) a->have++;
}

void rlc_angle_latch_erpm(rlc_angle_t *a, uint64_t t_us, float erpm, uint8_t pole_pairs) {
    float rate = (float)(erpm / (pole_pairs ? pole_pairs : 1) / RPM_PER_RAD_S);
    if (a->have && t_us > a->t_us)
        a->angle_rad = rlc_wrap_2pi(a->angle_rad + 0.5f * (a->rate_rad_s + rate) * (float)((t_us - a->t_us) * 1e-6));
    a->rate_rad_s = rate;
    a->t_us = t_us;
    if (a->have < 2) a->have++;
}

float rlc_angle_at(const rlc_angle_t *a, uint64_t t_us, uint32_t max_age_us, uint8_t *valid) {
    double age = t_us >= a->t_us ? (double)(t_us - a->t_us) : -(double)(a->t_us - t_us);
    if (valid) *valid = (uint8_t)(a->have > 0 && fabs(age) <= max_age_us);
    return rlc_wrap_2pi(a->angle_rad + a->rate_rad_s * (float)(age * 1e-6));
}
