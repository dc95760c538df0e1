//! When the states stop (stale, missing, the watchdog), the fallback brakes against the last
//! state's velocity carried forward, and the vehicle stops. The velocity-less hold it replaces
//! (`u = −f − d̂`) cancels the drift and so keeps the vehicle moving at its last velocity: through
//! an autopilot that realises the acceleration (ArduCopter's GUIDED acceleration path does),
//! that coasts outward.

use leash_contract::prelude::*;
use leash_filter::{CARRY_LIMIT_S, FilterConfig, SafetyFilter};
use nalgebra::Vector3;

const DT_NS: u64 = 20_000_000;

fn filter() -> SafetyFilter {
    let mut cfg = FilterConfig::default();
    cfg.barrier.sample_period_s = 0.02;
    cfg.solver.time_limit_us = 1_000_000;
    SafetyFilter::new(cfg).unwrap()
}

fn state(p: Vector3<f64>, v: Vector3<f64>, stamp_ns: u64, seq: u64) -> VehicleState {
    VehicleState {
        seq,
        stamp_ns,
        position_m: p.into(),
        velocity_mps: v.into(),
        tether_length_m: p.norm(),
        ..VehicleState::default()
    }
}

/// Flies a point mass that realises `u + f` (the filter's own model, no disturbance): one good
/// state moving outward at 2 m/s, then `seconds` of ticks without one, each answered by
/// `answer`. Returns how far it went after the last state and its final speed.
fn coast(
    seconds: f64,
    mut answer: impl FnMut(&mut SafetyFilter, &VehicleState, u64) -> FilteredCommand,
) -> (f64, f64) {
    let mut f = filter();
    let (mut p, mut v) = (Vector3::new(4.0, 0.0, 3.0), Vector3::new(2.0, 0.0, 0.0));
    let t0 = 1_000_000_000;
    let last = state(p, v, t0, 1);
    let nominal = NominalCommand {
        seq: 1,
        stamp_ns: t0,
        ..NominalCommand::default()
    };
    let first = f.filter(&last, &nominal);
    assert!(!first.is_fallback());
    let start = p;
    let mut now = t0;
    let mut u = Vector3::from(first.accel_mps2);
    for _ in 0..(seconds * 50.0) as usize {
        let truth = state(p, v, now, 0);
        v += (u + f.drift(&truth)) * 0.02;
        p += v * 0.02;
        now += DT_NS;
        let cmd = answer(&mut f, &last, now);
        assert!(cmd.is_fallback() && cmd.accel_mps2.iter().all(|a| a.is_finite()));
        f.note_applied(&cmd, now);
        u = Vector3::from(cmd.accel_mps2);
    }
    ((p - start).norm(), v.norm())
}

#[test]
fn without_states_the_fallback_brakes_on_the_carried_velocity_and_stops() {
    let (went, speed) = coast(3.0, |f, last, now| {
        f.fallback_stale(
            Some(last),
            &NominalCommand::default(),
            FallbackReason::StaleState,
            now,
        )
    });
    // 2 m/s against the hover ball's 5.6 m/s² of braking (proportional below 0.5 m/s).
    assert!(went < 1.0, "went {went:.2} m");
    assert!(speed < 0.05, "still at {speed:.3} m/s");
    // The hold it replaces: the same 3 s near the last velocity (only drag slows it).
    let (held, held_speed) = coast(3.0, |f, last, _| {
        let hold = VehicleState {
            velocity_mps: [f64::NAN; 3],
            ..*last
        };
        f.fallback(
            &hold,
            &NominalCommand::default(),
            FallbackReason::StaleState,
        )
    });
    assert!(
        held > 4.5 && held_speed > 1.5,
        "held: {held:.2} m at {held_speed:.2} m/s"
    );
}

#[test]
fn the_carry_restarts_from_a_new_state_and_ends_after_its_limit() {
    let mut f = filter();
    let t0 = 1_000_000_000;
    let s = state(
        Vector3::new(4.0, 0.0, 3.0),
        Vector3::new(2.0, 0.0, 0.0),
        t0,
        1,
    );
    let n = NominalCommand::default();
    let brake = f.fallback_stale(Some(&s), &n, FallbackReason::StaleState, t0 + DT_NS);
    assert!(
        brake.accel_mps2[0] < -4.0,
        "full brake north: {:?}",
        brake.accel_mps2
    );
    // A later state moving south: the carry starts over from it.
    let s2 = state(
        Vector3::new(4.0, 0.0, 3.0),
        Vector3::new(-2.0, 0.0, 0.0),
        t0 + 10 * DT_NS,
        2,
    );
    let back = f.fallback_stale(Some(&s2), &n, FallbackReason::StaleState, t0 + 11 * DT_NS);
    assert!(back.accel_mps2[0] > 4.0, "{:?}", back.accel_mps2);
    // Past the limit, the velocity is not trusted: the velocity-less hold.
    let late = t0 + 10 * DT_NS + (CARRY_LIMIT_S * 1e9) as u64 + DT_NS;
    let held = f.fallback_stale(Some(&s2), &n, FallbackReason::StaleState, late);
    let hold = VehicleState {
        velocity_mps: [f64::NAN; 3],
        ..s2
    };
    assert_eq!(
        held.accel_mps2,
        f.fallback(&hold, &n, FallbackReason::StaleState).accel_mps2
    );
    // No state ever: the hold, finite.
    let none = f.fallback_stale(None, &n, FallbackReason::Watchdog, late);
    assert!(none.accel_mps2.iter().all(|a| a.is_finite()));
    assert_eq!(none.reason(), Some(FallbackReason::Watchdog));
}
