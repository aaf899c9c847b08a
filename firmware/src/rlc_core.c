/*
 * rlc_core.c: see rlc_core.h. C99, no heap, no OS calls; libm (sqrt, sin, cos, fmod) and
 * snprintf for the ACK's reason text.
 *
 * The plan (paper eq. 5-6 with the T_p/2pi k factor kept, sim/modulation.py):
 *   phi_dot_r(t) = sum_k beta_rk cos(2 pi k t / T_p)
 * flown as an additive speed deviation after the control allocator,
 *   dw_r(t) = (Omega_c,r - Omega) + phi_dot_r(t),  Omega_c,r = sqrt(Omega^2 - 1/2 sum_k beta_rk^2)
 * (mean thrust nominal: mean (Omega + dw)^2 = Omega^2 at hover, sim/limits.py).
 *
 * The check (rlc_check_plan) bounds the continuous-time signal, not a grid:
 *   |phi_dot_r(t)|  <= B1_r = sum_k |beta_rk|                       (triangle inequality)
 *   |phi_ddot_r(t)| <= B2_r = sum_k |beta_rk| 2 pi k / T_p
 * so the shaft rate lies in [Omega_c,r - B1_r, Omega_c,r + B1_r] at every instant. For the
 * yaw imbalance y(t) = |N(t)| / D(t), N = sum_r s_r w_r^2, D = sum_r w_r^2, w_r = Omega_c,r + phi_dot_r:
 * both are cosine series in harmonics 0..2K whose coefficients c_m add across rotors
 * before any absolute value, so |N| <= sum_m |n_m| and D >= max(d_0 - sum_{m>=1} |d_m|,
 * sum_r m_r^2) with m_r the smallest |w_r| the rate interval allows,
 * which is a sufficient condition (sim/limits.py plan_bounds computes the same). The rate
 * and acceleration bounds are attained for a single harmonic. Worst-case cost, for R
 * rotors and K harmonics, no loop depending on anything else: R*K^2 inner steps of the yaw
 * series (one product, four adds, two sign products: 7 operations), 6*R*K for B1, B2,
 * sum beta^2 and the linear yaw terms, 4*K for the sums of |c_m|, R square roots and about
 * 25*R comparisons: 7,168 + 384 + 64 + about 100 = about 7,700 double operations for the
 * wire's worst case R = 4 (the airframe), K = 16. Activation adds the CRC-32 over
 * 4*(1 + R*(K+1)) = 276 bytes (8 shift-xor steps a byte, 2,208 steps) and the ramp (O(R)).
 * Measured: benchmarks/bench_firmware_core.py. It is computed in double from the float32 values
 * received, so that it agrees with the companion's float64 check (sim/limits.py) on the
 * same numbers.
 */
#include "rlc_core.h"
#include "rlc_internal.h"

#include <math.h>
#include <stdio.h>
#include <string.h>


static const rlc_param_info_t PARAMS[RLC_P_COUNT] = {
    {"RLC_EN", RLC_PARAM_INT32, 0.0f, 1.0f, 1.0f, RLC_WEAKER_NONE},
    {"RLC_WDOG_TMO", RLC_PARAM_REAL32, 0.1f, 10.0f, 3.0f, RLC_WEAKER_UP}, /* 1 Hz HEARTBEAT: one lost + 1 s late */
    {"RLC_START_MAX", RLC_PARAM_REAL32, 0.0f, 60.0f, 5.0f, RLC_WEAKER_UP},
    /* sim.constants.HOVER_SHAFT_RATE_RAD_S = 2 pi 23.4666844 Hz */
    {"RLC_HOVER_W", RLC_PARAM_REAL32, 10.0f, 2000.0f, 147.4455266f, RLC_WEAKER_ANY},
    {"RLC_W_MAX", RLC_PARAM_REAL32, 1.0f, 20000.0f, 8000.0f, RLC_WEAKER_UP},
    {"RLC_ACC_MAX", RLC_PARAM_REAL32, 1.0f, 100000.0f, 4000.0f, RLC_WEAKER_UP},
    {"RLC_RPM_MIN", RLC_PARAM_REAL32, 0.0f, 100000.0f, 700.0f, RLC_WEAKER_DOWN},
    {"RLC_RPM_MAX", RLC_PARAM_REAL32, 1.0f, 100000.0f, 2400.0f, RLC_WEAKER_UP},
    {"RLC_SLEW_MAX", RLC_PARAM_REAL32, 1.0f, 1000000.0f, 20000.0f, RLC_WEAKER_UP},
    {"RLC_THR_CORR", RLC_PARAM_REAL32, 0.0f, 0.5f, 0.02f, RLC_WEAKER_UP},
    {"RLC_YAW_IMB", RLC_PARAM_REAL32, 0.0f, 1.0f, 0.10f, RLC_WEAKER_UP},
    {"RLC_PERIOD_MIN", RLC_PARAM_REAL32, 0.001f, 60.0f, 0.05f, RLC_WEAKER_DOWN},
    {"RLC_PERIOD_MAX", RLC_PARAM_REAL32, 0.01f, 600.0f, 60.0f, RLC_WEAKER_UP},
};

const rlc_param_info_t *rlc_param_info(int id) { return (id >= 0 && id < RLC_P_COUNT) ? &PARAMS[id] : 0; }
int rlc_param_count(void) { return RLC_P_COUNT; }
uint32_t rlc_core_size(void) { return (uint32_t)sizeof(rlc_core_t); }

int rlc_param_find(const char *name) {
    for (int i = 0; i < RLC_P_COUNT; i++)
        if (strncmp(PARAMS[i].name, name, 16) == 0) return i;
    return -1;
}

float rlc_param_get(const rlc_core_t *core, int id) { return (id >= 0 && id < RLC_P_COUNT) ? core->params[id] : NAN; }

float rlc_wrap_pi(float a) {
    float w = fmodf(a + (float)RLC_PI, (float)RLC_TWO_PI);
    if (w < 0.0f) w += (float)RLC_TWO_PI;
    return w - (float)RLC_PI;
}

float rlc_wrap_2pi(float a) {
    float w = fmodf(a, (float)RLC_TWO_PI);
    if (w < 0.0f) w += (float)RLC_TWO_PI;
    return w >= (float)RLC_TWO_PI ? 0.0f : w;
}

void rlc_ack_init(rlc_ack_t *ack, uint16_t plan_id, rlc_stage_t stage, uint8_t sys, uint8_t comp) {
    memset(ack, 0, sizeof(*ack));
    ack->plan_id = plan_id;
    ack->stage = (uint8_t)stage;
    ack->result = RLC_RESULT_ACCEPTED;
    ack->reason = RLC_REASON_NONE;
    ack->rotor_index = RLC_NO_ROTOR;
    ack->target_system = sys;
    ack->target_component = comp;
    ack->value = NAN;
    ack->limit = NAN;
}

void rlc_reject(rlc_ack_t *ack, rlc_reason_t reason, uint8_t rotor, double value, double limit, const char *text) {
    ack->result = RLC_RESULT_REJECTED;
    ack->reason = (uint8_t)reason;
    ack->rotor_index = rotor;
    ack->value = (float)value;
    ack->limit = (float)limit;
    snprintf(ack->text, sizeof(ack->text), "%s", text);
}

/* ---- parameters ---------------------------------------------------------------------- */

int rlc_core_init(rlc_core_t *core, uint8_t n_rotors, const int8_t *spin, uint32_t control_dt_us) {
    if (!core || !spin || n_rotors < 1 || n_rotors > RLC_MAX_ROTORS || control_dt_us == 0) return -1;
    memset(core, 0, sizeof(*core));
    for (int i = 0; i < RLC_P_COUNT; i++) core->params[i] = PARAMS[i].default_value;
    core->n_rotors = n_rotors;
    for (int r = 0; r < n_rotors; r++) {
        if (spin[r] != 1 && spin[r] != -1) return -1;
        core->spin[r] = spin[r];
        rlc_angle_init(&core->angle[r], RLC_ANGLE_NONE, 1);
    }
    core->control_dt_us = control_dt_us;
    core->stop_state = RLC_STATE_NOMINAL;
    return 0;
}

static int plan_running(const rlc_core_t *core) { return core->plan_id != 0; }


rlc_param_result_t rlc_param_set(rlc_core_t *core, int id, float value, uint64_t now_us) {
    const rlc_param_info_t *p = rlc_param_info(id);
    if (!p) return RLC_PARAM_UNKNOWN;
    if (!isfinite(value)) return RLC_PARAM_NOT_FINITE;
    if (p->type == RLC_PARAM_INT32 && value != floorf(value)) return RLC_PARAM_NOT_INTEGER;
    if (value < p->minimum || value > p->maximum) return RLC_PARAM_RANGE;
    float old = core->params[id];
    if (plan_running(core) && value != old) {
        int weaker = (p->weaker == RLC_WEAKER_ANY) || (p->weaker == RLC_WEAKER_UP && value > old) ||
                     (p->weaker == RLC_WEAKER_DOWN && value < old);
        if (weaker) return RLC_PARAM_WEAKENS;
    }
    core->params[id] = value;
    if (!plan_running(core)) return RLC_PARAM_OK;
    if (id == RLC_P_EN && value == 0.0f) {
        uint16_t stopped = core->plan_id;
        rlc_brake(core, now_us, RLC_STATE_NOMINAL);
        rlc_post_event(core, stopped, RLC_STAGE_FINISHED, RLC_REASON_DISABLED, NAN, NAN, "RLC_EN set to 0: rotors nominal");
        return RLC_PARAM_OK;
    }
    /* A tightened limit: the running plan must still pass it, else it stops. */
    float offsets[RLC_MAX_ROTORS] = {0};
    rlc_violation_t v;
    rlc_check_plan(core, core->n_rotors, core->n_harmonics, core->period_s, &core->beta[0][0], offsets, &v);
    if (v.reason != RLC_REASON_NONE) {
        uint16_t stopped = core->plan_id;
        rlc_brake(core, now_us, RLC_STATE_NOMINAL);
        rlc_post_event(core, stopped, RLC_STAGE_FINISHED, (rlc_reason_t)v.reason, v.value, v.limit,
                   "tightened limit: running plan stopped");
    }
    return RLC_PARAM_OK;
}

/* ---- the plan check ----------------------------------------------------------------------- */

static void violation(rlc_violation_t *out, rlc_reason_t reason, uint8_t rotor, double value, double limit) {
    out->reason = (uint8_t)reason;
    out->rotor = rotor;
    out->value = value;
    out->limit = limit;
}

void rlc_check_plan(const rlc_core_t *core, uint8_t n_rotors, uint8_t n_harmonics, float period_s,
                    const float *beta, const float *offset_rad, rlc_violation_t *out) {
    const float *P = core->params;
    /* A limit is a float32 parameter and the coefficients are float32 on the wire: a value
     * within RLC_LIMIT_SLACK (8 float32 ulps) of its limit is on it, so that a plan the
     * companion scaled exactly onto a limit in float64 is not refused for rounding. */
    const double HIGH = 1.0 + RLC_LIMIT_SLACK, LOW = 1.0 - RLC_LIMIT_SLACK;
    violation(out, RLC_REASON_NONE, RLC_NO_ROTOR, NAN, NAN);
    if (n_rotors != core->n_rotors) {
        violation(out, RLC_REASON_ROTOR_COUNT, RLC_NO_ROTOR, n_rotors, core->n_rotors);
        return;
    }
    if (n_harmonics < 1 || n_harmonics > RLC_MAX_HARMONICS) {
        violation(out, RLC_REASON_MALFORMED, RLC_NO_ROTOR, n_harmonics, RLC_MAX_HARMONICS);
        return;
    }
    for (int r = 0; r < n_rotors; r++) {
        int finite = isfinite(offset_rad[r]);
        for (int k = 0; k < n_harmonics; k++) finite = finite && isfinite(beta[r * RLC_MAX_HARMONICS + k]);
        if (!finite) {
            violation(out, RLC_REASON_NOT_FINITE, (uint8_t)r, NAN, NAN);
            return;
        }
    }
    const double T = period_s;
    if (!(isfinite(T) && T > 0)) {
        violation(out, RLC_REASON_NOT_FINITE, RLC_NO_ROTOR, T, NAN);
        return;
    }
    if (T < P[RLC_P_PERIOD_MIN] * LOW || T > P[RLC_P_PERIOD_MAX] * HIGH) {
        violation(out, RLC_REASON_PERIOD, RLC_NO_ROTOR, T, T < P[RLC_P_PERIOD_MIN] ? P[RLC_P_PERIOD_MIN] : P[RLC_P_PERIOD_MAX]);
        return;
    }
    const double omega = P[RLC_P_HOVER_W];
    const double alpha_max = P[RLC_P_ACC_MAX], slew = P[RLC_P_SLEW_MAX];
    double base[RLC_MAX_ROTORS], lo[RLC_MAX_ROTORS], hi[RLC_MAX_ROTORS];
    int found = 0;
    for (int r = 0; r < n_rotors; r++) {
        const float *b = &beta[r * RLC_MAX_HARMONICS];
        double s1 = 0, s2 = 0, sq = 0;
        for (int k = 0; k < n_harmonics; k++) {
            double a = fabs((double)b[k]);
            s1 += a;
            s2 += a * (RLC_TWO_PI * (k + 1) / T);
            sq += (double)b[k] * b[k];
        }
        double remaining = omega * omega - 0.5 * sq;
        double hover = remaining > 0 ? sqrt(remaining) : NAN;
        base[r] = isfinite(hover) ? hover : omega;
        lo[r] = base[r] - s1;
        hi[r] = base[r] + s1;
        if (found) continue;
        double peak = fmax(fabs(lo[r]), fabs(hi[r]));
        double correction = isfinite(hover) ? fabs(hover - omega) / omega : INFINITY;
        if (!isfinite(peak) || peak > P[RLC_P_W_MAX] * HIGH)
            violation(out, RLC_REASON_SHAFT_RATE, (uint8_t)r, isfinite(peak) ? peak : INFINITY, P[RLC_P_W_MAX]);
        else if (hi[r] * RPM_PER_RAD_S > P[RLC_P_RPM_MAX] * HIGH)
            violation(out, RLC_REASON_MOTOR_RPM_HIGH, (uint8_t)r, hi[r] * RPM_PER_RAD_S, P[RLC_P_RPM_MAX]);
        else if (lo[r] * RPM_PER_RAD_S < P[RLC_P_RPM_MIN] * LOW)
            violation(out, RLC_REASON_MOTOR_RPM_LOW, (uint8_t)r, lo[r] * RPM_PER_RAD_S, P[RLC_P_RPM_MIN]);
        else if (!isfinite(s2) || s2 > alpha_max * HIGH)
            violation(out, RLC_REASON_PHASE_ACCEL, (uint8_t)r, isfinite(s2) ? s2 : INFINITY, alpha_max);
        else if (s2 * RPM_PER_RAD_S > slew * HIGH)
            violation(out, RLC_REASON_MOTOR_SLEW, (uint8_t)r, s2 * RPM_PER_RAD_S, slew);
        else if (correction > P[RLC_P_THR_CORR] * HIGH)
            violation(out, RLC_REASON_MEAN_THRUST, (uint8_t)r, correction, P[RLC_P_THR_CORR]);
        found = out->reason != RLC_REASON_NONE;
    }
    if (found) return;
    /* Cosine coefficients (harmonics 0..2K) of N(t) = sum_r s_r w_r^2 and D(t) = sum_r w_r^2:
     * w_r^2 = base^2 + 2 base phi_dot + phi_dot^2, cos j cos k = (cos(j+k) + cos(j-k)) / 2. */
    double num[2 * RLC_MAX_HARMONICS + 1] = {0}, den[2 * RLC_MAX_HARMONICS + 1] = {0};
    double nearest = 0;
    for (int r = 0; r < n_rotors; r++) {
        const float *b = &beta[r * RLC_MAX_HARMONICS];
        double s = core->spin[r], term;
        term = base[r] * base[r];
        num[0] += s * term;
        den[0] += term;
        for (int j = 1; j <= n_harmonics; j++) {
            term = 2.0 * base[r] * b[j - 1];
            num[j] += s * term;
            den[j] += term;
            for (int k = 1; k <= n_harmonics; k++) {
                term = 0.5 * (double)b[j - 1] * b[k - 1];
                num[j + k] += s * term;
                den[j + k] += term;
                num[j > k ? j - k : k - j] += s * term;
                den[j > k ? j - k : k - j] += term;
            }
        }
        double m = (lo[r] <= 0 && hi[r] >= 0) ? 0.0 : fmin(fabs(lo[r]), fabs(hi[r]));
        nearest += m * m;
    }
    double highest = 0, lowest = den[0];
    for (int m = 0; m <= 2 * n_harmonics; m++) highest += fabs(num[m]);
    for (int m = 1; m <= 2 * n_harmonics; m++) lowest -= fabs(den[m]);
    lowest = fmax(lowest, nearest);
    /* No imbalance term at all (balanced identical rotors) is balanced even where D -> 0. */
    double yaw = lowest > 0 ? highest / lowest : (highest == 0 ? 0.0 : INFINITY);
    if (!(yaw <= P[RLC_P_YAW_IMB] * HIGH)) violation(out, RLC_REASON_YAW_BALANCE, RLC_NO_ROTOR, yaw, P[RLC_P_YAW_IMB]);
}

/* CRC-32 (IEEE 802.3, as zlib.crc32) of the little-endian float32 bytes. */
static uint32_t crc_float(uint32_t crc, float x) {
    uint32_t bits;
    memcpy(&bits, &x, 4);
    for (int i = 0; i < 4; i++) {
        crc ^= (bits >> (8 * i)) & 0xFFu;
        for (int j = 0; j < 8; j++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return crc;
}

uint32_t rlc_plan_checksum(uint8_t n_rotors, uint8_t n_harmonics, float period_s, const float *beta, const float *offset_rad) {
    uint32_t crc = crc_float(0xFFFFFFFFu, period_s);
    for (int r = 0; r < n_rotors; r++) {
        for (int k = 0; k < n_harmonics; k++) crc = crc_float(crc, beta[r * RLC_MAX_HARMONICS + k]);
        crc = crc_float(crc, offset_rad[r]);
    }
    return crc ^ 0xFFFFFFFFu;
}
