// A minimal autopilot in C++: the C example's loop behind a small RAII wrapper.
//
//   minimal_autopilot_cpp VEHICLE [TICKS] [--nan-at K]
//
// Same output and exit codes as examples/c/minimal_autopilot.c.
//
// Build (one line): c++ -std=c++17 -I client-sdk/include minimal_autopilot.cpp
//   target/release/libleash.a -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc
#include "leash.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#include <thread>

namespace leash {

// Owns a LeashClient; filter() returns the status and fills `out` on success.
class Client {
  public:
    Client(const std::string &vehicle, std::chrono::microseconds deadline)
        : deadline_(deadline), raw_(leash_client_create(vehicle.c_str(), deadline.count())) {
        if (raw_ == nullptr) {
            throw std::runtime_error(std::string("leash_client_create: ") + leash_last_error());
        }
    }
    ~Client() { leash_client_destroy(raw_); }
    Client(const Client &) = delete;
    Client &operator=(const Client &) = delete;

    LeashStatus filter(const LeashVehicleState &state, const LeashNominalCommand &nominal,
                       LeashFilteredCommand &out) {
        return leash_client_filter(raw_, &state, &nominal, &out, deadline_.count());
    }
    std::chrono::microseconds deadline() const { return deadline_; }

  private:
    std::chrono::microseconds deadline_;
    LeashClient *raw_;
};

}  // namespace leash

int main(int argc, char **argv) {
    if (argc < 2) {
        std::fprintf(stderr, "usage: %s VEHICLE [TICKS] [--nan-at K]\n", argv[0]);
        return 64;
    }
    long ticks = 1000, nan_at = -1;
    for (int i = 2; i < argc; i++) {
        if (std::strcmp(argv[i], "--nan-at") == 0 && i + 1 < argc) {
            nan_at = std::atol(argv[++i]);
        } else {
            ticks = std::atol(argv[i]);
        }
    }
    try {
        leash::Client client(argv[1], std::chrono::milliseconds(20));
        long counts[3] = {0, 0, 0};
        for (long k = 0; k < ticks; k++) {
            LeashVehicleState state = leash_vehicle_state_default();
            state.position_m[2] = 5.0;
            state.tether_length_m = 5.5;
            if (k == nan_at) {
                state.position_m[0] = std::numeric_limits<double>::quiet_NaN();
            }
            LeashNominalCommand nominal = leash_nominal_command_default();
            nominal.accel_mps2[0] = 0.2;
            LeashFilteredCommand out{};
            auto t0 = std::chrono::steady_clock::now();
            LeashStatus status = client.filter(state, nominal, out);
            double took_us = std::chrono::duration<double, std::micro>(
                                 std::chrono::steady_clock::now() - t0)
                                 .count();
            if (status == LEASH_STATUS_DAEMON_UNAVAILABLE) {
                std::printf("unavailable at tick %ld after %.0f us (deadline %lld us)\n", k, took_us,
                            static_cast<long long>(client.deadline().count()));
                std::printf("answered passthrough=%ld modified=%ld fallback=%ld\n", counts[0],
                            counts[1], counts[2]);
                return 3;
            }
            if (status != LEASH_STATUS_OK) {
                std::fprintf(stderr, "leash_client_filter: %d %s\n", static_cast<int>(status),
                             leash_last_error());
                return 1;
            }
            for (double a : out.accel_mps2) {
                if (!std::isfinite(a)) {
                    std::fprintf(stderr, "non-finite command\n");
                    return 1;
                }
            }
            if (out.status <= 2) {
                counts[out.status]++;
            }
            if (out.status == LEASH_COMMAND_STATUS_FALLBACK) {
                std::printf("fallback at tick %ld reason %d\n", k, static_cast<int>(out.reason));
            }
            std::this_thread::sleep_for(std::chrono::milliseconds(1));
        }
        std::printf("answered passthrough=%ld modified=%ld fallback=%ld\n", counts[0], counts[1],
                    counts[2]);
    } catch (const std::exception &e) {
        std::fprintf(stderr, "%s\n", e.what());
        return 1;
    }
    return 0;
}
