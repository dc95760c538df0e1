//! The prediction over the delay (`barrier.predict-delay`): through an inner loop that flies
//! each command a dead time late, and one that also limits its jerk as ArduCopter's GUIDED
//! does, an app driving 30 m out on a 13 m tether is held inside L_max, and comes to rest
//! 0.8 m short of it, where the derivation says (the margin, and the tube of the declared
//! inner-loop error and the observer's bound over the 0.28 s horizon); the worst-motion margin
//! of the same delay rests it 3 m short.

use leash_contract::prelude::*;
use leash_filter::gains::BarrierGains;
use leash_filter::predictor::PredictionStats;
use leash_filter::{FilterConfig, FilterOutcome, SafetyFilter};
use nalgebra::Vector3;

const DT_S: f64 = 0.001;
/// The filter's period (a 25 Hz telemetry bridge), and the state's age at each command.
const PERIOD_MS: u64 = 40;
const AGE_MS: u64 = 30;

/// The inner loop: the command `dead_s` late, its change limited to `jerk` (m/s³, infinite for
/// none).
struct InnerLoop {
    dead_s: f64,
    jerk: f64,
}

struct Flight {
    max_r: f64,
    rest_r: f64,
    fallbacks: usize,
    /// When the last fallback was answered, s after the start.
    last_fallback_s: f64,
    prediction: Option<PredictionStats>,
}

fn config(predict: bool) -> FilterConfig {
    let mut cfg = FilterConfig::default();
    cfg.solver.time_limit_us = 1_000_000;
    cfg.barrier.sample_period_s = PERIOD_MS as f64 * 1e-3;
    cfg.barrier.inner_loop_lag_s = 0.25;
    cfg.barrier.state_delay_s = AGE_MS as f64 * 1e-3;
    cfg.barrier.predict_delay = predict;
    cfg
}

/// The app: a PD pull toward 30 m north with this damping, 1/s, and at most this acceleration,
/// m/s².
struct App {
    damping_per_s: f64,
    max_accel_mps2: f64,
}

const GENTLE: App = App {
    damping_per_s: 2.0,
    max_accel_mps2: 4.0,
};
/// Undamped and twice as hard: it reaches the sphere as fast as the filter lets it.
const PUSHY: App = App {
    damping_per_s: 0.0,
    max_accel_mps2: 8.0,
};

/// A point mass 3 m up, driven by the gentle app through the filter and `inner`.
fn fly(cfg: FilterConfig, inner: &InnerLoop, duration_s: f64) -> Flight {
    fly_app(cfg, inner, &GENTLE, 3.0, duration_s)
}

/// A point mass `alt_m` up, driven by `app` toward 30 m north at that height through the
/// filter and `inner`, for `duration_s`.
fn fly_app(cfg: FilterConfig, inner: &InnerLoop, app: &App, alt_m: f64, duration_s: f64) -> Flight {
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let (mut p, mut v, mut a) = (
        Vector3::new(0.0, 0.0, alt_m),
        Vector3::zeros(),
        Vector3::zeros(),
    );
    let dead = (inner.dead_s / DT_S).round() as usize;
    let mut sent: Vec<Vector3<f64>> = vec![Vector3::zeros(); dead + 1];
    let mut samples: Vec<(Vector3<f64>, Vector3<f64>)> = Vec::new();
    let (mut cmd, mut max_r, mut fallbacks) = (Vector3::zeros(), 0.0f64, 0);
    let mut last_fallback_s = 0.0;
    let steps = (duration_s / DT_S) as usize;
    for k in 0..steps {
        let t_ms = 1000 + k as u64;
        samples.push((p, v));
        if (k as u64).is_multiple_of(PERIOD_MS) && k as u64 >= AGE_MS {
            let (ps, vs) = samples[k - AGE_MS as usize];
            let state = VehicleState {
                stamp_ns: (t_ms - AGE_MS) * 1_000_000,
                position_m: ps.into(),
                velocity_mps: vs.into(),
                tether_length_m: ps.norm(),
                ..VehicleState::default()
            };
            let target = Vector3::new(30.0, 0.0, alt_m);
            let mut nom = (target - ps) - vs * app.damping_per_s;
            if nom.norm() > app.max_accel_mps2 {
                nom *= app.max_accel_mps2 / nom.norm();
            }
            let nominal = NominalCommand {
                stamp_ns: t_ms * 1_000_000,
                accel_mps2: nom.into(),
                ..NominalCommand::default()
            };
            let out = filter.filter(&state, &nominal);
            if matches!(FilterOutcome::of(&out), FilterOutcome::Fallback(_)) {
                fallbacks += 1;
                last_fallback_s = k as f64 * DT_S;
            }
            cmd = Vector3::from(out.accel_mps2);
        }
        sent.push(cmd);
        let due = sent[sent.len() - 1 - dead];
        let step = due - a;
        let most = inner.jerk * DT_S;
        a += if step.norm() > most {
            step * (most / step.norm())
        } else {
            step
        };
        v += a * DT_S;
        p += v * DT_S;
        max_r = max_r.max(p.norm());
    }
    eprintln!(
        "max {max_r:.3} m, rest {:.3} m, {fallbacks} fallbacks, {:?}",
        p.norm(),
        filter.prediction_stats()
    );
    Flight {
        max_r,
        rest_r: p.norm(),
        fallbacks,
        last_fallback_s,
        prediction: filter.prediction_stats(),
    }
}

const DEAD: InnerLoop = InnerLoop {
    dead_s: 0.25,
    jerk: f64::INFINITY,
};
// A shorter dead time and PSC_JERK_XY's 5 m/s³, as ArduCopter's GUIDED acceleration path
// (which `leash-mavlink identify` reads as about 0.24 s of dead time).
const JERK_LIMITED: InnerLoop = InnerLoop {
    dead_s: 0.15,
    jerk: 5.0,
};

/// Where `check-config` says a vehicle pushed outward comes to rest: L_eff less the rest
/// offset of the steady tube.
fn derived_rest(cfg: &FilterConfig) -> f64 {
    let g = BarrierGains::derive(cfg).unwrap();
    g.l_eff_m - g.rest_offset_m
}

/// The flight came to rest where `check-config` derives, within 0.15 m.
fn assert_rests_where_derived(f: &Flight, cfg: &FilterConfig) {
    let derived = derived_rest(cfg);
    assert!(
        (f.rest_r - derived).abs() < 0.15,
        "rests at {:.3} m, derived {derived:.3} m",
        f.rest_r
    );
}

#[test]
fn through_a_dead_time_the_predicted_filter_holds_the_tether_and_rests_near_it() {
    let f = fly(config(true), &DEAD, 40.0);
    assert!(f.max_r < 13.0, "{:.3} m", f.max_r);
    // The rows of the tube's worst point let it rest 0.8 m short (written for a worst point
    // moving at its own pushed velocity, they rested it at 11.95 m), where the derivation
    // says within 0.15 m.
    assert!(f.rest_r > 12.1, "rests at {:.3} m of 13", f.rest_r);
    assert_rests_where_derived(&f, &config(true));
    assert_eq!(f.fallbacks, 0);
    let p = f.prediction.unwrap();
    assert!(p.predicted > 900 && p.unpredicted <= 8, "{p:?}");
    // A dead time is what the prediction reads: it checks out against every state (the
    // observer's bound covers its own lag model's transients).
    assert!(p.checks > 900 && p.exceeded == 0, "{p:?}");
}

#[test]
fn through_a_jerk_limited_loop_too() {
    let f = fly(config(true), &JERK_LIMITED, 40.0);
    assert!(f.max_r < 13.0, "{:.3} m", f.max_r);
    assert!(f.rest_r > 12.1, "rests at {:.3} m of 13", f.rest_r);
    assert_eq!(f.fallbacks, 0);
}

// ArduCopter's GUIDED acceleration path as `identify` measures it: 0.24 s of dead time, and
// PSC_JERK_XY's 5 m/s³, read as a 0.25 s dead time.
const ARDUCOPTER_LIKE: InnerLoop = InnerLoop {
    dead_s: 0.24,
    jerk: 5.0,
};

#[test]
fn an_undamped_hard_push_through_arducopters_loop_is_held() {
    let f = fly_app(config(true), &ARDUCOPTER_LIKE, &PUSHY, 3.0, 40.0);
    assert!(f.max_r < 13.0, "{:.3} m", f.max_r);
    assert!(f.rest_r > 12.1, "rests at {:.3} m of 13", f.rest_r);
    assert_eq!(f.fallbacks, 0);
}

/// Where the guarantee ends (BARRIER.md): the worst-motion margin reads the inner loop as a
/// first-order lag, and a jerk-limited loop is not one. A 5 m/s³ loop needs 3 s to swing a
/// full brake; without the prediction a point mass driven by the gentle app swings into a
/// growing oscillation and leaves the sphere.
#[test]
fn without_the_prediction_a_jerk_limited_loop_is_not_held() {
    let f = fly(config(false), &ARDUCOPTER_LIKE, 20.0);
    assert!(f.max_r > 13.0, "{:.3} m", f.max_r);
    assert!(f.fallbacks > 100, "{} fallbacks", f.fallbacks);
}

/// A 5 m tether, with the estimate's errors the ArduCopter SITL flights declare.
fn short_tether() -> FilterConfig {
    let mut cfg = config(true);
    cfg.barrier.l_max_m = 5.0;
    cfg.robust.estimate_position_error_m = 0.25;
    cfg.robust.estimate_velocity_error_mps = 0.15;
    cfg
}

/// A 5 m tether: the full lag margin (3.2 m at 2.8 m/s) would leave no envelope speed worth
/// the name, and the speed row's robust tightening would leave none at all. The predicted
/// sphere sets the envelope speed; the ticks without a prediction keep the lag margin's.
#[test]
fn a_short_tether_is_flown_to_its_rest_point() {
    let cfg = short_tether();
    let g = BarrierGains::derive(&cfg).unwrap();
    assert!(
        g.envelope_speed_mps > 1.5 && g.unpredicted_speed_mps < 1.0,
        "{:.2} m/s predicted, {:.2} m/s unpredicted",
        g.envelope_speed_mps,
        g.unpredicted_speed_mps
    );
    // 2 m up, as the SITL flight at 5 m.
    let f = fly_app(cfg.clone(), &DEAD, &GENTLE, 2.0, 40.0);
    assert!(f.max_r < 5.0, "{:.3} m", f.max_r);
    assert_rests_where_derived(&f, &cfg);
    // The start is not in the feasibility proof (BARRIER.md, "Where the guarantee ends"): with
    // the observer's initial bound, 2 m above the winch, the rows cannot all be met, and then
    // the first states are past the ground's curve of the pushed prediction. Nothing after it.
    assert!(
        f.last_fallback_s < 1.0,
        "a fallback at {:.2} s",
        f.last_fallback_s
    );
}

/// A tick the history cannot predict (the first) sees the full lag margin, which covers the
/// motion only up to its own speed: a state faster than that is outside its envelope.
#[test]
fn an_unpredicted_tick_faster_than_its_lag_margin_covers_brakes() {
    let cfg = short_tether();
    let g = BarrierGains::derive(&cfg).unwrap();
    let speed = 0.5 * (g.unpredicted_speed_mps + g.envelope_speed_mps);
    let state = |stamp_ms: u64| VehicleState {
        stamp_ns: stamp_ms * 1_000_000,
        position_m: [1.0, 0.0, 3.0],
        velocity_mps: [-speed, 0.0, 0.0],
        tether_length_m: 10f64.sqrt(),
        ..VehicleState::default()
    };
    let nominal = |stamp_ms: u64| NominalCommand {
        stamp_ns: (stamp_ms + AGE_MS) * 1_000_000,
        ..NominalCommand::default()
    };
    let mut filter = SafetyFilter::new(cfg).unwrap();
    let out = filter.filter(&state(1000), &nominal(1000));
    assert_eq!(
        FilterOutcome::of(&out),
        FilterOutcome::Fallback(FallbackReason::OutsideEnvelope),
        "{out:?}"
    );
    // Braking against the velocity.
    assert!(out.accel_mps2[0] > 0.0, "{out:?}");
}

#[test]
fn the_worst_motion_margin_of_the_same_delay_rests_three_metres_short() {
    let f = fly(config(false), &DEAD, 40.0);
    assert!(f.max_r < 13.0, "{:.3} m", f.max_r);
    assert!(f.rest_r < 10.5, "rests at {:.3} m of 13", f.rest_r);
    assert_eq!(f.prediction, None);
}

/// The inner-loop error as `identify` fits it to ArduCopter's committed steps: 0.4 m/s² while
/// the commands held still over the last second, 0.2 more per m/s² they spread, at most 1.0.
fn step_dependent(mut cfg: FilterConfig) -> FilterConfig {
    cfg.robust.inner_loop_steady_error_mps2 = Some(0.4);
    cfg.robust.inner_loop_error_per_step = 0.2;
    cfg.robust.inner_loop_settle_s = 1.0;
    cfg
}

/// At rest the commands hold still, so the tube is the steady error's: the vehicle rests
/// further out than with the error of any step, where the derivation says, and every state
/// is within the error declared at its commands' spread.
#[test]
fn a_steady_inner_loop_error_rests_the_vehicle_further_out() {
    let constant = fly_app(config(true), &ARDUCOPTER_LIKE, &GENTLE, 3.0, 40.0);
    let cfg = step_dependent(config(true));
    let f = fly_app(cfg.clone(), &ARDUCOPTER_LIKE, &GENTLE, 3.0, 40.0);
    assert!(f.max_r < 13.0, "{:.3} m", f.max_r);
    assert!(
        f.rest_r > constant.rest_r + 0.1,
        "rests at {:.3} m, {:.3} m with the constant error",
        f.rest_r,
        constant.rest_r
    );
    assert_rests_where_derived(&f, &cfg);
    assert_eq!(f.fallbacks, 0);
    let p = f.prediction.unwrap();
    assert!(p.checks > 900 && p.exceeded == 0, "{p:?}");
}

#[test]
fn a_steady_inner_loop_error_still_holds_an_undamped_hard_push() {
    let f = fly_app(
        step_dependent(config(true)),
        &ARDUCOPTER_LIKE,
        &PUSHY,
        3.0,
        40.0,
    );
    assert!(f.max_r < 13.0, "{:.3} m", f.max_r);
    assert_eq!(f.fallbacks, 0);
}

/// The check sees a declaration that leaves the steps out: a jerk-limited loop's transients
/// are far over a steady error with no step term.
#[test]
fn a_steady_error_without_its_step_term_is_caught_by_the_check() {
    let mut cfg = step_dependent(config(true));
    cfg.robust.inner_loop_error_per_step = 0.0;
    cfg.robust.inner_loop_steady_error_mps2 = Some(0.05);
    let f = fly_app(cfg, &ARDUCOPTER_LIKE, &PUSHY, 3.0, 20.0);
    let p = f.prediction.unwrap();
    assert!(p.exceeded > 10, "{p:?}");
}
