//! Closed loop on a point mass, in-process, with the input limits and a first-order inner-loop
//! lag between the commanded and the realised acceleration: the paper's three scenarios.

use leash_contract::prelude::*;
use leash_filter::{FilterConfig, FilterOutcome, SafetyFilter};
use nalgebra::Vector3;

const DT_S: f64 = 0.001;
/// Time constant of the simulated inner loop, s (inside the configured 50 ms lag margin).
const LAG_S: f64 = 0.03;
const L_MAX_M: f64 = 13.0;

/// Cascaded P–PD position controller with a speed limit, as an autopilot would fly: it knows
/// nothing of the tether.
fn nominal(
    p: &Vector3<f64>,
    v: &Vector3<f64>,
    r: &Vector3<f64>,
    r_dot: &Vector3<f64>,
) -> Vector3<f64> {
    let mut v_des = (r - p) * 1.2 + r_dot;
    if v_des.norm() > 3.0 {
        v_des *= 3.0 / v_des.norm();
    }
    (v_des - v) * 2.5
}

struct Run {
    max_radius_m: f64,
    min_barrier_m2: f64,
    final_error_m: f64,
    modified: usize,
    fallbacks: usize,
}

fn fly(
    reference: impl Fn(f64) -> (Vector3<f64>, Vector3<f64>),
    duration_s: f64,
    filter_on: bool,
) -> Run {
    let mut cfg = FilterConfig::default();
    // A deadline-bound solve can time out when the test machine is loaded; wall time is not
    // under test here (the benchmarks measure it), feasibility and safety are.
    cfg.solver.time_limit_us = 1_000_000;
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let cfg = filter.config().clone();
    let (m, drag) = (cfg.vehicle.mass_kg, cfg.vehicle.drag_coeff_nspm);
    let mut p = Vector3::new(0.0, 0.0, 2.0);
    let mut v = Vector3::zeros();
    let mut a_real = Vector3::zeros();
    let mut run = Run {
        max_radius_m: 0.0,
        min_barrier_m2: f64::INFINITY,
        final_error_m: 0.0,
        modified: 0,
        fallbacks: 0,
    };
    let steps = (duration_s / DT_S) as usize;
    for k in 0..steps {
        let t = k as f64 * DT_S;
        let (r, r_dot) = reference(t);
        let u_nom = nominal(&p, &v, &r, &r_dot);
        let u = if filter_on {
            let stamp_ns = 1_000_000 + (t * 1e9) as u64;
            let state = VehicleState {
                seq: k as u64 + 1,
                stamp_ns,
                position_m: p.into(),
                velocity_mps: v.into(),
                tether_length_m: p.norm(),
                ..Default::default()
            };
            let nom = NominalCommand {
                seq: k as u64 + 1,
                stamp_ns,
                accel_mps2: u_nom.into(),
                ..Default::default()
            };
            let out = filter.filter(&state, &nom);
            match FilterOutcome::of(&out) {
                FilterOutcome::Modified => run.modified += 1,
                FilterOutcome::Fallback(reason) => {
                    run.fallbacks += 1;
                    eprintln!("t = {t:.3} s: fallback {reason:?} at p = {p}, v = {v}");
                }
                FilterOutcome::Passthrough => {}
            }
            Vector3::from(out.accel_mps2)
        } else {
            u_nom
        };
        // Inner loop: the realised thrust acceleration follows the command with a lag.
        a_real += (u - a_real) * (DT_S / LAG_S);
        let drag_acc = Vector3::new(drag[0] * v.x, drag[1] * v.y, drag[2] * v.z) / m;
        let acc = a_real - drag_acc;
        p += v * DT_S + acc * (0.5 * DT_S * DT_S);
        v += acc * DT_S;
        run.max_radius_m = run.max_radius_m.max(p.norm());
        run.min_barrier_m2 = run.min_barrier_m2.min(L_MAX_M * L_MAX_M - p.norm_squared());
        run.final_error_m = (r - p).norm();
    }
    run
}

fn line(t: f64) -> (Vector3<f64>, Vector3<f64>) {
    let dir = Vector3::new(1.5, 0.5, 0.2);
    (Vector3::new(0.0, 0.0, 2.0) + dir * t, dir)
}

fn circle(t: f64) -> (Vector3<f64>, Vector3<f64>) {
    let (radius, height, rate) = (15.0, 5.0, 0.15);
    let a = rate * t;
    (
        Vector3::new(radius * a.cos(), radius * a.sin(), height),
        Vector3::new(-radius * rate * a.sin(), radius * rate * a.cos(), 0.0),
    )
}

#[test]
fn setpoint_inside_the_sphere_converges() {
    let target = Vector3::new(5.0, -4.0, 6.0);
    let run = fly(|_| (target, Vector3::zeros()), 25.0, true);
    assert!(run.max_radius_m <= L_MAX_M && run.min_barrier_m2 >= 0.0);
    assert!(
        run.final_error_m < 0.05,
        "tracking error {} m",
        run.final_error_m
    );
    assert_eq!(run.fallbacks, 0);
}

#[test]
fn line_target_outside_the_sphere_is_stopped_at_the_boundary() {
    let on = fly(line, 30.0, true);
    assert!(
        on.max_radius_m <= L_MAX_M,
        "max radius {} m",
        on.max_radius_m
    );
    assert!(on.min_barrier_m2 >= 0.0);
    assert!(
        on.max_radius_m > L_MAX_M - 1.0,
        "the vehicle should get close to the boundary"
    );
    assert!(
        on.modified > 1000 && on.fallbacks == 0,
        "modified {} fallbacks {}",
        on.modified,
        on.fallbacks
    );
    let off = fly(line, 30.0, false);
    assert!(
        off.max_radius_m > L_MAX_M + 5.0,
        "filter off reached only {} m",
        off.max_radius_m
    );
}

#[test]
fn circle_of_15_m_with_13_m_tether_stays_inside() {
    let on = fly(circle, 60.0, true);
    assert!(
        on.max_radius_m <= L_MAX_M,
        "max radius {} m",
        on.max_radius_m
    );
    assert!(on.min_barrier_m2 >= 0.0);
    assert_eq!(on.fallbacks, 0);
    let off = fly(circle, 60.0, false);
    assert!(
        off.max_radius_m > 14.0,
        "filter off reached only {} m",
        off.max_radius_m
    );
}
