/* A minimal autopilot in C: hover ticks at 1 kHz through the Leash daemon.
 *
 *   minimal_autopilot VEHICLE [TICKS] [--nan-at K]
 *
 * Prints one line per event: the summary of answered ticks, each fallback with its reason,
 * and "unavailable" with how long the failing call took when the daemon is gone (the autopilot
 * must then brake and hold). Exit 0 when every tick was answered, 3 when the daemon became
 * unavailable, 1 on any other error.
 *
 * Build: cc -std=c11 -I client-sdk/include minimal_autopilot.c target/release/libleash.a \
 *           -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc -o minimal_autopilot
 */
#define _POSIX_C_SOURCE 200809L
#include "leash.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s VEHICLE [TICKS] [--nan-at K]\n", argv[0]);
        return 64;
    }
    long ticks = 1000, nan_at = -1;
    for (int i = 2; i < argc; i++) {
        if (strcmp(argv[i], "--nan-at") == 0 && i + 1 < argc) {
            nan_at = atol(argv[++i]);
        } else {
            ticks = atol(argv[i]);
        }
    }
    const uint64_t deadline_us = 20000; /* 20 ms: the autopilot's budget for failing safe */
    LeashClient *client = leash_client_create(argv[1], deadline_us);
    if (client == NULL) {
        fprintf(stderr, "leash_client_create: %s\n", leash_last_error());
        return 1;
    }
    /* The default wait: spin up to 50 us for the answer, then sleep on its event. */
    if (leash_client_set_wait(client, LEASH_WAIT_MODE_HYBRID, 50) != LEASH_STATUS_OK ||
        leash_client_set_wait(client, 7, 0) != LEASH_STATUS_INVALID_ARGUMENT) {
        fprintf(stderr, "leash_client_set_wait: %s\n", leash_last_error());
        return 1;
    }
    long counts[3] = {0, 0, 0};
    int rc = 0;
    for (long k = 0; k < ticks; k++) {
        LeashVehicleState state = leash_vehicle_state_default();
        state.position_m[2] = 5.0; /* hovering 5 m above the winch */
        state.tether_length_m = 5.5;
        if (k == nan_at) {
            state.position_m[0] = NAN; /* a broken estimator */
        }
        LeashNominalCommand nominal = leash_nominal_command_default();
        nominal.accel_mps2[0] = 0.2;
        LeashFilteredCommand out;
        double t0 = now_s();
        LeashStatus status = leash_client_filter(client, &state, &nominal, &out, deadline_us);
        double took_us = (now_s() - t0) * 1e6;
        if (status == LEASH_STATUS_DAEMON_UNAVAILABLE) {
            printf("unavailable at tick %ld after %.0f us (deadline %llu us)\n", k, took_us,
                   (unsigned long long)deadline_us);
            rc = 3; /* brake and hold here */
            break;
        }
        if (status != LEASH_STATUS_OK) {
            fprintf(stderr, "leash_client_filter: %d %s\n", (int)status, leash_last_error());
            rc = 1;
            break;
        }
        if (!isfinite(out.accel_mps2[0]) || !isfinite(out.accel_mps2[1]) ||
            !isfinite(out.accel_mps2[2])) {
            fprintf(stderr, "non-finite command\n");
            rc = 1;
            break;
        }
        if (out.status <= 2) {
            counts[out.status]++;
        }
        if (out.status == LEASH_COMMAND_STATUS_FALLBACK) {
            printf("fallback at tick %ld reason %d\n", k, (int)out.reason);
        }
        struct timespec period = {0, 1000000};
        nanosleep(&period, NULL);
    }
    printf("answered passthrough=%ld modified=%ld fallback=%ld\n", counts[0], counts[1], counts[2]);
    leash_client_destroy(client);
    return rc;
}
