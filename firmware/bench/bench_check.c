/* Host benchmark of the core's worst cases (R = 4, K = 16): the plan check, a full
 * activation (chunks, CRC, check, ramp) and one control-loop step. Run by
 * benchmarks/bench_firmware_core.py; prints "name ns_per_call" lines. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "rlc_core.h"

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec * 1e9 + ts.tv_nsec;
}

int main(void) {
    static const int8_t spin[4] = {-1, 1, 1, -1};
    static rlc_core_t core;
    rlc_core_init(&core, 4, spin, 1000);
    float beta[4][RLC_MAX_HARMONICS], offset[4] = {0.1f, 0.2f, 0.3f, 0.4f};
    for (int r = 0; r < 4; r++)
        for (int k = 0; k < RLC_MAX_HARMONICS; k++) beta[r][k] = 0.05f * (float)((r * 7 + k * 3) % 5 - 2);
    rlc_violation_t v;
    volatile int sink = 0;
    const int n = 200000;
    double t0 = now_ns();
    for (int i = 0; i < n; i++) {
        beta[0][0] = 0.01f * (float)(i & 7); /* defeat hoisting */
        rlc_check_plan(&core, 4, 16, 0.34f, &beta[0][0], offset, &v);
        sink += v.reason;
    }
    printf("check_plan %.1f\n", (now_ns() - t0) / n);
    uint32_t crc = 0;
    t0 = now_ns();
    for (int i = 0; i < n; i++) crc += rlc_plan_checksum(4, 16, 0.34f + (float)(i & 1), &beta[0][0], offset);
    printf("checksum %.1f\n", (now_ns() - t0) / n);
    rlc_chunk_t c;
    rlc_ack_t ack;
    const int m = 20000;
    double total = 0;
    for (int i = 0; i < m; i++) {
        uint16_t id = (uint16_t)(1 + (i % 1000));
        for (int r = 0; r < 4; r++) {
            memset(&c, 0, sizeof c);
            c.plan_id = id, c.rotor_index = (uint8_t)r, c.n_rotors = 4, c.n_harmonics = 16, c.period_s = 0.34f;
            memcpy(c.beta, beta[r], sizeof c.beta);
            c.offset_rad = offset[r];
            rlc_on_chunk(&core, &c, 1, 191, &ack);
        }
        uint32_t sum = rlc_plan_checksum(4, 16, 0.34f, &beta[0][0], offset);
        t0 = now_ns();
        rlc_on_activate(&core, id, sum, 0, 1, 191, (uint64_t)i * 1000000u, &ack);
        total += now_ns() - t0;
        sink += ack.result;
    }
    printf("activate %.1f\n", total / m);
    float dw[4], psi[4];
    t0 = now_ns();
    for (int i = 0; i < n; i++) rlc_step(&core, (uint64_t)m * 1000000u + (uint64_t)i * 1000u, dw, psi);
    printf("step %.1f\n", (now_ns() - t0) / n);
    return (sink == -1) + (crc == 1);
}
