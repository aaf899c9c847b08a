/*
 * rlc_session.c: activation, stop, the owner's liveness and the watchdog. See rlc_core.h
 * and firmware_params/README.md ("Activation", "Stop and watchdog").
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rlc_core.h"
#include "rlc_internal.h"

static const char *const REASON_NAMES[] = { /* in flash: no writable state outside rlc_core_t */
    "none", "malformed", "not finite", "incomplete", "checksum", "unknown plan", "period",
    "shaft rate", "phase accel", "motor rpm low", "motor rpm high", "motor slew", "start time",
    "not owner", "disabled", "watchdog", "mean thrust", "yaw balance", "rotor count"};

static const char *reason_name(uint8_t reason) {
    return reason < sizeof(REASON_NAMES) / sizeof(REASON_NAMES[0]) ? REASON_NAMES[reason] : "other";
}

void rlc_on_activate(rlc_core_t *core, uint16_t plan_id, uint32_t checksum, uint64_t start_time_us,
                     uint8_t sys, uint8_t comp, uint64_t now_us, rlc_ack_t *ack) {
    char text[128]; /* truncated to the ACK's 50 characters */
    rlc_ack_init(ack, plan_id, RLC_STAGE_ACTIVATE, sys, comp);
    if (core->params[RLC_P_EN] == 0.0f) {
        rlc_reject(ack, RLC_REASON_DISABLED, RLC_NO_ROTOR, NAN, NAN, "RLC_EN is 0");
        return;
    }
    int running = core->plan_id != 0;
    int is_owner = running && sys == core->owner_sys && comp == core->owner_comp;
    if (is_owner && core->plan_id == plan_id && core->checksum == checksum && core->request_start_us == start_time_us) {
        *ack = core->last_activate_ack; /* a retry whose first ACK was lost: same answer */
        return;
    }
    if (running && !is_owner) {
        snprintf(text, sizeof text, "plan %u is owned by %u/%u", core->plan_id, core->owner_sys, core->owner_comp);
        rlc_reject(ack, RLC_REASON_NOT_OWNER, RLC_NO_ROTOR, NAN, NAN, text);
        return;
    }
    const rlc_stored_plan_t *p = 0;
    for (int i = 0; i < RLC_MAX_STORED; i++)
        if (core->stored[i].plan_id == plan_id && plan_id != 0) p = &core->stored[i];
    if (!p) {
        snprintf(text, sizeof text, "no stored plan %u", plan_id);
        rlc_reject(ack, RLC_REASON_UNKNOWN_PLAN, RLC_NO_ROTOR, NAN, NAN, text);
        return;
    }
    for (int r = 0; r < p->n_rotors; r++) {
        if (!(p->have & (1u << r))) {
            snprintf(text, sizeof text, "rotor %d missing", r);
            rlc_reject(ack, RLC_REASON_INCOMPLETE, (uint8_t)r, NAN, NAN, text);
            return;
        }
    }
    uint32_t crc = rlc_plan_checksum(p->n_rotors, p->n_harmonics, p->period_s, &p->beta[0][0], p->offset_rad);
    if (crc != checksum) {
        snprintf(text, sizeof text, "checksum 0x%08lx != stored 0x%08lx", (unsigned long)checksum, (unsigned long)crc);
        rlc_reject(ack, RLC_REASON_CHECKSUM, RLC_NO_ROTOR, NAN, NAN, text);
        return;
    }
    rlc_violation_t v;
    rlc_check_plan(core, p->n_rotors, p->n_harmonics, p->period_s, &p->beta[0][0], p->offset_rad, &v);
    if (v.reason != RLC_REASON_NONE) {
        if (v.rotor != RLC_NO_ROTOR)
            snprintf(text, sizeof text, "rotor %u: %s %.6g, limit %.6g", v.rotor, reason_name(v.reason), v.value, v.limit);
        else
            snprintf(text, sizeof text, "%s %.6g, limit %.6g", reason_name(v.reason), v.value, v.limit);
        rlc_reject(ack, (rlc_reason_t)v.reason, v.rotor, v.value, v.limit, text);
        return;
    }
    /* The ramp from where the rotors are now (nominal, braking, or another plan). */
    float dw_now[RLC_MAX_ROTORS], psi_now[RLC_MAX_ROTORS], delta[RLC_MAX_ROTORS], v1[RLC_MAX_ROTORS];
    float dw_hover[RLC_MAX_ROTORS];
    rlc_step(core, now_us, dw_now, psi_now);
    now_us = core->t_last_us;
    double omega = core->params[RLC_P_HOVER_W];
    for (int r = 0; r < p->n_rotors; r++) {
        double sq = 0, sum = 0;
        for (int k = 0; k < p->n_harmonics; k++) {
            sq += (double)p->beta[r][k] * p->beta[r][k];
            sum += p->beta[r][k];
        }
        dw_hover[r] = (float)(sqrt(omega * omega - 0.5 * sq) - omega);
        v1[r] = (float)(dw_hover[r] + sum);
        delta[r] = rlc_wrap_pi(p->offset_rad[r] - psi_now[r]);
    }
    double ramp_s = rlc_min_ramp_s(core, delta, dw_now, v1);
    if (ramp_s <= 0) {
        rlc_reject(ack, RLC_REASON_OTHER, RLC_NO_ROTOR, NAN, NAN, "no ramp keeps the motors in range");
        return;
    }
    uint64_t ramp_us = (uint64_t)ceil(ramp_s * 1e6);
    uint64_t t_start = now_us + ramp_us;
    if (start_time_us != 0) {
        double lead = ((double)(int64_t)(start_time_us - now_us)) * 1e-6;
        double start_max = core->params[RLC_P_START_MAX];
        if (lead < ramp_us * 1e-6 || lead > start_max) {
            double bound = lead < ramp_us * 1e-6 ? ramp_us * 1e-6 : start_max;
            snprintf(text, sizeof text, "start %+.3f s from now; allowed %.3f..%g s", lead, ramp_us * 1e-6, start_max);
            rlc_reject(ack, RLC_REASON_START_TIME, RLC_NO_ROTOR, lead, bound, text);
            return;
        }
        t_start = start_time_us;
    }
    /* Atomic: everything below switches at once, for all rotors. */
    core->plan_id = plan_id;
    core->owner_sys = sys;
    core->owner_comp = comp;
    core->checksum = checksum;
    core->request_start_us = start_time_us;
    core->n_harmonics = p->n_harmonics;
    core->period_s = p->period_s;
    core->period_ns = (uint64_t)llround((double)p->period_s * 1e9);
    memset(core->beta, 0, sizeof core->beta);
    for (int r = 0; r < p->n_rotors; r++) {
        memcpy(core->beta[r], p->beta[r], sizeof(float) * p->n_harmonics);
        core->dw_hover[r] = dw_hover[r];
        core->psi0[r] = psi_now[r];
        core->v0[r] = dw_now[r];
        core->psi_plan0[r] = psi_now[r] + delta[r];
    }
    core->t_mode_us = now_us;
    core->t_start_us = t_start;
    core->ramp_span_s = (float)((t_start - now_us) * 1e-6);
    rlc_hermite(core, core->ramp_span_s);
    core->mode = RLC_MODE_RAMP;
    core->owner_heartbeat_us = now_us;
    ack->time_usec = t_start;
    core->last_activate_ack = *ack;
}

void rlc_on_stop(rlc_core_t *core, uint16_t plan_id, uint8_t sys, uint8_t comp, uint64_t now_us, rlc_ack_t *ack) {
    char text[128]; /* truncated to the ACK's 50 characters */
    rlc_ack_init(ack, plan_id, RLC_STAGE_STOP, sys, comp);
    if (core->plan_id == 0) {
        snprintf(ack->text, sizeof ack->text, "already nominal");
        return;
    }
    if (plan_id != 0 && plan_id != core->plan_id) {
        snprintf(text, sizeof text, "running plan is %u", core->plan_id);
        rlc_reject(ack, RLC_REASON_UNKNOWN_PLAN, RLC_NO_ROTOR, NAN, NAN, text);
        return;
    }
    if (sys != core->owner_sys || comp != core->owner_comp) {
        rlc_reject(ack, RLC_REASON_NOT_OWNER, RLC_NO_ROTOR, NAN, NAN, "only the plan owner may stop it");
        return;
    }
    ack->plan_id = core->plan_id;
    rlc_brake(core, now_us, RLC_STATE_NOMINAL);
}

void rlc_on_heartbeat(rlc_core_t *core, uint8_t sys, uint8_t comp, uint64_t now_us) {
    if (core->plan_id != 0 && sys == core->owner_sys && comp == core->owner_comp && now_us > core->owner_heartbeat_us)
        core->owner_heartbeat_us = now_us;
}

void rlc_tick(rlc_core_t *core, uint64_t now_us) {
    if (core->plan_id == 0 || now_us <= core->owner_heartbeat_us) return;
    double silent = (now_us - core->owner_heartbeat_us) * 1e-6;
    double tmo = core->params[RLC_P_WDOG_TMO];
    if (silent <= tmo) return;
    char text[128]; /* truncated to the ACK's 50 characters */
    uint16_t plan_id = core->plan_id;
    uint8_t sys = core->owner_sys, comp = core->owner_comp;
    rlc_brake(core, now_us, RLC_STATE_WATCHDOG);
    core->watchdog_trips++;
    snprintf(text, sizeof text, "owner silent > %g s: rotors nominal", tmo);
    rlc_post_event(core, plan_id, RLC_STAGE_WATCHDOG, RLC_REASON_WATCHDOG, silent, tmo, text);
    core->event.target_system = sys;
    core->event.target_component = comp;
}
