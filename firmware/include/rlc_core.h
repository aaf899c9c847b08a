/*
 * rlc_core: the flight-controller side of rotorloc's phase-plan contract, as a portable
 * C99 library (firmware_params/README.md, "The firmware-side contract").
 *
 * No heap, no OS calls, fixed-size state (sizeof(rlc_core_t)), float32 state; the plan
 * check alone works in double so that it agrees with the companion's float64 check on the
 * float32 values that crossed the wire. The caller owns the clock: every entry point takes
 * the flight controller's time in microseconds since boot.
 *
 * What it does:
 *  - the RLC_* parameters (a table with types, ranges, defaults) and their validation:
 *    NaN / out of range refused; while a plan runs, a change that would weaken a limit is
 *    refused; RLC_EN = 0 stops a running plan;
 *  - plan upload (one chunk per rotor) and activation at an FC time, checked against the
 *    limits with continuous-time bounds computed from the Fourier coefficients
 *    (rlc_check_plan: O(R*K), no grid);
 *  - the per-motor additive speed deviation dw_r(t) at a control-loop instant
 *    (rlc_step), to be added to the control allocator's motor speeds: ramps in, plan,
 *    brakes out, each within the acceleration limit, so that no control-loop step changes
 *    a motor's speed by more than RLC_ACC_MAX * dt;
 *  - the watchdog, fed by the owner's HEARTBEAT only;
 *  - the shaft-angle tracker: an encoder/index count latched with its timestamp, or an
 *    angle integrated from bidirectional-DShot eRPM (relative: its constant drifts).
 */
#ifndef RLC_CORE_H
#define RLC_CORE_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define RLC_MAX_ROTORS 8
#define RLC_MAX_HARMONICS 16 /* ROTORLOC_PHASE_PLAN_ROTOR.beta is float[16] */
#define RLC_MAX_STORED 4     /* plan ids kept: one flying, others being uploaded */
#define RLC_NO_ROTOR 255
#define RLC_TEXT_LEN 50

/* ---- parameters -------------------------------------------------------------------- */

typedef enum {
    RLC_P_EN = 0,        /* INT32 0/1: accept plans; 0 also stops a running plan */
    RLC_P_WDOG_TMO,      /* s: owner's HEARTBEAT silent longer than this -> nominal */
    RLC_P_START_MAX,     /* s: how far ahead an activation's start may lie */
    RLC_P_HOVER_W,       /* rad/s: nominal hover shaft rate Omega */
    RLC_P_W_MAX,         /* rad/s: |Omega_c + phi_dot| bound (paper omega_max) */
    RLC_P_ACC_MAX,       /* rad/s^2: |phi_ddot| bound (paper alpha_max) */
    RLC_P_RPM_MIN,       /* rpm: motor/ESC minimum speed */
    RLC_P_RPM_MAX,       /* rpm: motor/ESC maximum speed */
    RLC_P_SLEW_MAX,      /* rpm/s: ESC slew */
    RLC_P_THR_CORR,      /* fraction: |Omega_c - Omega| / Omega */
    RLC_P_YAW_IMB,       /* fraction: peak |sum s_r w_r^2| / sum w_r^2 */
    RLC_P_PERIOD_MIN,    /* s */
    RLC_P_PERIOD_MAX,    /* s */
    RLC_P_COUNT
} rlc_param_id_t;

typedef enum { RLC_PARAM_INT32 = 6, RLC_PARAM_REAL32 = 9 } rlc_param_type_t; /* MAV_PARAM_TYPE */

/* Which way a change makes the limit weaker (refused while a plan runs). */
typedef enum { RLC_WEAKER_NONE = 0, RLC_WEAKER_UP = 1, RLC_WEAKER_DOWN = 2, RLC_WEAKER_ANY = 3 } rlc_weaker_t;

typedef struct {
    const char *name; /* <= 16 characters (MAVLink param_id) */
    rlc_param_type_t type;
    float minimum, maximum, default_value;
    rlc_weaker_t weaker;
} rlc_param_info_t;

typedef enum {
    RLC_PARAM_OK = 0,
    RLC_PARAM_UNKNOWN = 1,
    RLC_PARAM_NOT_FINITE = 2,
    RLC_PARAM_RANGE = 3,
    RLC_PARAM_WEAKENS = 4, /* would weaken a limit while a plan runs */
    RLC_PARAM_NOT_INTEGER = 5
} rlc_param_result_t;

/* ---- acknowledgements (ROTORLOC_PHASE_PLAN_ACK fields) ------------------------------ */

/* Values are the dialect's (sim/mavlink_dialect/rotorloc.xml). */
typedef enum { RLC_STAGE_UPLOAD = 0, RLC_STAGE_ACTIVATE = 1, RLC_STAGE_STOP = 2, RLC_STAGE_WATCHDOG = 3, RLC_STAGE_FINISHED = 4 } rlc_stage_t;
typedef enum { RLC_RESULT_ACCEPTED = 0, RLC_RESULT_IN_PROGRESS = 1, RLC_RESULT_REJECTED = 2 } rlc_result_t;
typedef enum {
    RLC_REASON_NONE = 0, RLC_REASON_MALFORMED = 1, RLC_REASON_NOT_FINITE = 2, RLC_REASON_INCOMPLETE = 3,
    RLC_REASON_CHECKSUM = 4, RLC_REASON_UNKNOWN_PLAN = 5, RLC_REASON_PERIOD = 6, RLC_REASON_SHAFT_RATE = 7,
    RLC_REASON_PHASE_ACCEL = 8, RLC_REASON_MOTOR_RPM_LOW = 9, RLC_REASON_MOTOR_RPM_HIGH = 10,
    RLC_REASON_MOTOR_SLEW = 11, RLC_REASON_START_TIME = 12, RLC_REASON_NOT_OWNER = 13,
    RLC_REASON_DISABLED = 14, RLC_REASON_WATCHDOG = 15, RLC_REASON_MEAN_THRUST = 16,
    RLC_REASON_YAW_BALANCE = 17, RLC_REASON_ROTOR_COUNT = 18, RLC_REASON_OTHER = 255
} rlc_reason_t;
typedef enum { RLC_STATE_NOMINAL = 0, RLC_STATE_ARMED = 1, RLC_STATE_ACTIVE = 2, RLC_STATE_WATCHDOG = 3 } rlc_state_t;

typedef struct {
    uint16_t plan_id;
    uint8_t stage, result, reason, rotor_index;
    uint8_t target_system, target_component;
    float value, limit;
    uint64_t time_usec; /* ACTIVATE accepted: the effective start in FC time; else 0 */
    char text[RLC_TEXT_LEN + 1];
} rlc_ack_t;

/* ---- plans ------------------------------------------------------------------------- */

typedef struct {
    uint16_t plan_id;
    uint8_t rotor_index, n_rotors, n_harmonics;
    float period_s;
    float beta[RLC_MAX_HARMONICS]; /* rad/s */
    float offset_rad;
} rlc_chunk_t;

typedef struct {
    uint16_t plan_id;   /* 0: slot free */
    uint8_t n_rotors, n_harmonics;
    uint8_t have;       /* bit r: rotor r's chunk stored */
    uint32_t age;       /* upload order, for eviction */
    float period_s;
    float beta[RLC_MAX_ROTORS][RLC_MAX_HARMONICS];
    float offset_rad[RLC_MAX_ROTORS];
} rlc_stored_plan_t;

/* A limit check's verdict: reason NONE = feasible. */
typedef struct {
    uint8_t reason, rotor; /* rotor = RLC_NO_ROTOR when not rotor-specific */
    double value, limit;
} rlc_violation_t;

/* ---- angle tracker ----------------------------------------------------------------- */

typedef enum { RLC_ANGLE_NONE = 0, RLC_ANGLE_ENCODER = 1, RLC_ANGLE_ERPM = 2 } rlc_angle_source_t;

typedef struct {
    uint8_t source;
    uint8_t have;            /* number of latches seen (saturates at 2) */
    uint32_t counts_per_rev; /* encoder; index pulse = 1 count per revolution */
    uint32_t last_count;
    uint64_t t_us;           /* timestamp of the last latch */
    float angle_rad;         /* [0, 2pi) at t_us */
    float rate_rad_s;
} rlc_angle_t;

/* ---- the core ---------------------------------------------------------------------- */

typedef enum { RLC_MODE_HOLD = 0, RLC_MODE_RAMP = 1, RLC_MODE_PLAN = 2, RLC_MODE_BRAKE = 3 } rlc_mode_t;

typedef struct {
    float params[RLC_P_COUNT];
    uint8_t n_rotors;
    int8_t spin[RLC_MAX_ROTORS]; /* +1 counter-clockwise, -1 clockwise */
    uint32_t control_dt_us;      /* the control loop's period (ramp margin) */

    rlc_stored_plan_t stored[RLC_MAX_STORED];
    uint32_t upload_counter;

    /* the running plan (copied at activation: uploads never touch it) */
    uint16_t plan_id;
    uint8_t owner_sys, owner_comp;
    uint32_t checksum;
    uint64_t request_start_us; /* start_time_usec as requested, for retry idempotency */
    rlc_ack_t last_activate_ack;
    uint8_t n_harmonics;
    float period_s;
    uint64_t period_ns;
    float beta[RLC_MAX_ROTORS][RLC_MAX_HARMONICS];
    float dw_hover[RLC_MAX_ROTORS]; /* Omega_c,r - Omega */

    /* command generator; psi = commanded phase relative to Omega t, wrapped to [-pi, pi) */
    uint8_t mode;
    uint8_t stop_state; /* state reported while braking: NOMINAL or WATCHDOG */
    uint64_t t_mode_us;  /* ramp: activation; plan: start; brake: brake start */
    uint64_t t_start_us; /* plan start */
    float ramp_span_s;
    float psi0[RLC_MAX_ROTORS], v0[RLC_MAX_ROTORS];    /* state at t_mode */
    float a2[RLC_MAX_ROTORS], a3[RLC_MAX_ROTORS];      /* ramp cubic */
    float psi_plan0[RLC_MAX_ROTORS];                   /* psi at the current plan cycle's start */
    uint64_t cycle_start_ns;                           /* since t_start */
    float psi[RLC_MAX_ROTORS], dw[RLC_MAX_ROTORS];     /* last rlc_step output */
    uint64_t t_last_us;

    /* supervision */
    uint64_t owner_heartbeat_us;
    uint32_t watchdog_trips;
    uint8_t event_pending;
    rlc_ack_t event;

    rlc_angle_t angle[RLC_MAX_ROTORS];
} rlc_core_t;

/* Parameter table (one row per rlc_param_id_t). */
const rlc_param_info_t *rlc_param_info(int id);
int rlc_param_count(void);
int rlc_param_find(const char *name); /* -1 if unknown */

/* Reset to defaults; spin has n_rotors entries of +-1. Returns 0, or -1 for bad arguments. */
int rlc_core_init(rlc_core_t *core, uint8_t n_rotors, const int8_t *spin, uint32_t control_dt_us);
uint32_t rlc_core_size(void);

/* PARAM_SET: the value is only stored when the result is RLC_PARAM_OK. */
rlc_param_result_t rlc_param_set(rlc_core_t *core, int id, float value, uint64_t now_us);
float rlc_param_get(const rlc_core_t *core, int id);

/* Requests; each fills *ack. sender = (system id, component id). */
void rlc_on_chunk(rlc_core_t *core, const rlc_chunk_t *chunk, uint8_t sys, uint8_t comp, rlc_ack_t *ack);
void rlc_on_activate(rlc_core_t *core, uint16_t plan_id, uint32_t checksum, uint64_t start_time_us,
                     uint8_t sys, uint8_t comp, uint64_t now_us, rlc_ack_t *ack);
void rlc_on_stop(rlc_core_t *core, uint16_t plan_id, uint8_t sys, uint8_t comp, uint64_t now_us, rlc_ack_t *ack);
void rlc_on_heartbeat(rlc_core_t *core, uint8_t sys, uint8_t comp, uint64_t now_us);

/* Supervision (call at least every control cycle or scheduler tick): the watchdog. */
void rlc_tick(rlc_core_t *core, uint64_t now_us);
/* An unsolicited ACK (watchdog, RLC_EN = 0): returns 1 and fills *ack once per event. */
int rlc_poll_event(rlc_core_t *core, rlc_ack_t *ack);

/* The control loop: speed deviation dw[r] (rad/s, add to the allocator's motor speed) and
 * commanded phase psi[r] (rad, relative to Omega t) at now_us. Times must not go back. */
void rlc_step(rlc_core_t *core, uint64_t now_us, float *dw, float *psi);
/* n steps at the times t_us[i] (not decreasing), outputs row-major (n, n_rotors): for simulators. */
void rlc_run(rlc_core_t *core, const uint64_t *t_us, uint32_t n, float *dw, float *psi);
rlc_state_t rlc_state(const rlc_core_t *core, uint64_t now_us);
/* Time since the plan's start modulo its period (s); 0 unless ACTIVE. */
float rlc_plan_time(const rlc_core_t *core, uint64_t now_us);

/* The plan check: continuous-time, sufficient conditions (see rlc_core.c). beta is
 * n_rotors rows of stride RLC_MAX_HARMONICS. */
void rlc_check_plan(const rlc_core_t *core, uint8_t n_rotors, uint8_t n_harmonics, float period_s,
                    const float *beta, const float *offset_rad, rlc_violation_t *out);
uint32_t rlc_plan_checksum(uint8_t n_rotors, uint8_t n_harmonics, float period_s,
                           const float *beta, const float *offset_rad);

/* Angle tracker. */
void rlc_angle_init(rlc_angle_t *a, rlc_angle_source_t source, uint32_t counts_per_rev);
/* An encoder/hall count latched at t_us (wraps at 2^32). */
void rlc_angle_latch_count(rlc_angle_t *a, uint64_t t_us, uint32_t count);
/* A bidirectional-DShot electrical-rpm sample at t_us: the mechanical angle is integrated
 * (trapezoid); its constant is unknown and drifts with every rpm error. */
void rlc_angle_latch_erpm(rlc_angle_t *a, uint64_t t_us, float erpm, uint8_t pole_pairs);
/* Angle in [0, 2pi) extrapolated to t_us; *valid = 0 when no latch is fresher than max_age_us. */
float rlc_angle_at(const rlc_angle_t *a, uint64_t t_us, uint32_t max_age_us, uint8_t *valid);

#ifdef __cplusplus
}
#endif
#endif
