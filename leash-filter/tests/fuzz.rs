//! Fuzzing the filter with arbitrary f64 bit patterns in every field of the state and the
//! nominal command: no panic, finite output, and every constraint holds whenever the outcome
//! is Passthrough or Modified.
//!
//! `cargo test` runs 20 000 cases; the long run is behind a variable:
//! `LEASH_FUZZ_CASES=1000000 cargo test -p filter-daemon --test fuzz`.

use leash_contract::prelude::*;
use leash_filter::barrier::LinearRow;
use leash_filter::qp::{ROW_SPEED, ROW_TENSION};
use leash_filter::{FilterConfig, SafetyFilter};
use nalgebra::Vector3;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

/// Bit patterns biased toward the interesting ones: special values, tiny and huge magnitudes,
/// and plausible physical values, besides uniformly random bits.
fn field() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<u64>().prop_map(f64::from_bits),
        prop::sample::select(vec![
            0.0,
            -0.0,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            f64::from_bits(1),
            1e308,
            -1e308,
            1e-308
        ]),
        -50.0..50.0f64,
    ]
}

#[test]
fn arbitrary_bit_patterns_never_break_the_filter() {
    let cases: u32 = std::env::var("LEASH_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    // TestRunner::run takes an Fn; the filter workspace is reused across cases.
    let filter = std::cell::RefCell::new(SafetyFilter::new(FilterConfig::default()).unwrap());
    let strategy = (
        prop::collection::vec(field(), 14),
        prop::collection::vec(field(), 5),
    );
    runner
        .run(&strategy, |(s, n)| {
            let state = VehicleState {
                position_m: [s[0], s[1], s[2]],
                velocity_mps: [s[3], s[4], s[5]],
                attitude_rad: [s[6], s[7], s[8]],
                body_rates_radps: [s[9], s[10], s[11]],
                tether_length_m: s[12],
                tether_tension_n: s[13],
                ..VehicleState::default()
            };
            let nominal = NominalCommand {
                accel_mps2: [n[0], n[1], n[2]],
                yaw_rad: n[3],
                winch_torque_nm: n[4],
                ..NominalCommand::default()
            };
            let mut filter = filter.borrow_mut();
            let out = filter.filter(&state, &nominal);
            let numbers = out.accel_mps2.iter().chain([
                &out.yaw_rad,
                &out.winch_torque_nm,
                &out.tether_barrier_m2,
                &out.ground_barrier_m,
                &out.tether_curve_m2ps,
            ]);
            prop_assert!(numbers.into_iter().all(|v| v.is_finite()), "{out:?}");
            prop_assert!(out.status().is_some() && out.reason().is_some());
            if !out.is_fallback() {
                let violation = violation_of_kept_rows(&filter, &state, &nominal, &out);
                prop_assert!(
                    violation <= 1e-6,
                    "violation {violation} for {state:?} {nominal:?}"
                );
            }
            Ok(())
        })
        .unwrap();
}

/// The largest violation of `out` over the rows the filter kept: all of them, but the speed
/// row where the answer says it was dropped (flagged `SPEED_RELAXED`) and the tension row where
/// it says that row took the estimate as measured (`TENSION_RELAXED`, not checked here): robust,
/// the rows had no solution, and neither outranks the tether and the ground.
fn violation_of_kept_rows(
    filter: &SafetyFilter,
    state: &VehicleState,
    nominal: &NominalCommand,
    out: &FilteredCommand,
) -> f64 {
    let mut problem = filter.problem(state, nominal);
    if out.flags & command_flags::SPEED_RELAXED != 0 {
        problem.rows[ROW_SPEED] = LinearRow::SLACK;
    }
    if out.flags & command_flags::TENSION_RELAXED != 0 {
        problem.rows[ROW_TENSION] = LinearRow::SLACK;
    }
    problem.max_violation(&Vector3::from(out.accel_mps2), filter.cones())
}

/// A case the fuzz found: 48.5 m out, 17.9 m/s back toward the winch, where no command slows
/// the vehicle to the speed limit within the cones. The speed row is dropped and flagged, the
/// tether, ground and thrust rows hold, and the command passes through.
#[test]
fn a_fast_return_from_far_outside_drops_only_the_speed_row() {
    let mut cfg = FilterConfig::default();
    // Wall time is for the benchmarks: on a loaded machine the first (cold) Clarabel solve of
    // a test build took 4.2 ms, past the default limit, and the answer was a fallback.
    cfg.solver.time_limit_us = 1_000_000;
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let state = VehicleState {
        position_m: [0.0, 48.496201281835994, 4.770755853558003],
        velocity_mps: [0.0, -17.858098596070345, 0.0],
        ..VehicleState::default()
    };
    let nominal = NominalCommand::default();
    let out = filter.filter(&state, &nominal);
    assert!(!out.is_fallback(), "{out:?}");
    assert_ne!(out.flags & command_flags::SPEED_RELAXED, 0, "{out:?}");
    let all_rows = filter
        .problem(&state, &nominal)
        .max_violation(&Vector3::from(out.accel_mps2), filter.cones());
    assert!(all_rows > 1.0, "the speed row is violated: {all_rows}");
    let kept = violation_of_kept_rows(&filter, &state, &nominal, &out);
    assert!(kept <= 1e-6, "the kept rows hold: {kept}");
}
