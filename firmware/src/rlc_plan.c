/*
 * rlc_plan.c: plan upload, activation, stop, the watchdog, and the command generator
 * (the per-motor speed deviation at a control-loop instant). See rlc_core.h.
 *
 * Command modes, each continuous in the phase psi and in the speed deviation dw:
 *  HOLD : dw = 0, psi held.
 *  RAMP : from (psi0, v0) at activation to (psi0 + Delta, v1) at the start time, the cubic
 *         Hermite psi = psi0 + v0 s + a2 s^2 + a3 s^3; Delta = the plan's offset c_r taken
 *         the short way round from psi0, v1 = (Omega_c - Omega) + sum_k beta_k. psi_ddot is
 *         linear in s, so its largest magnitude is at an end; the ramp is at least as long
 *         as needed to keep both ends <= RLC_ACC_MAX and the ramp's speed inside the motor
 *         range (rlc_min_ramp_s). No speed step at the start: the hover correction
 *         (Omega_c - Omega) is part of v1, not a switch of the base rate.
 *  PLAN : dw = (Omega_c - Omega) + sum_k beta_k cos(2 pi k u/T), u = time since the cycle's
 *         start; psi integrates it.
 *  BRAKE: dw decays to 0 at the acceleration limit, psi continuous; then HOLD.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rlc_core.h"
#include "rlc_internal.h"

static double accel_limit(const rlc_core_t *core) {
    double slew = core->params[RLC_P_SLEW_MAX] / RPM_PER_RAD_S;
    double a = core->params[RLC_P_ACC_MAX];
    return (a < slew ? a : slew) * RLC_ACCEL_MARGIN;
}

/* ---- upload ------------------------------------------------------------------------- */

void rlc_on_chunk(rlc_core_t *core, const rlc_chunk_t *c, uint8_t sys, uint8_t comp, rlc_ack_t *ack) {
    char text[128]; /* truncated to the ACK's 50 characters */
    rlc_ack_init(ack, c->plan_id, RLC_STAGE_UPLOAD, sys, comp);
    uint8_t rotor = c->rotor_index < RLC_NO_ROTOR ? c->rotor_index : RLC_NO_ROTOR;
    if (c->plan_id == 0) {
        rlc_reject(ack, RLC_REASON_MALFORMED, rotor, NAN, NAN, "plan_id 0 is reserved");
        return;
    }
    if (c->n_rotors < 1 || c->n_rotors > RLC_MAX_ROTORS || c->rotor_index >= c->n_rotors) {
        snprintf(text, sizeof text, "rotor_index %u not in 0..n_rotors-1 (%u)", c->rotor_index, c->n_rotors);
        rlc_reject(ack, RLC_REASON_MALFORMED, rotor, NAN, NAN, text);
        return;
    }
    if (c->n_harmonics < 1 || c->n_harmonics > RLC_MAX_HARMONICS) {
        snprintf(text, sizeof text, "n_harmonics %u not in 1..%d", c->n_harmonics, RLC_MAX_HARMONICS);
        rlc_reject(ack, RLC_REASON_MALFORMED, rotor, NAN, NAN, text);
        return;
    }
    int finite = isfinite(c->offset_rad) && isfinite(c->period_s);
    int unused = 0;
    for (int k = 0; k < RLC_MAX_HARMONICS; k++) {
        finite = finite && isfinite(c->beta[k]);
        unused = unused || (k >= c->n_harmonics && c->beta[k] != 0.0f);
    }
    if (!finite) {
        snprintf(text, sizeof text, "rotor %u: NaN or inf coefficient", c->rotor_index);
        rlc_reject(ack, RLC_REASON_NOT_FINITE, rotor, NAN, NAN, text);
        return;
    }
    if (unused) {
        snprintf(text, sizeof text, "rotor %u: beta beyond n_harmonics is not zero", c->rotor_index);
        rlc_reject(ack, RLC_REASON_MALFORMED, rotor, NAN, NAN, text);
        return;
    }
    if (c->n_rotors != core->n_rotors) {
        snprintf(text, sizeof text, "plan has %u rotors, airframe has %u", c->n_rotors, core->n_rotors);
        rlc_reject(ack, RLC_REASON_ROTOR_COUNT, c->rotor_index, c->n_rotors, core->n_rotors, text);
        return;
    }
    rlc_stored_plan_t *slot = 0, *oldest = &core->stored[0];
    for (int i = 0; i < RLC_MAX_STORED; i++) {
        rlc_stored_plan_t *s = &core->stored[i];
        if (s->plan_id == c->plan_id) slot = s;
        if (s->plan_id == 0 && (oldest->plan_id != 0)) oldest = s;
        else if (oldest->plan_id != 0 && s->plan_id != 0 && s->age < oldest->age) oldest = s;
    }
    if (!slot || slot->n_rotors != c->n_rotors || slot->n_harmonics != c->n_harmonics || slot->period_s != c->period_s) {
        if (!slot) slot = oldest; /* a free slot, else evict the oldest upload */
        memset(slot, 0, sizeof(*slot));
        slot->plan_id = c->plan_id;
        slot->n_rotors = c->n_rotors;
        slot->n_harmonics = c->n_harmonics;
        slot->period_s = c->period_s;
        slot->age = ++core->upload_counter;
    }
    memcpy(slot->beta[c->rotor_index], c->beta, sizeof(c->beta));
    slot->offset_rad[c->rotor_index] = c->offset_rad;
    slot->have |= (uint8_t)(1u << c->rotor_index);
    ack->rotor_index = c->rotor_index;
    ack->result = slot->have == (uint8_t)((1u << c->n_rotors) - 1u) ? RLC_RESULT_ACCEPTED : RLC_RESULT_IN_PROGRESS;
}

/* ---- the command generator ------------------------------------------------------------ */

/* Smallest x > 0 with |a x^2 + b x| = lim (the first time |q| reaches lim), or INFINITY. */
static double first_crossing(double a, double b, double lim) {
    double best = INFINITY;
    for (int sign = -1; sign <= 1; sign += 2) {
        double cst = -sign * lim; /* a x^2 + b x + cst = 0 */
        if (a == 0.0) {
            if (b != 0.0 && -cst / b > 0) best = fmin(best, -cst / b);
            continue;
        }
        double disc = b * b - 4 * a * cst;
        if (disc < 0) continue;
        double sq = sqrt(disc);
        double x1 = (-b - sq) / (2 * a), x2 = (-b + sq) / (2 * a);
        if (x1 > 0) best = fmin(best, x1);
        if (x2 > 0) best = fmin(best, x2);
    }
    return best;
}

/* max over u in [0,1] of |v0 (1 - 4u + 3u^2) + v1 (3u^2 - 2u)|: the Hermite rate without Delta. */
static double tangent_peak(double v0, double v1) {
    double qa = 3 * (v0 + v1), qb = -(4 * v0 + 2 * v1);
    double peak = fmax(fabs(v0), fabs(v1));
    if (qa != 0.0) {
        double u = -qb / (2 * qa);
        if (u > 0 && u < 1) peak = fmax(peak, fabs(qa * u * u + qb * u + v0));
    }
    return peak;
}

/* Shortest ramp (s) for every rotor; 0 if none keeps the speed inside the motor range. */
double rlc_min_ramp_s(const rlc_core_t *core, const float *delta, const float *v0, const float *v1) {
    const float *P = core->params;
    double alpha = accel_limit(core);
    double omega = P[RLC_P_HOVER_W];
    double high = fmin(P[RLC_P_RPM_MAX] / RPM_PER_RAD_S, P[RLC_P_W_MAX]);
    double headroom = fmin(high - omega, omega - P[RLC_P_RPM_MIN] / RPM_PER_RAD_S);
    double x = INFINITY; /* 1 / span */
    for (int r = 0; r < core->n_rotors; r++) {
        double d = delta[r], a0 = v0[r], a1 = v1[r];
        x = fmin(x, first_crossing(6 * d, -(4 * a0 + 2 * a1), alpha)); /* psi_ddot at s = 0 */
        x = fmin(x, first_crossing(-6 * d, 2 * a0 + 4 * a1, alpha));   /* psi_ddot at s = span */
        /* |rate| <= tangent_peak + 1.5 |Delta| x (the Delta term 6 u (1-u) Delta x peaks at 1.5) */
        double room = headroom - tangent_peak(a0, a1);
        if (room <= 0) return 0.0;
        if (d != 0.0) x = fmin(x, room / (1.5 * fabs(d)));
    }
    double span = 1.0 / x;
    double dt = core->control_dt_us * 1e-6;
    return span > dt ? span : dt;
}

void rlc_hermite(rlc_core_t *core, float span) {
    for (int r = 0; r < core->n_rotors; r++) {
        /* psi_plan0 holds the target psi0 + Delta before the plan starts */
        float delta = core->psi_plan0[r] - core->psi0[r];
        float v1 = core->dw_hover[r];
        for (int k = 0; k < core->n_harmonics; k++) v1 += core->beta[r][k];
        core->a2[r] = (3 * delta / span - 2 * core->v0[r] - v1) / span;
        core->a3[r] = (core->v0[r] + v1 - 2 * delta / span) / (span * span);
    }
}

static void eval_plan(rlc_core_t *core, uint64_t now_us, float *dw, float *psi) {
    uint64_t tau_ns = (now_us - core->t_start_us) * 1000u;
    if (tau_ns - core->cycle_start_ns >= core->period_ns) {
        /* whole cycles passed: each adds (Omega_c - Omega) T to psi (the hover correction) */
        uint64_t n = (tau_ns - core->cycle_start_ns) / core->period_ns;
        for (int r = 0; r < core->n_rotors; r++) {
            double drift = fmod((double)n * core->dw_hover[r] * (double)core->period_s, RLC_TWO_PI);
            core->psi_plan0[r] = rlc_wrap_pi((float)(core->psi_plan0[r] + drift));
        }
        core->cycle_start_ns += n * core->period_ns;
    }
    float u = (float)((tau_ns - core->cycle_start_ns) * 1e-9);
    float T = core->period_s;
    float theta = (float)RLC_TWO_PI * u / T;
    float c1 = cosf(theta), s1 = sinf(theta);
    float ck = 1.0f, sk = 0.0f;
    float cosk[RLC_MAX_HARMONICS], sink[RLC_MAX_HARMONICS];
    for (int k = 0; k < core->n_harmonics; k++) { /* angle addition: one sincos for all k */
        float c = ck * c1 - sk * s1, s = sk * c1 + ck * s1;
        cosk[k] = c;
        sink[k] = s;
        ck = c;
        sk = s;
    }
    for (int r = 0; r < core->n_rotors; r++) {
        float rate = core->dw_hover[r], phase = core->dw_hover[r] * u;
        for (int k = 0; k < core->n_harmonics; k++) {
            rate += core->beta[r][k] * cosk[k];
            phase += core->beta[r][k] * (T / ((float)RLC_TWO_PI * (k + 1))) * sink[k];
        }
        dw[r] = rate;
        psi[r] = rlc_wrap_pi(core->psi_plan0[r] + phase);
    }
}

void rlc_step(rlc_core_t *core, uint64_t now_us, float *dw, float *psi) {
    if (now_us < core->t_last_us) now_us = core->t_last_us; /* time never goes back */
    core->t_last_us = now_us;
    if (core->mode == RLC_MODE_RAMP && now_us >= core->t_start_us) {
        core->mode = RLC_MODE_PLAN;
        core->cycle_start_ns = 0;
        for (int r = 0; r < core->n_rotors; r++) core->psi_plan0[r] = rlc_wrap_pi(core->psi_plan0[r]);
    }
    for (int r = 0; r < core->n_rotors; r++) {
        float s = (float)((now_us - core->t_mode_us) * 1e-6);
        switch (core->mode) {
        case RLC_MODE_RAMP:
            dw[r] = core->v0[r] + 2 * core->a2[r] * s + 3 * core->a3[r] * s * s;
            psi[r] = rlc_wrap_pi(core->psi0[r] + core->v0[r] * s + core->a2[r] * s * s + core->a3[r] * s * s * s);
            break;
        case RLC_MODE_BRAKE: {
            float a = (float)accel_limit(core) * (core->v0[r] > 0 ? 1.0f : -1.0f);
            float stop = fabsf(core->v0[r]) / fabsf(a);
            float u = s < stop ? s : stop;
            dw[r] = core->v0[r] - a * u;
            psi[r] = rlc_wrap_pi(core->psi0[r] + core->v0[r] * u - 0.5f * a * u * u);
            break;
        }
        case RLC_MODE_HOLD:
            dw[r] = 0.0f;
            psi[r] = core->psi0[r];
            break;
        default:
            break;
        }
    }
    if (core->mode == RLC_MODE_PLAN) eval_plan(core, now_us, dw, psi);
    if (core->mode == RLC_MODE_BRAKE) {
        int moving = 0;
        for (int r = 0; r < core->n_rotors; r++) moving = moving || dw[r] != 0.0f;
        if (!moving) {
            core->mode = RLC_MODE_HOLD;
            core->stop_state = RLC_STATE_NOMINAL;
            memcpy(core->psi0, psi, sizeof(float) * core->n_rotors);
        }
    }
    memcpy(core->dw, dw, sizeof(float) * core->n_rotors);
    memcpy(core->psi, psi, sizeof(float) * core->n_rotors);
}

void rlc_run(rlc_core_t *core, const uint64_t *t_us, uint32_t n, float *dw, float *psi) {
    for (uint32_t i = 0; i < n; i++) rlc_step(core, t_us[i], &dw[i * core->n_rotors], &psi[i * core->n_rotors]);
}

rlc_state_t rlc_state(const rlc_core_t *core, uint64_t now_us) {
    switch (core->mode) {
    case RLC_MODE_RAMP: return now_us >= core->t_start_us ? RLC_STATE_ACTIVE : RLC_STATE_ARMED;
    case RLC_MODE_PLAN: return RLC_STATE_ACTIVE;
    case RLC_MODE_BRAKE: return (rlc_state_t)core->stop_state;
    default: return RLC_STATE_NOMINAL;
    }
}

float rlc_plan_time(const rlc_core_t *core, uint64_t now_us) {
    if (rlc_state(core, now_us) != RLC_STATE_ACTIVE) return 0.0f;
    uint64_t tau_ns = (now_us - core->t_start_us) * 1000u;
    return (float)((tau_ns % core->period_ns) * 1e-9);
}

void rlc_brake(rlc_core_t *core, uint64_t now_us, rlc_state_t reported) {
    float dw[RLC_MAX_ROTORS], psi[RLC_MAX_ROTORS];
    rlc_step(core, now_us, dw, psi);
    memcpy(core->psi0, psi, sizeof psi);
    memcpy(core->v0, dw, sizeof dw);
    core->t_mode_us = core->t_last_us;
    core->mode = RLC_MODE_BRAKE;
    core->stop_state = (uint8_t)reported;
    core->plan_id = 0;
    core->owner_sys = core->owner_comp = 0;
}

void rlc_post_event(rlc_core_t *core, uint16_t plan_id, rlc_stage_t stage, rlc_reason_t reason, double value,
                    double limit, const char *text) {
    rlc_ack_init(&core->event, plan_id, stage, 0, 0);
    rlc_reject(&core->event, reason, RLC_NO_ROTOR, value, limit, text);
    core->event.time_usec = core->t_last_us;
    core->event_pending = 1;
}

int rlc_poll_event(rlc_core_t *core, rlc_ack_t *ack) {
    if (!core->event_pending) return 0;
    *ack = core->event;
    core->event_pending = 0;
    return 1;
}
