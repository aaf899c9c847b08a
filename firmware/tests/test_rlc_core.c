/*
 * Unit tests of rlc_core in C: compiled and run by tests/test_firmware_core.py (cc from
 * PATH), or by hand:
 *   cc -std=c99 -Wall -Ifirmware/include firmware/src/rlc_*.c firmware/tests/test_rlc_core.c -lm && ./a.out
 * Prints one line per failed check and exits 1 if any failed.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rlc_core.h"

static int failures = 0;
#define CHECK(cond, ...)                                              \
    do {                                                              \
        if (!(cond)) {                                                \
            failures++;                                               \
            printf("FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond);    \
            printf(__VA_ARGS__);                                      \
            printf("\n");                                             \
        }                                                             \
    } while (0)

static const int8_t SPIN[4] = {-1, 1, 1, -1}; /* rotors 0, 3 clockwise (REFERENCE.md) */
#define DT_US 1000u
#define PERIOD 0.34090883f /* 8 revolutions at hover */
#define OWNER_SYS 1
#define OWNER_COMP 191

static void upload(rlc_core_t *core, uint16_t id, float beta1, int k, const float *offset) {
    for (int r = 0; r < 4; r++) {
        rlc_chunk_t c;
        memset(&c, 0, sizeof c);
        c.plan_id = id;
        c.rotor_index = (uint8_t)r;
        c.n_rotors = 4;
        c.n_harmonics = (uint8_t)k;
        c.period_s = PERIOD;
        c.beta[k - 1] = beta1;
        c.offset_rad = offset ? offset[r] : 0.0f;
        rlc_ack_t ack;
        rlc_on_chunk(core, &c, OWNER_SYS, OWNER_COMP, &ack);
        CHECK(ack.result == (r == 3 ? RLC_RESULT_ACCEPTED : RLC_RESULT_IN_PROGRESS), "chunk %d result %u", r, ack.result);
    }
}

static uint32_t checksum_of(uint16_t id, rlc_core_t *core) {
    for (int i = 0; i < RLC_MAX_STORED; i++)
        if (core->stored[i].plan_id == id)
            return rlc_plan_checksum(4, core->stored[i].n_harmonics, core->stored[i].period_s,
                                     &core->stored[i].beta[0][0], core->stored[i].offset_rad);
    return 0;
}

static uint8_t activate(rlc_core_t *core, uint16_t id, uint64_t now, uint64_t start, rlc_ack_t *ack) {
    rlc_on_activate(core, id, checksum_of(id, core), start, OWNER_SYS, OWNER_COMP, now, ack);
    return ack->result;
}

/* Steps at 1 kHz from t0 to t1: no step changes a speed by more than alpha dt, and every
 * speed stays inside the motor range. Returns the largest step seen (rad/s^2). */
static double fly(rlc_core_t *core, uint64_t t0, uint64_t t1, float *prev) {
    double alpha = fmin(core->params[RLC_P_ACC_MAX], core->params[RLC_P_SLEW_MAX] * 6.283185307 / 60.0);
    double omega = core->params[RLC_P_HOVER_W];
    double worst = 0;
    float dw[4], psi[4];
    for (uint64_t t = t0; t < t1; t += DT_US) {
        rlc_step(core, t, dw, psi);
        for (int r = 0; r < 4; r++) {
            double accel = fabs((double)dw[r] - prev[r]) / (DT_US * 1e-6);
            worst = fmax(worst, accel);
            CHECK(accel <= alpha * (1 + 1e-6), "t %llu us rotor %d: step %.6g rad/s^2 > %.6g",
                  (unsigned long long)t, r, accel, alpha);
            double rpm = (omega + dw[r]) * 60.0 / 6.283185307;
            CHECK(rpm >= core->params[RLC_P_RPM_MIN] && rpm <= core->params[RLC_P_RPM_MAX], "rpm %g", rpm);
            prev[r] = dw[r];
        }
    }
    return worst;
}

static void test_parameters(void) {
    rlc_core_t core;
    CHECK(rlc_core_init(&core, 4, SPIN, DT_US) == 0, "init");
    int tmo = rlc_param_find("RLC_WDOG_TMO");
    CHECK(tmo == RLC_P_WDOG_TMO, "find %d", tmo);
    CHECK(rlc_param_set(&core, tmo, NAN, 0) == RLC_PARAM_NOT_FINITE, "NaN refused");
    CHECK(rlc_param_set(&core, tmo, 11.0f, 0) == RLC_PARAM_RANGE, "range");
    CHECK(rlc_param_get(&core, tmo) == 3.0f, "unchanged");
    CHECK(rlc_param_set(&core, RLC_P_EN, 0.5f, 0) == RLC_PARAM_NOT_INTEGER, "int");
    CHECK(rlc_param_set(&core, tmo, 2.0f, 0) == RLC_PARAM_OK, "ok while nominal");
    for (int i = 0; i < rlc_param_count(); i++) {
        const rlc_param_info_t *p = rlc_param_info(i);
        CHECK(strlen(p->name) <= 16 && p->minimum <= p->default_value && p->default_value <= p->maximum, "%s", p->name);
    }
}

static void test_ramps_plan_switch_and_stop_never_exceed_the_limits(void) {
    rlc_core_t core;
    rlc_core_init(&core, 4, SPIN, DT_US);
    float prev[4] = {0, 0, 0, 0};
    const float offset[4] = {0.0f, 1.5f, 3.0f, -2.9f};
    rlc_ack_t ack;
    fly(&core, 0, 100000, prev);
    /* a fast sine near the acceleration limit: beta_1 = 60 rad/s at k = 10 */
    upload(&core, 7, 5.8f, 10, offset);
    CHECK(activate(&core, 7, 100000, 0, &ack) == RLC_RESULT_ACCEPTED, "activate: %s", ack.text);
    CHECK(rlc_state(&core, 100000) == RLC_STATE_ARMED, "armed");
    uint64_t start = ack.time_usec;
    CHECK(start > 100000 && start < 2100000, "start %llu", (unsigned long long)start);
    fly(&core, 101000, start + 1000000, prev);
    CHECK(rlc_state(&core, start + 1000000) == RLC_STATE_ACTIVE, "active");
    /* switch to another plan while flying: the ramp starts from the current speed and
     * ends at the new plan's, its hover correction (Omega_c - Omega = -2.8 rad/s) included */
    upload(&core, 8, 40.0f, 1, 0); /* near the mean-thrust limit: Omega_c = 0.981 Omega */
    uint64_t now = start + 1000000;
    CHECK(activate(&core, 8, now, 0, &ack) == RLC_RESULT_ACCEPTED, "switch: %s", ack.text);
    fly(&core, now, now + 2000000, prev);
    now += 2000000;
    rlc_on_stop(&core, 0, OWNER_SYS, OWNER_COMP, now, &ack);
    CHECK(ack.result == RLC_RESULT_ACCEPTED && ack.plan_id == 8, "stop");
    fly(&core, now, now + 500000, prev);
    for (int r = 0; r < 4; r++) CHECK(prev[r] == 0.0f, "nominal after the brake: %g", prev[r]);
    CHECK(rlc_state(&core, now + 500000) == RLC_STATE_NOMINAL, "nominal");
}

static void test_plan_reaches_its_offsets_and_mean_thrust_stays_nominal(void) {
    rlc_core_t core;
    rlc_core_init(&core, 4, SPIN, DT_US);
    const float offset[4] = {0.0f, 1.0f, 2.0f, 3.0f};
    rlc_ack_t ack;
    upload(&core, 3, 5.0f, 1, offset);
    activate(&core, 3, 0, 0, &ack);
    float dw[4], psi[4];
    rlc_step(&core, ack.time_usec, dw, psi);
    for (int r = 0; r < 4; r++) CHECK(fabsf(psi[r] - offset[r]) < 1e-4f, "rotor %d psi %g at start", r, psi[r]);
    double omega = core.params[RLC_P_HOVER_W], mean_sq = 0;
    uint64_t n = 0;
    for (uint64_t t = ack.time_usec; t < ack.time_usec + 340909; t += 1, n++) { /* one period at 1 MHz */
        rlc_step(&core, t, dw, psi);
        mean_sq += (omega + dw[0]) * (omega + dw[0]);
    }
    mean_sq /= n;
    CHECK(fabs(mean_sq / (omega * omega) - 1) < 1e-5, "mean thrust %g of nominal", mean_sq / (omega * omega));
}

static void test_checks_bound_the_continuous_signal(void) {
    rlc_core_t core;
    rlc_core_init(&core, 4, SPIN, DT_US);
    float beta[4][RLC_MAX_HARMONICS] = {{0}}, offset[4] = {0};
    rlc_violation_t v;
    /* harmonic 10 at beta: peak accel = beta 2 pi 10 / T exactly */
    double alpha = 20000.0 * 6.283185307179586 / 60.0; /* the ESC slew binds: 2094 rad/s^2 */
    float at_limit = (float)(alpha * PERIOD / (2 * 3.141592653589793 * 10));
    for (int r = 0; r < 4; r++) beta[r][9] = at_limit * 0.9999f;
    rlc_check_plan(&core, 4, 10, PERIOD, &beta[0][0], offset, &v);
    CHECK(v.reason == RLC_REASON_NONE, "just inside: reason %u value %g", v.reason, v.value);
    for (int r = 0; r < 4; r++) beta[r][9] = at_limit * 1.0001f;
    rlc_check_plan(&core, 4, 10, PERIOD, &beta[0][0], offset, &v);
    CHECK(v.reason == RLC_REASON_MOTOR_SLEW && v.rotor == 0, "just outside: reason %u", v.reason);
    beta[2][0] = NAN;
    rlc_check_plan(&core, 4, 10, PERIOD, &beta[0][0], offset, &v);
    CHECK(v.reason == RLC_REASON_NOT_FINITE && v.rotor == 2, "NaN: reason %u", v.reason);
}

static void test_only_the_owners_heartbeat_feeds_the_watchdog(void) {
    rlc_core_t core;
    rlc_core_init(&core, 4, SPIN, DT_US);
    rlc_ack_t ack;
    upload(&core, 5, 5.0f, 1, 0);
    activate(&core, 5, 0, 0, &ack);
    for (uint64_t t = 0; t < 3500000; t += 100000) {
        rlc_on_heartbeat(&core, 9, 9, t); /* another component: does not count */
        rlc_tick(&core, t);
    }
    CHECK(core.plan_id == 0 && core.watchdog_trips == 1, "watchdog tripped");
    CHECK(rlc_poll_event(&core, &ack) == 1 && ack.stage == RLC_STAGE_WATCHDOG && ack.target_component == OWNER_COMP,
          "event");
    CHECK(rlc_poll_event(&core, &ack) == 0, "once");
    CHECK(rlc_state(&core, 3100000) == RLC_STATE_WATCHDOG, "braking reports WATCHDOG");
    upload(&core, 6, 5.0f, 1, 0);
    activate(&core, 6, 3500000, 0, &ack);
    for (uint64_t t = 3500000; t < 6000000; t += 100000) {
        rlc_on_heartbeat(&core, OWNER_SYS, OWNER_COMP, t);
        rlc_tick(&core, t);
    }
    CHECK(core.plan_id == 6, "the owner's heartbeat keeps it alive");
    /* a limit may not be weakened while the plan runs, and RLC_EN = 0 stops it */
    CHECK(rlc_param_set(&core, RLC_P_WDOG_TMO, 5.0f, 6000000) == RLC_PARAM_WEAKENS, "weaken refused");
    CHECK(rlc_param_set(&core, RLC_P_ACC_MAX, 5000.0f, 6000000) == RLC_PARAM_WEAKENS, "weaken refused");
    CHECK(rlc_param_set(&core, RLC_P_WDOG_TMO, 2.0f, 6000000) == RLC_PARAM_OK, "tighten allowed");
    CHECK(rlc_param_set(&core, RLC_P_EN, 0.0f, 6000000) == RLC_PARAM_OK && core.plan_id == 0, "RLC_EN = 0 stops");
    CHECK(rlc_poll_event(&core, &ack) == 1 && ack.reason == RLC_REASON_DISABLED, "event %u", ack.reason);
}

static void test_angle_tracker(void) {
    rlc_angle_t a;
    uint8_t valid;
    rlc_angle_init(&a, RLC_ANGLE_ENCODER, 4096);
    rlc_angle_latch_count(&a, 1000, 4096u * 3 + 1024); /* a quarter turn */
    rlc_angle_latch_count(&a, 2000, 4096u * 3 + 1024 + 96);
    float rate = 96.0f / 4096 * 6.2831853f / 1e-3f;
    CHECK(fabsf(a.rate_rad_s - rate) < 1e-3f * rate, "rate %g", a.rate_rad_s);
    float at = rlc_angle_at(&a, 2500, 5000, &valid);
    CHECK(valid && fabsf(at - (1120.0f / 4096 * 6.2831853f + rate * 5e-4f)) < 1e-4f, "angle %g", at);
    rlc_angle_at(&a, 9000, 5000, &valid);
    CHECK(!valid, "stale");
    rlc_angle_init(&a, RLC_ANGLE_ERPM, 0);
    for (uint64_t t = 0; t <= 1000000; t += 1000) rlc_angle_latch_erpm(&a, t, 1408.0f * 7, 7);
    float expected = fmodf(1408.0f / 60 * 6.2831853f, 6.2831853f);
    CHECK(fabsf(rlc_angle_at(&a, 1000000, 5000, &valid) - expected) < 1e-3f, "integrated %g", a.angle_rad);
}

int main(void) {
    test_parameters();
    test_ramps_plan_switch_and_stop_never_exceed_the_limits();
    test_plan_reaches_its_offsets_and_mean_thrust_stays_nominal();
    test_checks_bound_the_continuous_signal();
    test_only_the_owners_heartbeat_feeds_the_watchdog();
    test_angle_tracker();
    printf("%s: %d failed checks\n", failures ? "FAILED" : "ok", failures);
    return failures ? 1 : 0;
}
