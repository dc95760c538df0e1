//! NaN, ±Inf and 1e308 in every field of the state and of the nominal command give a flagged
//! fallback with the right reason and a finite command inside the input limits.

use leash_contract::prelude::*;
use leash_filter::{FilterConfig, FilterOutcome, SafetyFilter};
use nalgebra::Vector3;

fn good_state() -> VehicleState {
    VehicleState {
        position_m: [5.0, -3.0, 6.0],
        velocity_mps: [1.0, 0.5, -0.2],
        attitude_rad: [0.1, -0.1, 0.3],
        body_rates_radps: [0.01, 0.02, 0.03],
        tether_length_m: 8.5,
        tether_tension_n: 0.5,
        flags: state_flags::ACCEL_VALID | state_flags::TETHER_RATE_VALID,
        accel_mps2: [0.1, -0.2, 0.05],
        tether_rate_mps: 0.2,
        ..VehicleState::default()
    }
}

fn good_nominal() -> NominalCommand {
    NominalCommand {
        accel_mps2: [1.0, 0.0, 0.5],
        yaw_rad: 0.3,
        winch_torque_nm: 0.1,
        ..NominalCommand::default()
    }
}

/// Mutable references to every f64 field of a state, by name.
fn state_fields(s: &mut VehicleState) -> Vec<(&'static str, &mut f64)> {
    let [px, py, pz] = &mut s.position_m;
    let [vx, vy, vz] = &mut s.velocity_mps;
    let [r, p, y] = &mut s.attitude_rad;
    let [wr, wp, wy] = &mut s.body_rates_radps;
    let [ax, ay, az] = &mut s.accel_mps2;
    vec![
        ("ax", ax),
        ("ay", ay),
        ("az", az),
        ("px", px),
        ("py", py),
        ("pz", pz),
        ("vx", vx),
        ("vy", vy),
        ("vz", vz),
        ("roll", r),
        ("pitch", p),
        ("yaw", y),
        ("roll_rate", wr),
        ("pitch_rate", wp),
        ("yaw_rate", wy),
        ("tether_length", &mut s.tether_length_m),
        ("tether_tension", &mut s.tether_tension_n),
        ("tether_rate", &mut s.tether_rate_mps),
    ]
}

fn nominal_fields(n: &mut NominalCommand) -> Vec<(&'static str, &mut f64)> {
    let [ax, ay, az] = &mut n.accel_mps2;
    vec![
        ("ax", ax),
        ("ay", ay),
        ("az", az),
        ("yaw", &mut n.yaw_rad),
        ("winch", &mut n.winch_torque_nm),
    ]
}

fn assert_safe_fallback(
    f: &SafetyFilter,
    out: &FilteredCommand,
    expected: FallbackReason,
    what: &str,
) {
    assert_eq!(
        FilterOutcome::of(out),
        FilterOutcome::Fallback(expected),
        "{what}"
    );
    let all = out.accel_mps2.iter().chain([
        &out.yaw_rad,
        &out.winch_torque_nm,
        &out.tether_barrier_m2,
        &out.ground_barrier_m,
        &out.tether_curve_m2ps,
    ]);
    assert!(
        all.into_iter().all(|v| v.is_finite()),
        "{what}: non-finite output {out:?}"
    );
    let u = Vector3::from(out.accel_mps2);
    assert!(
        f.cones().thrust_residual(&u) <= 0.0 && f.cones().tilt_residual(&u) <= 0.0,
        "{what}: fallback outside the limits"
    );
}

#[test]
fn every_state_field_is_checked() {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    for (value, expected) in [
        (f64::NAN, FallbackReason::NonFiniteState),
        (f64::INFINITY, FallbackReason::NonFiniteState),
        (f64::NEG_INFINITY, FallbackReason::NonFiniteState),
        (1e308, FallbackReason::StateOutOfEnvelope),
    ] {
        let n_fields = state_fields(&mut good_state()).len();
        for i in 0..n_fields {
            let mut s = good_state();
            let mut fields = state_fields(&mut s);
            let name = fields[i].0;
            *fields[i].1 = value;
            let out = f.filter(&s, &good_nominal());
            assert_safe_fallback(&f, &out, expected, &format!("state.{name} = {value}"));
        }
    }
}

#[test]
fn a_measured_acceleration_counts_only_when_flagged_valid() {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    // Absence is the clear flag, never NaN: a NaN there without the flag is ignored.
    let s = VehicleState {
        flags: 0,
        accel_mps2: [f64::NAN; 3],
        ..good_state()
    };
    let out = f.filter(&s, &good_nominal());
    assert!(!out.is_fallback(), "{out:?}");
    // A flag bit this contract does not define: the sender speaks another contract.
    let s = VehicleState {
        flags: 1 << 7,
        ..good_state()
    };
    let out = f.filter(&s, &good_nominal());
    assert_safe_fallback(
        &f,
        &out,
        FallbackReason::ContractMismatch,
        "unknown state flag",
    );
}

#[test]
fn every_nominal_field_is_checked() {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    for (value, expected) in [
        (f64::NAN, FallbackReason::NonFiniteNominal),
        (f64::INFINITY, FallbackReason::NonFiniteNominal),
        (f64::NEG_INFINITY, FallbackReason::NonFiniteNominal),
        (1e308, FallbackReason::NominalOutOfRange),
        (-1e308, FallbackReason::NominalOutOfRange),
    ] {
        for i in 0..5 {
            let mut n = good_nominal();
            let mut fields = nominal_fields(&mut n);
            let name = fields[i].0;
            *fields[i].1 = value;
            let out = f.filter(&good_state(), &n);
            assert_safe_fallback(&f, &out, expected, &format!("nominal.{name} = {value}"));
        }
    }
}

#[test]
fn negative_tether_length_has_its_own_reason() {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    for len in [-1e-9, -1.0, -1e308] {
        let s = VehicleState {
            tether_length_m: len,
            ..good_state()
        };
        let out = f.filter(&s, &good_nominal());
        assert_safe_fallback(
            &f,
            &out,
            FallbackReason::NegativeTetherLength,
            &format!("length {len}"),
        );
    }
}

#[test]
fn negative_tension_and_wrong_contract_are_rejected() {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    let s = VehicleState {
        tether_tension_n: -5.0,
        ..good_state()
    };
    let out = f.filter(&s, &good_nominal());
    assert_safe_fallback(&f, &out, FallbackReason::StateOutOfEnvelope, "tension -5");
    let s = VehicleState {
        contract_version: 99,
        ..good_state()
    };
    let out = f.filter(&s, &good_nominal());
    assert_safe_fallback(
        &f,
        &out,
        FallbackReason::ContractMismatch,
        "state version 99",
    );
    let n = NominalCommand {
        contract_version: 0,
        ..good_nominal()
    };
    let out = f.filter(&good_state(), &n);
    assert_safe_fallback(
        &f,
        &out,
        FallbackReason::ContractMismatch,
        "nominal version 0",
    );
}

#[test]
fn fallback_brakes_against_the_velocity_and_holds_yaw() {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    let s = good_state();
    let n = NominalCommand {
        accel_mps2: [f64::NAN, 0.0, 0.0],
        ..good_nominal()
    };
    let out = f.filter(&s, &n);
    let u = Vector3::from(out.accel_mps2);
    let v = Vector3::from(s.velocity_mps);
    assert!(u.dot(&v) < 0.0, "fallback must decelerate");
    // Above 0.5 m/s it brakes at the guaranteed ball's radius in the world: the tether's pull
    // (the modelled drift) is cancelled, and nothing is learned yet.
    let ball = f.gains().hover_ball_mps2;
    assert_eq!(f.observer().estimate(), Vector3::zeros());
    let world = u + f.drift(&s);
    assert!(u.norm() <= ball + 1e-9, "{u} outside the ball {ball}");
    assert!(
        (world + v.normalize() * ball).norm() < 1e-9,
        "full braking in the world: {world}"
    );
    assert_eq!(out.yaw_rad, s.attitude_rad[2]);
    assert_eq!(out.winch_torque_nm, 0.0);
    // Inputs are echoed so the autopilot can tell which sample was rejected.
    assert_eq!((out.state_seq, out.nominal_seq), (s.seq, n.seq));
}

#[test]
fn infeasible_state_gives_a_flagged_braking_command() {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    // Beyond the sphere and racing outward: no input within the limits can satisfy the barrier.
    let s = VehicleState {
        position_m: [20.0, 0.0, 5.0],
        velocity_mps: [10.0, 0.0, 0.0],
        ..good_state()
    };
    let out = f.filter(&s, &good_nominal());
    assert_safe_fallback(
        &f,
        &out,
        FallbackReason::OutsideEnvelope,
        "outside and outbound",
    );
    assert!(out.flags & command_flags::MAX_BRAKE != 0, "{out:?}");
    // The most the cones allow against the tether gradient (9.4 m/s² at this elevation), far
    // more than the guaranteed ball the plain fallback brakes within.
    let t_hat = Vector3::new(20.0, 0.0, 5.0).normalize();
    let u = Vector3::from(out.accel_mps2);
    let best = f.input_set().support(&-t_hat);
    assert!((-t_hat.dot(&u) - best).abs() < 1e-6, "{u} against {best}");
    assert!(best > 1.5 * f.gains().hover_ball_mps2, "{best}");
}

/// A filter that has watched the vehicle sink at 1 m/s² under hover commands (a heavier
/// vehicle than configured), at rest 5 m up.
fn filter_that_learned_a_sinking_vehicle() -> (SafetyFilter, VehicleState) {
    let mut f = SafetyFilter::new(FilterConfig::default()).unwrap();
    let mut s = VehicleState {
        position_m: [2.0, 1.0, 5.0],
        velocity_mps: [0.0; 3],
        tether_length_m: 6.0,
        tether_tension_n: 0.0,
        flags: state_flags::ACCEL_VALID,
        accel_mps2: [0.0, 0.0, -1.0],
        ..VehicleState::default()
    };
    let hover = NominalCommand {
        accel_mps2: [0.0; 3],
        ..NominalCommand::default()
    };
    for k in 1..=200u64 {
        s.seq = k;
        s.stamp_ns = k * 20_000_000;
        let n = NominalCommand {
            seq: k,
            stamp_ns: s.stamp_ns,
            ..hover
        };
        let out = f.filter(&s, &n);
        assert!(
            matches!(
                FilterOutcome::of(&out),
                FilterOutcome::Passthrough | FilterOutcome::Modified
            ),
            "{out:?}"
        );
    }
    // What it learned and what it models (the tether's weight) add up to what it saw.
    let d = f.observer().estimate() + f.drift(&s);
    assert!(
        (d - Vector3::new(0.0, 0.0, -1.0)).norm() < 0.05,
        "learned {d}"
    );
    assert!(
        f.observer().estimate().norm() > 0.5,
        "{}",
        f.observer().estimate()
    );
    (f, s)
}

#[test]
fn fallback_holds_in_the_world_by_cancelling_the_learned_disturbance() {
    let (mut f, s) = filter_that_learned_a_sinking_vehicle();
    let ball = f.gains().hover_ball_mps2;
    // A bad nominal at rest: the fallback holds, which for this vehicle is 1 m/s² up.
    let bad = NominalCommand {
        accel_mps2: [f64::NAN, 0.0, 0.0],
        seq: 1000,
        stamp_ns: s.stamp_ns + 20_000_000,
        ..NominalCommand::default()
    };
    let out = f.filter(&s, &bad);
    assert_eq!(
        FilterOutcome::of(&out),
        FilterOutcome::Fallback(FallbackReason::NonFiniteNominal)
    );
    let u = Vector3::from(out.accel_mps2);
    assert!(
        (u - Vector3::new(0.0, 0.0, 1.0)).norm() < 0.05,
        "hold in the world: {u}"
    );
    // Without a velocity (the daemon's stale-state hold) it is the same hold.
    let held = f.fallback(
        &VehicleState {
            velocity_mps: [f64::NAN; 3],
            ..s
        },
        &bad,
        FallbackReason::StaleState,
    );
    assert_eq!(held.accel_mps2, out.accel_mps2);
    // Falling fast: full braking in the world, scaled into the guaranteed ball.
    let falling = VehicleState {
        velocity_mps: [0.0, 0.0, -3.0],
        ..s
    };
    let brake = Vector3::from(
        f.fallback(&falling, &bad, FallbackReason::StaleState)
            .accel_mps2,
    );
    assert!(
        (brake.norm() - ball).abs() < 1e-9,
        "{brake} against the ball {ball}"
    );
    assert!(
        brake.x.abs() < 1e-9 && brake.y.abs() < 1e-9 && brake.z > 0.0,
        "{brake}"
    );
}
