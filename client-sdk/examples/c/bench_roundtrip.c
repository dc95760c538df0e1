/* Round-trip latency of the C API: N hover round trips (after 2000 of warm-up), free-running
 * or at RATE_HZ, each latency printed in ns on its own line. leash-bench runs it beside the
 * Rust and Python clients.
 *
 *   bench_roundtrip VEHICLE N [RATE_HZ]
 */
#define _POSIX_C_SOURCE 200809L
#include "leash.h"

#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s VEHICLE N [RATE_HZ]\n", argv[0]);
        return 64;
    }
    long n = atol(argv[2]);
    double rate = argc > 3 ? atof(argv[3]) : 0.0;
    LeashClient *c = leash_client_create(argv[1], 50000);
    if (c == NULL) {
        fprintf(stderr, "%s\n", leash_last_error());
        return 1;
    }
    uint64_t period = rate > 0.0 ? (uint64_t)(1e9 / rate) : 0, next = now_ns();
    for (long k = -2000; k < n; k++) {
        LeashVehicleState s = leash_vehicle_state_default();
        s.position_m[2] = 5.0;
        s.tether_length_m = 5.5;
        LeashNominalCommand nom = leash_nominal_command_default();
        LeashFilteredCommand out;
        if (period > 0) {
            next += period;
            while (now_ns() < next) {
                struct timespec ts = {0, 50000};
                if (next - now_ns() > 100000) nanosleep(&ts, NULL);
            }
        }
        uint64_t t0 = now_ns();
        LeashStatus st = leash_client_filter(c, &s, &nom, &out, 50000);
        uint64_t dt = now_ns() - t0;
        if (st != LEASH_STATUS_OK) {
            fprintf(stderr, "round trip %ld: status %d %s\n", k, (int)st, leash_last_error());
            return 1;
        }
        if (k >= 0) printf("%llu\n", (unsigned long long)dt);
    }
    leash_client_destroy(c);
    return 0;
}
