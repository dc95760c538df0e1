//! The tether's tension row on a point mass tied to a held drum: the tether a spring (1000 N/m)
//! while taut, the inner loop a first-order lag inside the declared one. The autopilot knows
//! nothing of the tether's working load: it pulls toward a target past the tether's length and
//! cancels the tension it measures, as an autopilot that feeds the measured tension forward
//! does. Without the row the tension runs far past the working load; with it the tension stays
//! within it, whether the vehicle leans on the tether or runs into it.

use leash_contract::prelude::*;
use leash_filter::{FilterConfig, SafetyFilter};
use nalgebra::Vector3;

const DT_S: f64 = 0.001;
/// Time constant of the simulated inner loop, s (inside the configured 50 ms lag).
const LAG_S: f64 = 0.03;
const STIFFNESS_NPM: f64 = 1000.0;
const WORKING_LOAD_N: f64 = 40.0;

struct Run {
    max_tension_n: f64,
    fallbacks: usize,
}

/// Flies from `start` at `v0` toward `target`, the drum held at length `length_m` from the
/// start; with the filter or without it.
fn fly(
    start: Vector3<f64>,
    v0: Vector3<f64>,
    target: Vector3<f64>,
    length_m: f64,
    filter_on: bool,
) -> Run {
    let mut cfg = FilterConfig::default();
    cfg.solver.time_limit_us = 1_000_000; // wall time is for the benchmarks
    cfg.barrier.predict_delay = true;
    cfg.tether.working_load_n = Some(WORKING_LOAD_N);
    cfg.tether.stiffness_npm = STIFFNESS_NPM;
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let m = filter.config().vehicle.mass_kg;
    let (mut p, mut v) = (start, v0);
    let mut a_real = Vector3::zeros();
    let mut run = Run {
        max_tension_n: 0.0,
        fallbacks: 0,
    };
    for k in 0..8000usize {
        let t_s = k as f64 * DT_S;
        let r = p.norm();
        let dir = p / r;
        let tension = STIFFNESS_NPM * (r - length_m).max(0.0);
        run.max_tension_n = run.max_tension_n.max(tension);
        // The autopilot: a speed-limited position loop, plus the tension it measures.
        let mut v_des = (target - p) * 1.2;
        if v_des.norm() > 3.0 {
            v_des *= 3.0 / v_des.norm();
        }
        let u_nom = (v_des - v) * 2.5 + dir * tension / m;
        let u = if filter_on {
            let stamp_ns = 1_000_000 + (t_s * 1e9) as u64;
            let state = VehicleState {
                seq: k as u64 + 1,
                stamp_ns,
                position_m: p.into(),
                velocity_mps: v.into(),
                tether_length_m: length_m,
                tether_tension_n: tension,
                ..Default::default()
            };
            let nominal = NominalCommand {
                seq: k as u64 + 1,
                stamp_ns,
                accel_mps2: u_nom.into(),
                ..Default::default()
            };
            let out = filter.filter(&state, &nominal);
            if out.is_fallback() {
                run.fallbacks += 1;
                eprintln!("t = {t_s:.3} s: fallback {:?}", out.reason());
            }
            Vector3::from(out.accel_mps2)
        } else {
            u_nom
        };
        a_real += (u - a_real) * (DT_S / LAG_S);
        let acc = a_real - dir * tension / m;
        p += v * DT_S + acc * (0.5 * DT_S * DT_S);
        v += acc * DT_S;
    }
    run
}

/// Flies the case with and without the filter: without it the tension passes twice the
/// working load, with it the tension stays within it and no answer is a fallback. Returns the
/// largest tension with the filter.
fn held_drum_case(
    label: &str,
    start: Vector3<f64>,
    v0: Vector3<f64>,
    target: Vector3<f64>,
    length_m: f64,
) -> f64 {
    let off = fly(start, v0, target, length_m, false);
    let on = fly(start, v0, target, length_m, true);
    println!(
        "{label}: {} N without the filter, {} N with it",
        off.max_tension_n, on.max_tension_n
    );
    assert!(
        off.max_tension_n > 2.0 * WORKING_LOAD_N,
        "{label} without the filter: {} N",
        off.max_tension_n
    );
    assert_eq!(on.fallbacks, 0, "{label}");
    assert!(
        on.max_tension_n <= WORKING_LOAD_N,
        "{label} with the row: {} N",
        on.max_tension_n
    );
    on.max_tension_n
}

#[test]
fn leaning_on_a_held_drum_stays_within_the_working_load() {
    // At rest 8 m out with 0.1 m of slack, the target 3 m further.
    let start = Vector3::new(8.0, 0.0, 3.0);
    let length = start.norm() + 0.1;
    let target = start * (1.0 + 3.0 / start.norm());
    let max = held_drum_case("leaning", start, Vector3::zeros(), target, length);
    assert!(
        max > 0.5 * WORKING_LOAD_N,
        "the row lets the vehicle lean on the tether: {max} N"
    );
}

#[test]
fn running_into_a_held_drum_stays_within_the_working_load() {
    // Flying out at 2.5 m/s, 1.5 m of slack left: inside the curve (braking at the filter's
    // deceleration, the vehicle could stop before the tether goes taut).
    let start = Vector3::new(6.0, 0.0, 3.0);
    let dir = start.normalize();
    let length = start.norm() + 1.5;
    held_drum_case("running", start, dir * 2.5, start + dir * 6.0, length);
}

/// The row assumes a drum that never reels in under tension. A taut tether whose paid-out
/// length shrinks is beyond that, and the filter says so (`BOUND_EXCEEDED`); a drum that holds,
/// or reels in a slack tether, is not flagged.
#[test]
fn a_drum_reeling_in_under_tension_is_flagged_beyond_the_bounds() {
    let mut cfg = FilterConfig::default();
    cfg.solver.time_limit_us = 1_000_000;
    cfg.barrier.predict_delay = true;
    cfg.tether.working_load_n = Some(WORKING_LOAD_N);
    // The flag of the last of 50 ticks at 100 Hz, the paid-out length moving at `rate_mps`
    // with the tension reading `tension_n`.
    let last_flags = |rate_mps: f64, tension_n: f64| {
        let mut filter = SafetyFilter::new(cfg.clone()).unwrap();
        let mut flags = 0;
        for k in 0..50u64 {
            let t_s = k as f64 * 0.01;
            let stamp_ns = 1_000_000_000 + k * 10_000_000;
            let state = VehicleState {
                seq: k + 1,
                stamp_ns,
                position_m: [8.0, 0.0, 4.0],
                tether_length_m: 8.9 + rate_mps * t_s,
                tether_tension_n: tension_n,
                ..VehicleState::default()
            };
            let nominal = NominalCommand {
                seq: k + 1,
                stamp_ns,
                // Hover against the tension the filter models: no disturbance to explain.
                accel_mps2: (Vector3::new(8.0, 0.0, 4.0).normalize() * tension_n
                    / filter.config().vehicle.mass_kg)
                    .into(),
                ..NominalCommand::default()
            };
            flags = filter.filter(&state, &nominal).flags;
        }
        (flags, filter.drum().reel_in_mps())
    };
    let (flags, reel_in) = last_flags(-0.2, 20.0);
    assert!((reel_in - 0.2).abs() < 1e-6, "{reel_in}");
    assert_ne!(
        flags & command_flags::BOUND_EXCEEDED,
        0,
        "taut and reeling in"
    );
    let (flags, _) = last_flags(0.0, 20.0);
    assert_eq!(flags & command_flags::BOUND_EXCEEDED, 0, "taut, held");
    let (flags, _) = last_flags(0.3, 20.0);
    assert_eq!(flags & command_flags::BOUND_EXCEEDED, 0, "taut, paying out");
    let (flags, _) = last_flags(-0.2, 0.0);
    assert_eq!(
        flags & command_flags::BOUND_EXCEEDED,
        0,
        "slack, reeling in"
    );
}

/// The drum's rate is measured over windows of at least 50 ms, so one tick's length noise is
/// not a reel-in; a stamp that goes back starts the window over and forgets the rate.
#[test]
fn the_drum_watch_measures_over_a_window_and_restarts_on_a_stamp_going_back() {
    let mut drum = leash_filter::DrumWatch::default();
    let ms = 1_000_000u64;
    drum.observe(1_000 * ms, 10.0);
    // 2 cm in 10 ms (2 m/s over one tick) is inside the first window: not yet a rate.
    drum.observe(1_010 * ms, 9.98);
    assert_eq!(drum.reel_in_mps(), 0.0);
    assert!(!drum.reeling_in());
    // Back to 10 m at the window's end: the drum held.
    drum.observe(1_050 * ms, 10.0);
    assert_eq!(drum.reel_in_mps(), 0.0);
    // 1 cm in the next 50 ms is 0.2 m/s of reel-in.
    drum.observe(1_100 * ms, 9.99);
    assert!(
        (drum.reel_in_mps() - 0.2).abs() < 1e-9,
        "{}",
        drum.reel_in_mps()
    );
    assert!(drum.reeling_in());
    // A braked drum's give within the tolerance is holding.
    drum.observe(1_200 * ms, 9.986);
    assert!(drum.reel_in_mps() > 0.0 && !drum.reeling_in());
    drum.observe(1_250 * ms, 9.97);
    assert!(drum.reeling_in());
    // A stamp that goes back starts over.
    drum.observe(1_000 * ms, 9.0);
    assert_eq!(drum.reel_in_mps(), 0.0);
    assert!(!drum.reeling_in());
}

/// A take-off beside the winch: 1.5 m above it, the drum following with 0.3 m of slack, the
/// autopilot flying out along the ground. Right after the start the observer knows nothing,
/// so each row is robust to its own worst case: the tension row to a light vehicle pushed up
/// the steep tether, the ground row to a heavy one pushed down. Together they had no solution,
/// and the maximum brake answered, swinging from −8.8 to +9.8 m/s² vertically from one tick
/// to the next. The tension row takes the estimate as measured instead of its worst case
/// (flagged `TENSION_RELAXED`); the sphere and the ground hold, no answer is a fallback, and
/// the vertical command does not swing (without the relaxation, 9 fallbacks and a swing of
/// 18.6 m/s²).
#[test]
fn a_take_off_beside_the_winch_keeps_the_ground_and_lets_the_tension_row_yield() {
    let mut cfg = FilterConfig::default();
    cfg.solver.time_limit_us = 1_000_000;
    cfg.barrier.predict_delay = true;
    cfg.tether.working_load_n = Some(30.0);
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let (mut p, mut v) = (Vector3::new(0.0, 0.0, 1.5), Vector3::zeros());
    let target = Vector3::new(16.9, 0.0, 1.5);
    let mut a_real = Vector3::zeros();
    let (mut relaxed, mut fallbacks, mut lowest, mut swing) = (0, 0, f64::INFINITY, 0.0f64);
    let mut last_uz: Option<f64> = None;
    let period = 10; // 100 Hz
    let mut u = Vector3::zeros();
    for k in 0..5000usize {
        let t_s = k as f64 * DT_S;
        if k % period == 0 {
            let mut v_des = (target - p) * 1.2;
            if v_des.norm() > 3.0 {
                v_des *= 3.0 / v_des.norm();
            }
            let stamp_ns = 1_000_000 + (t_s * 1e9) as u64;
            let n = (k / period) as u64 + 1;
            let state = VehicleState {
                seq: n,
                stamp_ns,
                position_m: p.into(),
                velocity_mps: v.into(),
                tether_length_m: p.norm() + 0.3,
                ..Default::default()
            };
            let nominal = NominalCommand {
                seq: n,
                stamp_ns,
                accel_mps2: ((v_des - v) * 2.5).into(),
                ..Default::default()
            };
            let out = filter.filter(&state, &nominal);
            relaxed += usize::from(out.flags & command_flags::TENSION_RELAXED != 0);
            fallbacks += usize::from(out.is_fallback());
            u = Vector3::from(out.accel_mps2);
            if let Some(prev) = last_uz {
                swing = swing.max((u.z - prev).abs());
            }
            last_uz = Some(u.z);
        }
        a_real += (u - a_real) * (DT_S / LAG_S);
        p += v * DT_S + a_real * (0.5 * DT_S * DT_S);
        v += a_real * DT_S;
        lowest = lowest.min(p.z);
    }
    println!(
        "{relaxed} ticks relaxed, {fallbacks} fallbacks, largest vertical swing {swing:.2} m/s², lowest {lowest:.3} m"
    );
    assert_eq!(fallbacks, 0);
    assert!(relaxed > 0, "the case has the rows pull apart");
    // The tension row still has the vehicle trade height for radius near the winch (a held
    // drum is its worst case): the ground row keeps it above z_min.
    let z_min = filter.config().barrier.ground_z_min_m;
    assert!(lowest >= z_min, "{lowest} m against z_min {z_min} m");
    assert!(
        swing < 5.0,
        "the vertical command swung by {swing} m/s² between ticks"
    );
    // A drum that may brake at any moment bounds the outward speed to what the slack can
    // absorb: about 1 m/s here.
    assert!(p.x > 3.0, "the vehicle flew out: {p:?}");
}
