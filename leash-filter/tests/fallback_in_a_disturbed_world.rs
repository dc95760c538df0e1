//! Fallbacks in a world the model does not describe. A point mass at the MAVLink rate (20 ms),
//! 10 % heavier than configured and in a wind, is flown along a horizontal line that runs out of
//! the tether's reach, with a first-order inner-loop lag. Some states are refused as the daemon
//! refuses a stale one (one in two, two in three, three in four, five in a row of ten): a hold
//! fallback (no velocity) that the vehicle flies for a period, noted as applied at its time.
//! The vehicle must stay inside L_max, above the ground barrier's z_min, and still fly out to
//! the sphere. A hold that cancels only the model (`u = 0`) lets it sink at the disturbance's
//! 1 m/s² (below z_min); an observer that takes the hold for the whole interval learns a wrong
//! disturbance and holds it back near 9 m.

use leash_contract::prelude::*;
use leash_filter::{FilterConfig, SafetyFilter};
use nalgebra::Vector3;

const DT_S: f64 = 0.001;
const PERIOD_STEPS: usize = 20;
const LAG_S: f64 = 0.03;
const L_MAX_M: f64 = 13.0;

struct Flight {
    max_radius_m: f64,
    min_z_m: f64,
    fallbacks: usize,
    filtered: usize,
}

fn fly(refused: u64, of: u64) -> Flight {
    let mut cfg = FilterConfig::default();
    cfg.barrier.l_max_m = L_MAX_M;
    cfg.barrier.sample_period_s = PERIOD_STEPS as f64 * DT_S;
    cfg.solver.time_limit_us = 1_000_000;
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let cfg = filter.config().clone();
    let m = cfg.vehicle.mass_kg;
    let drag = Vector3::from(cfg.vehicle.drag_coeff_nspm);
    // Within the declared bounds: 10 % more mass (its weight not carried by the model's hover)
    // and a steady wind's push, 1.05 m/s² in all.
    let d = Vector3::new(0.25, 0.15, -0.981);
    let (start, dir) = (
        Vector3::new(0.0, 0.0, 3.0),
        Vector3::new(1.0, 0.3, 0.0).normalize(),
    );
    let (mut p, mut v, mut a_real) = (start, Vector3::zeros(), Vector3::zeros());
    let mut u = Vector3::zeros();
    let mut flight = Flight {
        max_radius_m: 0.0,
        min_z_m: f64::INFINITY,
        fallbacks: 0,
        filtered: 0,
    };
    for k in 0..(25.0 / DT_S) as usize {
        let t = k as f64 * DT_S;
        if k % PERIOD_STEPS == 0 {
            let tick = (k / PERIOD_STEPS) as u64 + 1;
            let stamp_ns = 1_000_000 + (t * 1e9) as u64;
            // The offboard application's position and velocity setpoint, through a PX4-like
            // outer loop (P on position, P on velocity), as the bridge computes the nominal.
            let (r, r_dot) = (start + dir * (2.0 * t), dir * 2.0);
            let mut v_des = (r - p) * 0.95 + r_dot;
            if v_des.norm() > 12.0 {
                v_des *= 12.0 / v_des.norm();
            }
            let mut u_nom = (v_des - v) * 1.8;
            if u_nom.norm() > 5.0 {
                u_nom *= 5.0 / u_nom.norm();
            }
            let state = VehicleState {
                seq: tick,
                stamp_ns,
                position_m: p.into(),
                velocity_mps: v.into(),
                tether_length_m: p.norm(),
                ..Default::default()
            };
            let nominal = NominalCommand {
                seq: tick,
                stamp_ns,
                accel_mps2: u_nom.into(),
                ..Default::default()
            };
            let out = if tick % of < refused {
                let hold = VehicleState {
                    velocity_mps: [f64::NAN; 3],
                    ..state
                };
                let out = filter.fallback(&hold, &nominal, FallbackReason::StaleState);
                filter.note_applied(&out, stamp_ns);
                flight.fallbacks += 1;
                out
            } else {
                // Past a braking curve (a long hold at speed) the answer is the flagged
                // maximum brake: part of the design, counted, not refused.
                let out = filter.filter(&state, &nominal);
                flight.filtered += 1;
                out
            };
            u = Vector3::from(out.accel_mps2);
            assert!(u.iter().all(|x| x.is_finite()));
        }
        a_real += (u - a_real) * (DT_S / LAG_S);
        let a = a_real - drag.component_mul(&v) / m + d;
        v += a * DT_S;
        p += v * DT_S;
        flight.max_radius_m = flight.max_radius_m.max(p.norm());
        flight.min_z_m = flight.min_z_m.min(p.z);
    }
    flight
}

#[test]
fn refused_states_hold_the_vehicle_in_the_world() {
    for (refused, of) in [(1, 2), (2, 3), (3, 4), (5, 10)] {
        let f = fly(refused, of);
        let z_min = FilterConfig::default().barrier.ground_z_min_m;
        let which = format!("{refused} of every {of} states refused");
        eprintln!(
            "{which}: max r {} min z {} fb {} ok {}",
            f.max_radius_m, f.min_z_m, f.fallbacks, f.filtered
        );
        assert!(f.fallbacks > 300 && f.filtered > 100, "{which}");
        assert!(f.max_radius_m < L_MAX_M, "{which}: {} m", f.max_radius_m);
        assert!(
            f.min_z_m > z_min,
            "{which}: {} m, below the ground barrier's {z_min} m",
            f.min_z_m
        );
        // It flew out to the sphere rather than being held back by a wrong estimate.
        assert!(
            f.max_radius_m > 0.9 * L_MAX_M,
            "{which}: {} m",
            f.max_radius_m
        );
    }
}
