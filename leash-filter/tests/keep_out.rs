//! A keep-out sphere in the closed loop: a point mass `p̈ = u + f` flies at 1 kHz toward a target
//! behind a sphere, with a speed-limited PD autopilot, and must never enter the sphere while
//! getting close to it. Another sphere far away must not change a single command.

use leash_contract::prelude::*;
use leash_filter::config::KeepOutZone;
use leash_filter::{FilterConfig, SafetyFilter};
use nalgebra::Vector3;

const DT_S: f64 = 0.001;

fn autopilot(p: &Vector3<f64>, v: &Vector3<f64>, target: &Vector3<f64>) -> Vector3<f64> {
    let mut e = p - target;
    if e.norm() > 3.0 {
        e *= 3.0 / e.norm();
    }
    -3.0 * e - 3.0 * v
}

/// Flies toward `target` and returns the closest distance to the centre of `zone`.
fn fly(cfg: FilterConfig, target: Vector3<f64>, zone: &KeepOutZone) -> (f64, u64) {
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let drift_free = filter.config().vehicle.clone();
    assert_eq!(drift_free.tether_density_kgpm, 0.0);
    let (mut p, mut v) = (Vector3::new(0.0, 0.0, 5.0), Vector3::zeros());
    let c = Vector3::from(zone.center_m);
    let mut closest = f64::INFINITY;
    let mut modified = 0;
    for k in 0..20_000u64 {
        let stamp_ns = 1_000_000 + k * 1_000_000;
        let state = VehicleState {
            seq: k + 1,
            stamp_ns,
            position_m: p.into(),
            velocity_mps: v.into(),
            tether_length_m: p.norm() + 0.3,
            ..VehicleState::default()
        };
        let nominal = NominalCommand {
            seq: k + 1,
            stamp_ns,
            accel_mps2: autopilot(&p, &v, &target).into(),
            ..NominalCommand::default()
        };
        let out = filter.filter(&state, &nominal);
        assert!(!out.is_fallback(), "tick {k}: {out:?}");
        modified += u64::from(out.status() == Some(CommandStatus::Modified));
        // The known drift (linear drag) acts on the point mass too.
        let d = &filter.config().vehicle.drag_coeff_nspm;
        let m = filter.config().vehicle.mass_kg;
        let drag = Vector3::new(d[0] * v.x, d[1] * v.y, d[2] * v.z) / m;
        let a = Vector3::from(out.accel_mps2) - drag;
        v += a * DT_S;
        p += v * DT_S;
        closest = closest.min((p - c).norm());
    }
    (closest, modified)
}

fn config(zones: Vec<KeepOutZone>) -> FilterConfig {
    let mut cfg = FilterConfig::default();
    cfg.vehicle.tether_density_kgpm = 0.0;
    cfg.solver.time_limit_us = 1_000_000; // wall time is for the benchmarks
    cfg.keep_out = zones;
    cfg
}

#[test]
fn the_vehicle_stops_short_of_a_keep_out_sphere_in_its_path() {
    let zone = KeepOutZone {
        center_m: [6.0, 0.0, 5.0],
        radius_m: 1.0,
    };
    let cfg = config(vec![zone.clone()]);
    let margin = SafetyFilter::new(cfg.clone()).unwrap().gains().margin_m;
    let (closest, modified) = fly(cfg, Vector3::new(9.0, 0.0, 5.0), &zone);
    assert!(
        closest >= zone.radius_m,
        "entered the sphere: {closest} m from its centre"
    );
    assert!(
        closest <= zone.radius_m + margin + 1.0,
        "should get close: {closest} m (margin {margin} m)"
    );
    assert!(modified > 0);
}

#[test]
fn a_far_keep_out_sphere_changes_nothing() {
    let near_target = Vector3::new(4.0, 2.0, 5.0);
    let far = KeepOutZone {
        center_m: [-25.0, 0.0, 5.0],
        radius_m: 1.0,
    };
    let (_, with) = fly(config(vec![far.clone()]), near_target, &far);
    let (_, without) = fly(config(vec![]), near_target, &far);
    assert_eq!(
        with, without,
        "modified ticks with and without the far sphere"
    );
}
