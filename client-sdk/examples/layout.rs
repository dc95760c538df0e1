//! Prints the wire layout of every contract struct as JSON (size, alignment, and each field's
//! offset and size), for the Python and C mirrors' layout tests:
//! `cargo run -q -p client-sdk --example layout > layout.json`.

use client_sdk::contract::{
    Diagnostics, FilteredCommand, LatencySummary, NominalCommand, VehicleState,
};
use std::mem::{align_of, offset_of, size_of};

macro_rules! layout {
    ($t:ty { $($f:ident),* $(,)? }) => {{
        let fields: Vec<String> = vec![$({
            let z = <$t>::default();
            let size = std::mem::size_of_val(&z.$f);
            format!(
                "{{\"name\": \"{}\", \"offset\": {}, \"size\": {}}}",
                stringify!($f),
                offset_of!($t, $f),
                size
            )
        }),*];
        format!(
            "\"{}\": {{\"size\": {}, \"align\": {}, \"fields\": [{}]}}",
            stringify!($t),
            size_of::<$t>(),
            align_of::<$t>(),
            fields.join(", ")
        )
    }};
}

fn main() {
    let structs = [
        layout!(VehicleState {
            contract_version,
            flags,
            seq,
            stamp_ns,
            position_m,
            velocity_mps,
            attitude_rad,
            body_rates_radps,
            tether_length_m,
            tether_tension_n,
            accel_mps2,
            tether_rate_mps,
        }),
        layout!(NominalCommand {
            contract_version,
            flags,
            seq,
            stamp_ns,
            accel_mps2,
            yaw_rad,
            winch_torque_nm,
        }),
        layout!(FilteredCommand {
            contract_version,
            status,
            reason,
            flags,
            seq,
            stamp_ns,
            state_seq,
            state_stamp_ns,
            nominal_seq,
            nominal_stamp_ns,
            accel_mps2,
            yaw_rad,
            winch_torque_nm,
            active_constraints,
            tether_barrier_m2,
            ground_barrier_m,
            tether_curve_m2ps,
            solve_ns,
            iterations,
            reserved2,
            disturbance_mps2,
            observer_error_mps2,
            command_period_s,
        }),
        layout!(LatencySummary {
            count,
            p50_ns,
            p99_ns,
            p999_ns,
            max_ns
        }),
        layout!(Diagnostics {
            contract_version,
            daemon_state,
            wait_mode,
            reserved,
            seq,
            stamp_ns,
            uptime_ns,
            ticks,
            passthrough,
            modified,
            fallback,
            fallback_by_reason,
            deadline_misses,
            rejected_samples,
            solve,
            tick,
            end_to_end,
            bound_exceeded,
            max_brake,
            command_period_s,
            margin_m,
            disturbance_mps2,
            learned_period_s,
            arrival_jitter_s,
            spin_hits,
            spin_misses,
            spin_preempted,
            wait_degradations,
            spin_ns,
            speed_relaxed,
            tension_relaxed,
        }),
    ];
    println!("{{{}}}", structs.join(", "));
}
