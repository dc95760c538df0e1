//! A drum Leash commands (`tether.commands-winch`): a point mass on a spring tether (1000 N/m
//! while taut) wound on a drum with its own inertia and friction, the drum's torque applied as
//! sent and held over the tick, the vehicle's inner loop a first-order lag inside the declared
//! one. Neither the autopilot nor the winch's own controller knows the tether's limits.
//! - A slack tether with a slack floor: the filter reels the slack in and keeps the tension
//!   above the floor; without the filter the tether stays slack.
//! - A vehicle pulling outward against a drum whose controller holds it: the filter pays the
//!   drum out within its speed limit and keeps the tension within the working load; without
//!   the filter the tension runs far past it.
//! - Every answer's torque within the drum's limit, the drum's speed within its limit.

use leash_contract::prelude::*;
use leash_filter::{FilterConfig, SafetyFilter};
use nalgebra::Vector3;

const DT_S: f64 = 0.001;
/// Time constant of the simulated inner loop, s (inside the configured 50 ms lag).
const LAG_S: f64 = 0.03;
const STIFFNESS_NPM: f64 = 1000.0;
const WORKING_LOAD_N: f64 = 40.0;
const SLACK_FLOOR_N: f64 = 8.0;
const DRUM_RADIUS_M: f64 = 0.05;
const DRUM_INERTIA_KGM2: f64 = 0.002;
const DRUM_FRICTION: f64 = 0.01;
const TORQUE_LIMIT_NM: f64 = 5.0;
const SPEED_LIMIT_MPS: f64 = 1.0;

fn config(slack_floor: bool) -> FilterConfig {
    let mut cfg = FilterConfig::default();
    cfg.solver.time_limit_us = 1_000_000; // wall time is for the benchmarks
    cfg.barrier.predict_delay = true;
    let t = &mut cfg.tether;
    t.working_load_n = Some(WORKING_LOAD_N);
    t.stiffness_npm = STIFFNESS_NPM;
    t.commands_winch = true;
    t.drum_radius_m = DRUM_RADIUS_M;
    t.drum_inertia_kgm2 = DRUM_INERTIA_KGM2;
    t.drum_friction_nmspr = DRUM_FRICTION;
    t.drum_torque_limit_nm = Some(TORQUE_LIMIT_NM);
    t.drum_speed_limit_mps = Some(SPEED_LIMIT_MPS);
    t.slack_floor_n = slack_floor.then_some(SLACK_FLOOR_N);
    cfg
}

#[derive(Debug, Default)]
struct Run {
    max_tension_n: f64,
    /// The lowest tension from the first tick the tether was at the floor on, N.
    min_tension_after_taut_n: Option<f64>,
    /// When the tension first reached the floor, s.
    taut_at_s: Option<f64>,
    max_drum_speed_mps: f64,
    max_torque_nm: f64,
    max_radius_m: f64,
    /// When the tension was lowest after going taut, s.
    min_at_s: f64,
    fallbacks: usize,
    slack_dropped: usize,
    /// The most the tension pulled the vehicle down, `T·z/r`, N.
    max_pull_n: f64,
}

/// The winch's own controller: drive the drum's speed to `rate_ref` within ~50 ms, cancelling
/// the measured tension (the plant-sim winch's law), as a torque, N·m.
fn winch_torque(rate_ref: f64, rate: f64, tension: f64) -> f64 {
    let accel = (rate_ref - rate) * 20.0;
    (DRUM_INERTIA_KGM2 * accel - DRUM_RADIUS_M * DRUM_RADIUS_M * tension + DRUM_FRICTION * rate)
        / DRUM_RADIUS_M
}

/// What the winch's own controller does.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Winch {
    /// It holds the drum still.
    Holds,
    /// It follows the vehicle's radial speed with 0.3 m of slack (plant-sim's law).
    Follows,
}

/// Flies from `start` toward `target` for `seconds`, the tether paid out to `length_m`, the
/// winch's own controller holding the drum still (or following); with the filter or without it.
fn fly(
    start: Vector3<f64>,
    target: Vector3<f64>,
    length_m: f64,
    seconds: f64,
    filter_on: bool,
    slack_floor: bool,
) -> Run {
    fly_with(
        start,
        target,
        length_m,
        seconds,
        filter_on,
        slack_floor,
        Winch::Holds,
    )
}

fn fly_with(
    start: Vector3<f64>,
    target: Vector3<f64>,
    length_m: f64,
    seconds: f64,
    filter_on: bool,
    slack_floor: bool,
    winch: Winch,
) -> Run {
    let mut filter = SafetyFilter::new(config(slack_floor)).unwrap();
    let m = filter.config().vehicle.mass_kg;
    let (mut p, mut v) = (start, Vector3::zeros());
    let (mut length, mut rate) = (length_m, 0.0f64);
    let mut a_real = Vector3::zeros();
    let mut run = Run::default();
    for k in 0..(seconds / DT_S) as usize {
        let t_s = k as f64 * DT_S;
        let r = p.norm();
        let dir = p / r;
        let tension = STIFFNESS_NPM * (r - length).max(0.0);
        run.max_tension_n = run.max_tension_n.max(tension);
        run.max_drum_speed_mps = run.max_drum_speed_mps.max(rate.abs());
        run.max_radius_m = run.max_radius_m.max(r);
        run.max_pull_n = run.max_pull_n.max(tension * p.z / r);
        if run.taut_at_s.is_none() && tension >= SLACK_FLOOR_N {
            run.taut_at_s = Some(t_s);
        }
        if run.taut_at_s.is_some() {
            let low = run.min_tension_after_taut_n.get_or_insert(tension);
            if tension < *low {
                *low = tension;
                run.min_at_s = t_s;
            }
        }
        // The autopilot: a speed-limited position loop, plus the tension it measures.
        let mut v_des = (target - p) * 1.2;
        if v_des.norm() > 2.0 {
            v_des *= 2.0 / v_des.norm();
        }
        let u_nom = (v_des - v) * 2.5 + dir * tension / m;
        let rate_ref = match winch {
            Winch::Holds => 0.0,
            Winch::Follows => {
                (p.dot(&v) / r - 4.0 * (length - r - 0.3)).clamp(-SPEED_LIMIT_MPS, SPEED_LIMIT_MPS)
            }
        };
        let torque_nom = winch_torque(rate_ref, rate, tension);
        let (u, torque) = if filter_on {
            let stamp_ns = 1_000_000 + (t_s * 1e9) as u64;
            let state = VehicleState {
                seq: k as u64 + 1,
                stamp_ns,
                flags: state_flags::TETHER_RATE_VALID,
                position_m: p.into(),
                velocity_mps: v.into(),
                tether_length_m: length,
                tether_tension_n: tension,
                tether_rate_mps: rate,
                ..Default::default()
            };
            let nominal = NominalCommand {
                seq: k as u64 + 1,
                stamp_ns,
                accel_mps2: u_nom.into(),
                winch_torque_nm: torque_nom,
                ..Default::default()
            };
            let out = filter.filter(&state, &nominal);
            if out.is_fallback() {
                run.fallbacks += 1;
                eprintln!("t = {t_s:.3} s: fallback {:?}", out.reason());
            }
            run.slack_dropped += usize::from(out.flags & command_flags::SLACK_DROPPED != 0);
            (Vector3::from(out.accel_mps2), out.winch_torque_nm)
        } else {
            (u_nom, torque_nom)
        };
        run.max_torque_nm = run.max_torque_nm.max(torque.abs());
        a_real += (u - a_real) * (DT_S / LAG_S);
        let acc = a_real - dir * tension / m;
        p += v * DT_S + acc * (0.5 * DT_S * DT_S);
        v += acc * DT_S;
        let drum_acc = (DRUM_RADIUS_M * torque + DRUM_RADIUS_M * DRUM_RADIUS_M * tension
            - DRUM_FRICTION * rate)
            / DRUM_INERTIA_KGM2;
        length += rate * DT_S + drum_acc * (0.5 * DT_S * DT_S);
        rate += drum_acc * DT_S;
    }
    run
}

fn assert_drum_within_limits(label: &str, run: &Run) {
    assert!(
        run.max_torque_nm <= TORQUE_LIMIT_NM + 1e-9,
        "{label}: torque {} N·m",
        run.max_torque_nm
    );
    assert!(
        run.max_drum_speed_mps <= SPEED_LIMIT_MPS,
        "{label}: drum speed {} m/s",
        run.max_drum_speed_mps
    );
    assert!(
        run.max_tension_n <= WORKING_LOAD_N,
        "{label}: tension {} N",
        run.max_tension_n
    );
    assert!(run.max_radius_m < 13.0, "{label}: {} m", run.max_radius_m);
}

#[test]
fn a_slack_tether_is_reeled_in_and_kept_above_the_floor() {
    // Hovering 8 m out, 1.5 m of tether slack on the ground, the winch holding its drum.
    let start = Vector3::new(6.0, 0.0, 5.0);
    let length = start.norm() + 1.5;
    let off = fly(start, start, length, 10.0, false, true);
    let on = fly(start, start, length, 10.0, true, true);
    println!("off: {off:?}\non: {on:?}");
    assert_eq!(
        off.taut_at_s, None,
        "without the filter the tether stays slack"
    );
    let taut_at = on.taut_at_s.expect("the filter takes the slack in");
    // 1.5 m at the recovery's 0.5 m/s, less what the vehicle's own drift closes.
    assert!(taut_at < 5.0, "taut after {taut_at} s");
    let low = on.min_tension_after_taut_n.unwrap();
    assert!(
        low >= SLACK_FLOOR_N - 1e-6,
        "once taut, the tension stays at the floor: {low} N"
    );
    assert_eq!((on.fallbacks, on.slack_dropped), (0, 0));
    assert_drum_within_limits("slack", &on);
}

#[test]
fn a_held_drum_pays_out_before_its_pull_passes_what_the_ground_row_absorbs() {
    // At rest on a steep tether (63° up), taut at 3 N, the target 4 m further out along it:
    // the winch's controller holds. The working load (40 N) would let the drum pull the
    // vehicle down by 36 N, more than its thrust holds it up under the declared bounds; the
    // band's top follows the vehicle so that the pull stays within the envelope tension.
    let pull = SafetyFilter::new(config(false))
        .unwrap()
        .gains()
        .envelope_tension_n;
    let (off, on) = pull_outward(Vector3::new(3.0, 0.0, 6.0), 3.0, "steep pull");
    println!("envelope tension {pull} N");
    assert!(
        off.max_pull_n > 5.0 * pull,
        "without the filter: {} N",
        off.max_pull_n
    );
    assert!(
        on.max_pull_n <= pull + 0.1,
        "the pull down the tether: {} N of {pull} N",
        on.max_pull_n
    );
}

/// From rest at `start`, taut at `taut_n`, the target 4 m further out along the tether, the
/// winch's controller holding: the runs without the filter and with it (no floor). With it: no
/// fallback, the drum within its limits, and the vehicle gets out as the drum pays out.
fn pull_outward(start: Vector3<f64>, taut_n: f64, label: &str) -> (Run, Run) {
    let length = start.norm() - taut_n / STIFFNESS_NPM;
    let target = start * (1.0 + 4.0 / start.norm());
    let off = fly(start, target, length, 8.0, false, false);
    let on = fly(start, target, length, 8.0, true, false);
    println!("{label}, off: {off:?}\non: {on:?}");
    assert_eq!(on.fallbacks, 0);
    assert_drum_within_limits(label, &on);
    assert!(
        on.max_radius_m > start.norm() + 2.0,
        "{label}: the drum pays out, so the vehicle gets out: {} m",
        on.max_radius_m
    );
    (off, on)
}

#[test]
fn an_outward_pull_pays_the_drum_out_within_its_limits() {
    // At rest 7 m out, taut at 10 N, the target 4 m further: the winch's controller holds.
    let start = Vector3::new(6.0, 0.0, 3.6);
    let (off, _) = pull_outward(start, 10.0, "pull");
    assert!(
        off.max_tension_n > 2.0 * WORKING_LOAD_N,
        "without the filter: {} N",
        off.max_tension_n
    );
    let length = start.norm() - 10.0 / STIFFNESS_NPM;
    let target = start * (1.0 + 4.0 / start.norm());
    // With the slack floor too, the tether stays taut on the way.
    let taut = fly(start, target, length, 8.0, true, true);
    println!("with the floor: {taut:?}");
    assert_eq!(taut.fallbacks, 0);
    assert_drum_within_limits("pull, floor", &taut);
    let low = taut.min_tension_after_taut_n.unwrap();
    assert!(low >= SLACK_FLOOR_N - 1e-6, "{low} N");
}

#[test]
fn a_take_off_beside_the_winch_meets_the_tether_within_its_load() {
    // 1.5 m above the winch on 0.3 m of slack, the target 17 m out at the same height, the
    // winch's own controller following: the autopilot flies off at 2 m/s past the winch's
    // top, the tether nearly vertical, faster than the 1 m/s drum pays out. The slack is met
    // at a speed the band takes up, and the vehicle's tangential speed near the winch and its
    // outward acceleration stay within what the drum follows: no fallback, no tension past
    // the load. (With the drum held, the band's top, 40 N down a near-vertical tether, is more
    // than the vehicle's 27 N of spare thrust holds off the ground: beyond the envelope.)
    let start = Vector3::new(0.0, 0.0, 1.5);
    let target = Vector3::new(16.9, 0.0, 1.5);
    let fly = |on| fly_with(start, target, 1.8, 10.0, on, true, Winch::Follows);
    let (off, on) = (fly(false), fly(true));
    println!("off: {off:?}\non: {on:?}");
    assert!(
        off.max_tension_n > 2.0 * WORKING_LOAD_N,
        "without the filter: {} N",
        off.max_tension_n
    );
    assert_eq!(on.fallbacks, 0);
    assert_drum_within_limits("take-off", &on);
    assert!(on.max_radius_m > 6.0, "it gets out: {} m", on.max_radius_m);
    let low = on.min_tension_after_taut_n.expect("taut");
    assert!(low >= SLACK_FLOOR_N - 1e-6, "{low} N");
}

#[test]
fn a_state_without_the_drum_speed_is_a_fallback_of_its_own() {
    let mut filter = SafetyFilter::new(config(true)).unwrap();
    let state = VehicleState {
        position_m: [6.0, 0.0, 5.0],
        tether_length_m: 7.0,
        stamp_ns: 1_000_000,
        seq: 1,
        ..Default::default()
    };
    let nominal = NominalCommand {
        stamp_ns: 1_000_000,
        seq: 1,
        winch_torque_nm: 1.0,
        ..Default::default()
    };
    let out = filter.filter(&state, &nominal);
    assert_eq!(out.reason(), Some(FallbackReason::DrumRateMissing));
    assert_eq!(out.winch_torque_nm, 0.0, "the fallback releases the drum");
}

/// Tick `k` (every 10 ms) of a vehicle at rest 7.8 m out on a slack tether (9 m paid out), the
/// drum at rest, the nominal torque `torque_nm`: the answer, not a fallback.
fn slack_tick(filter: &mut SafetyFilter, k: u64, torque_nm: f64) -> FilteredCommand {
    let state = VehicleState {
        flags: state_flags::TETHER_RATE_VALID,
        position_m: [6.0, 0.0, 5.0],
        tether_length_m: 9.0,
        stamp_ns: k * 10_000_000,
        seq: k,
        ..Default::default()
    };
    let nominal = NominalCommand {
        stamp_ns: k * 10_000_000,
        seq: k,
        winch_torque_nm: torque_nm,
        ..Default::default()
    };
    let out = filter.filter(&state, &nominal);
    assert!(!out.is_fallback(), "{out:?}");
    out
}

#[test]
fn a_nominal_torque_past_the_drums_limits_is_brought_within_them() {
    // At rest on a slack tether a torque of 20 N·m would spin the drum up at 500 m/s²: the
    // speed rows (α = 20/s) allow less than 20 m/s² from rest, the torque 125 m/s².
    let mut filter = SafetyFilter::new(config(false)).unwrap();
    for (k, torque) in [(1u64, 20.0), (2, -20.0), (3, 0.1)] {
        let out = slack_tick(&mut filter, k, torque);
        let accel = DRUM_RADIUS_M * out.winch_torque_nm / DRUM_INERTIA_KGM2;
        if torque.abs() > TORQUE_LIMIT_NM {
            assert!(
                out.winch_torque_nm * torque > 0.0 && accel.abs() < 20.0,
                "{torque} N·m: {} N·m, {accel} m/s²",
                out.winch_torque_nm
            );
            assert_ne!(out.active_constraints & constraint_bit::DRUM_SPEED, 0);
        } else {
            assert_eq!(out.winch_torque_nm, torque, "within the limits it passes");
        }
    }
}

#[test]
fn a_fast_drum_is_bounded_by_its_torque() {
    // A drum allowed 10 m/s at α = 50/s: from rest its speed rows allow about 500 m/s², its
    // torque 125 m/s² (5 N·m over 0.002 kg·m² at 0.05 m), so the torque's limit binds.
    let mut cfg = config(false);
    cfg.tether.drum_speed_limit_mps = Some(10.0);
    cfg.tether.drum_rate_per_s = 50.0;
    let mut filter = SafetyFilter::new(cfg).unwrap();
    for (k, torque) in [(1u64, 30.0), (2, -30.0)] {
        let out = slack_tick(&mut filter, k, torque);
        assert!(
            (out.winch_torque_nm - TORQUE_LIMIT_NM * torque.signum()).abs() < 1e-6,
            "{torque} N·m: {} N·m",
            out.winch_torque_nm
        );
        assert_ne!(out.active_constraints & constraint_bit::DRUM_TORQUE, 0);
    }
}

#[test]
fn the_exact_path_and_clarabel_agree_with_a_commanded_drum() {
    // Envelope states with a drum speed and a nominal torque each: a fresh filter with the
    // exact path and one with Clarabel alone answer the same first tick, and agree. (About a
    // third of these first ticks are past the braking curve of the unpredicted margin, which
    // a first tick has: both filters fall back on the same ones.)
    use leash_filter::envelope::{Rng, envelope_state, nominal_command};
    use leash_filter::validated::Validated;
    let mut cfg = config(true);
    let exact_cfg = Validated::new(cfg.clone()).unwrap();
    cfg.solver.fast_path = false;
    let clarabel_cfg = Validated::new(cfg).unwrap();
    let mut rng = Rng::new(11);
    let probe = SafetyFilter::from_validated(exact_cfg.clone()).unwrap();
    let (mut compared, mut drum_bound) = (0, 0);
    for _ in 0..3000 {
        let mut state = envelope_state(&probe, &mut rng);
        state.flags |= state_flags::TETHER_RATE_VALID;
        state.tether_rate_mps = rng.range(-1.0, 1.0);
        // A tether between slack and taut to the working load.
        let r = Vector3::from(state.position_m).norm();
        state.tether_tension_n = rng.range(0.0, 30.0) * f64::from(u8::from(rng.one_in(2)));
        state.tether_length_m = r - state.tether_tension_n / STIFFNESS_NPM
            + if state.tether_tension_n > 0.0 {
                0.0
            } else {
                rng.range(0.0, 1.0)
            };
        let mut nominal = nominal_command(&mut rng);
        nominal.winch_torque_nm = rng.range(-8.0, 8.0);
        let mut a = SafetyFilter::from_validated(exact_cfg.clone()).unwrap();
        let mut b = SafetyFilter::from_validated(clarabel_cfg.clone()).unwrap();
        let (oa, ob) = (a.filter(&state, &nominal), b.filter(&state, &nominal));
        if oa.is_fallback() || ob.is_fallback() {
            assert_eq!(oa.is_fallback(), ob.is_fallback(), "{oa:?}\n{ob:?}");
            continue;
        }
        compared += 1;
        drum_bound += usize::from(
            oa.active_constraints
                & (constraint_bit::DRUM_SPEED
                    | constraint_bit::DRUM_TORQUE
                    | constraint_bit::SLACK)
                != 0,
        );
        let du = (Vector3::from(oa.accel_mps2) - Vector3::from(ob.accel_mps2)).norm();
        let dt = (oa.winch_torque_nm - ob.winch_torque_nm).abs();
        assert!(
            du <= 1e-3 && dt <= 1e-3,
            "{du} m/s², {dt} N·m apart:\n{oa:?}\n{ob:?}"
        );
        assert!(oa.winch_torque_nm.abs() <= TORQUE_LIMIT_NM + 1e-9);
    }
    println!("{compared} compared, the drum's rows binding in {drum_bound}");
    assert!(
        compared > 1500 && drum_bound > 500,
        "{compared}, {drum_bound}"
    );
}
