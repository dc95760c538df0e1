//! Configuration: TOML round trip, unknown keys refused, and every out-of-range key named.

use leash_contract::prelude::*;
use leash_filter::{ConfigError, FilterConfig, FilterOutcome, SafetyFilter};

#[test]
fn default_round_trips_through_toml() {
    let cfg = FilterConfig::default();
    let text = toml::to_string(&cfg).unwrap();
    assert_eq!(FilterConfig::from_toml_str(&text).unwrap(), cfg);
    assert!(
        text.contains("l-max-m = 13.0"),
        "keys are kebab-case with units: {text}"
    );
}

#[test]
fn empty_text_is_the_default() {
    assert_eq!(
        FilterConfig::from_toml_str("").unwrap(),
        FilterConfig::default()
    );
}

#[test]
fn unknown_keys_and_wrong_types_are_refused() {
    let err = FilterConfig::from_toml_str("[barrier]\nl-max = 13.0\n").unwrap_err();
    assert!(
        matches!(&err, ConfigError::Parse(m) if m.contains("l-max")),
        "{err}"
    );
    let err = FilterConfig::from_toml_str("[barrier]\nl-max-m = \"long\"\n").unwrap_err();
    assert!(matches!(err, ConfigError::Parse(_)));
}

/// Each key set to a nonsensical value must be refused with that key named.
#[test]
fn every_key_out_of_range_is_named() {
    let cases: &[(&str, &str, &str)] = &[
        ("vehicle", "mass-kg", "0.0"),
        ("vehicle", "mass-kg", "nan"),
        ("vehicle", "gravity-mps2", "-9.81"),
        ("vehicle", "drag-coeff-nspm", "[0.1, -1.0, 0.1]"),
        ("limits", "thrust-to-weight", "0.9"),
        ("limits", "min-thrust-to-weight", "1.5"),
        ("limits", "max-tilt-deg", "95.0"),
        ("barrier", "l-max-m", "-13.0"),
        ("barrier", "ground-z-min-m", "20.0"),
        ("barrier", "envelope-speed-mps", "0.0"),
        ("barrier", "envelope-speed-mps", "9.0"),
        ("barrier", "sample-period-s", "0.0"),
        ("barrier", "inner-loop-lag-s", "2.0"),
        ("barrier", "identified-inner-loop-lag-s", "-0.1"),
        ("barrier", "state-delay-s", "-0.01"),
        ("barrier", "state-delay-s", "2.0"),
        ("barrier", "extra-margin-m", "-1.0"),
        ("barrier", "braking-accel-mps2", "0.0"),
        ("barrier", "braking-accel-mps2", "5.0"),
        ("barrier", "recovery-rate-per-s", "0.0"),
        ("barrier", "curve-smoothing-mps", "-0.5"),
        ("vehicle", "tether-density-kgpm", "-0.1"),
        ("vehicle", "tether-density-kgpm", "0.5"),
        ("vehicle", "tether-weight-fraction", "1.5"),
        ("robust", "max-disturbance-mps2", "-1.0"),
        ("robust", "max-disturbance-mps2", "20.0"),
        ("robust", "max-disturbance-rate-mps3", "nan"),
        ("robust", "tension-error-n", "-2.0"),
        ("robust", "mass-error", "0.9"),
        ("robust", "velocity-noise-mps", "-0.1"),
        ("robust", "accel-noise-mps2", "inf"),
        ("robust", "observer-bandwidth-per-s", "0.0"),
        ("robust", "observer-max-gap-s", "0.0"),
        ("robust", "ground-contact-z-m", "3.0"),
        ("robust", "estimate-position-error-m", "-0.1"),
        ("robust", "estimate-position-error-m", "5.0"),
        ("robust", "estimate-velocity-error-mps", "nan"),
        ("robust", "inner-loop-error-mps2", "-1.0"),
        // The steady error is the error of still commands: more than the error of any is
        // a contradiction.
        ("robust", "inner-loop-steady-error-mps2", "1.5"),
        ("robust", "inner-loop-steady-error-mps2", "nan"),
        ("robust", "inner-loop-error-per-step", "-0.1"),
        ("robust", "inner-loop-settle-s", "0.0"),
        ("envelope", "max-range-m", "5.0"),
        ("envelope", "max-speed-mps", "0.0"),
        ("envelope", "max-roll-pitch-rad", "-1.0"),
        ("envelope", "max-abs-yaw-rad", "0.0"),
        ("envelope", "max-rate-radps", "inf"),
        ("envelope", "max-tether-length-m", "0.0"),
        ("envelope", "max-tension-n", "-1.0"),
        ("envelope", "max-nominal-accel-mps2", "0.0"),
        ("envelope", "max-winch-torque-nm", "0.0"),
        ("solver", "max-iter", "1"),
        ("solver", "time-limit-us", "0"),
        ("solver", "weights", "[1.0, 0.0, 1.0]"),
        ("tether", "working-load-n", "-1.0"),
        // Without barrier.predict-delay, a working load is refused (BARRIER.md, "The
        // tether's tension").
        ("tether", "working-load-n", "100.0"),
        ("tether", "stiffness-npm", "0.0"),
        ("tether", "drum-torque-limit-nm", "nan"),
        ("tether", "drum-radius-m", "0.0"),
        ("tether", "rate-per-s", "0.0"),
        ("tether", "drum-speed-limit-mps", "0.0"),
        ("tether", "drum-inertia-kgm2", "0.0"),
        ("tether", "drum-friction-nmspr", "-0.1"),
        ("tether", "drum-rate-error-mps", "nan"),
        ("tether", "drum-rate-per-s", "0.0"),
        ("tether", "drum-tension-rate-per-s", "inf"),
        ("tether", "slack-recovery-mps", "0.0"),
        ("tether", "drum-weight", "0.0"),
        // Leash commanding the winch needs the drum's rows' data; a slack floor needs Leash
        // to command the winch.
        ("tether", "commands-winch", "true"),
        ("tether", "slack-floor-n", "5.0"),
        ("envelope", "max-tether-rate-mps", "0.0"),
    ];
    for (section, key, value) in cases {
        let text = format!("[{section}]\n{key} = {value}\n");
        let err = FilterConfig::from_toml_str(&text).expect_err(&text);
        let named = err.key().unwrap_or_default();
        assert!(
            named.starts_with(&format!("{section}.{key}")),
            "{text}: named {named:?} ({err})"
        );
        let msg = err.to_string();
        assert!(msg.contains("allowed"), "{msg}");
        // SafetyFilter::new refuses the same config.
        let cfg: FilterConfig = toml::from_str(&text).unwrap();
        assert!(SafetyFilter::new(cfg).is_err());
    }
}

#[test]
fn a_lag_shorter_than_the_identified_one_is_refused() {
    let with = |lag: f64| {
        FilterConfig::from_toml_str(&format!(
            "[barrier]\ninner-loop-lag-s = {lag}\nidentified-inner-loop-lag-s = 0.25\n"
        ))
    };
    let err = with(0.05).unwrap_err();
    assert_eq!(err.key(), Some("barrier.inner-loop-lag-s"), "{err}");
    assert!(err.to_string().contains("identified"), "{err}");
    assert!(with(0.25).is_ok());
    assert!(with(0.3).is_ok());
}

#[test]
fn keep_out_zones_are_checked() {
    let text = "[[keep-out]]\ncenter-m = [1.0, 2.0, 3.0]\nradius-m = -1.0\n";
    assert_eq!(
        FilterConfig::from_toml_str(text).unwrap_err().key(),
        Some("keep-out[0].radius-m")
    );
    let many: String = (0..33)
        .map(|i| format!("[[keep-out]]\ncenter-m = [{i}.0, 0.0, 5.0]\nradius-m = 0.5\n"))
        .collect();
    assert_eq!(
        FilterConfig::from_toml_str(&many).unwrap_err().key(),
        Some("keep-out")
    );
}

#[test]
fn a_state_delay_widens_the_margin_as_lag_does() {
    let margin = |lag: f64, delay: f64| {
        let mut cfg = FilterConfig::default();
        cfg.barrier.sample_period_s = 0.02;
        cfg.barrier.inner_loop_lag_s = lag;
        cfg.barrier.state_delay_s = delay;
        SafetyFilter::new(cfg).unwrap().margin_m()
    };
    let (fresh, delayed) = (margin(0.05, 0.0), margin(0.05, 0.03));
    assert!(
        delayed > fresh + 0.05,
        "{fresh} m, with 30 ms of state age {delayed} m"
    );
    assert!((delayed - margin(0.08, 0.0)).abs() < 1e-9);
}

#[test]
fn the_estimates_declared_errors_widen_the_margin() {
    let filter = |e_p: f64, e_v: f64| {
        let mut cfg = FilterConfig::default();
        cfg.barrier.sample_period_s = 0.02;
        // The envelope speed pinned: derived, it would shrink a little with the margin.
        cfg.barrier.envelope_speed_mps = Some(2.5);
        cfg.robust.estimate_position_error_m = e_p;
        cfg.robust.estimate_velocity_error_mps = e_v;
        SafetyFilter::new(cfg).unwrap()
    };
    let exact = filter(0.0, 0.0);
    let base = exact.margin_m();
    // A position error adds itself.
    assert!((filter(0.25, 0.0).margin_m() - base - 0.25).abs() < 1e-9);
    // A velocity error adds what it takes to stop: e_v·(T_s + τ) + e_v²/(2·a_b).
    let a_b = exact.gains().braking_accel_mps2;
    let want = 0.1 * (0.02 + 0.05) + 0.01 / (2.0 * a_b);
    let got = filter(0.0, 0.1).margin_m() - base;
    assert!((got - want).abs() < 1e-9, "{got} against {want}");
}

#[test]
fn a_state_older_than_its_command_widens_the_margin_by_its_measured_age() {
    let mut cfg = FilterConfig::default();
    cfg.barrier.sample_period_s = 0.02;
    let mut declared = cfg.clone();
    declared.barrier.state_delay_s = 0.03;
    let want = SafetyFilter::new(declared).unwrap().margin_m();
    let mut f = SafetyFilter::new(cfg).unwrap();
    let fresh = f.margin_m();
    let fly = |f: &mut SafetyFilter, age_ns: i64, from: u64| {
        (from..from + 50)
            .map(|k| {
                let stamp_ns = 1_000_000_000 + k * 20_000_000;
                let state = VehicleState {
                    seq: k,
                    stamp_ns,
                    position_m: [2.0, 1.0, 5.0],
                    tether_length_m: 5.5,
                    ..Default::default()
                };
                let nominal = NominalCommand {
                    seq: k,
                    stamp_ns: stamp_ns.saturating_add_signed(age_ns),
                    ..Default::default()
                };
                let out = f.filter(&state, &nominal);
                assert!(
                    !matches!(FilterOutcome::of(&out), FilterOutcome::Fallback(_)),
                    "{out:?}"
                );
                out
            })
            .last()
            .unwrap()
    };
    // Commands stamped as their state: nothing to widen.
    let out = fly(&mut f, 0, 1);
    assert!((f.margin_m() - fresh).abs() < 1e-12);
    assert_eq!(out.flags & command_flags::PERIOD_WIDENED, 0);
    // States 30 ms old when their command is stamped: at least the margin of a declared 30 ms
    // delay (a little more: the envelope speed was proven for the fresh configuration),
    // flagged.
    let out = fly(&mut f, 30_000_000, 100);
    assert!((f.measured_state_delay_s() - 0.03).abs() < 1e-9);
    assert!(
        f.margin_m() >= want && f.margin_m() < want + 0.01,
        "{} m against {want} m",
        f.margin_m()
    );
    assert_ne!(out.flags & command_flags::PERIOD_WIDENED, 0);
    // A state stamped after its command (another clock) is not an age: the peak is left as
    // it was, neither raised nor lowered.
    fly(&mut f, -5_000_000, 200);
    let kept = f.measured_state_delay_s();
    assert!((kept - 0.03).abs() < 1e-9, "{kept}");
}

#[test]
fn a_working_load_needs_the_prediction_and_more_than_the_tension_error() {
    let ok = "[barrier]\npredict-delay = true\n[tether]\nworking-load-n = 100.0\n";
    let cfg = FilterConfig::from_toml_str(ok).unwrap();
    assert_eq!(cfg.tether.tension_limit_n(), Some(100.0));
    assert!(SafetyFilter::new(cfg).unwrap().tension_barrier().is_some());
    // The drum's holding tension caps the limit: 2 N·m over 0.05 m is 40 N.
    let drum = format!("{ok}drum-torque-limit-nm = 2.0\n");
    let cfg = FilterConfig::from_toml_str(&drum).unwrap();
    assert_eq!(cfg.tether.tension_limit_n(), Some(40.0));
    // A limit within the tension reading's error can never be judged.
    let tiny = "[barrier]\npredict-delay = true\n[tether]\nworking-load-n = 1.5\n";
    let err = FilterConfig::from_toml_str(tiny).unwrap_err();
    assert_eq!(err.key(), Some("tether.working-load-n"), "{err}");
    // Without a working load there is no tension row.
    let none = SafetyFilter::new(FilterConfig::default()).unwrap();
    assert!(none.tension_barrier().is_none());
}

#[test]
fn a_commanded_winch_needs_its_limits_and_a_floor_below_the_load() {
    let base = "[barrier]\npredict-delay = true\n[tether]\ncommands-winch = true\n";
    let full = format!(
        "{base}working-load-n = 40.0\ndrum-torque-limit-nm = 5.0\ndrum-speed-limit-mps = 1.0\n"
    );
    let cfg = FilterConfig::from_toml_str(&full).unwrap();
    // The holding tension of a commanded drum keeps back the friction at full speed:
    // (5 − 0.01·1/0.05)/0.05 = 96 N, above the 40 N load.
    assert_eq!(cfg.tether.tension_limit_n(), Some(40.0));
    SafetyFilter::new(cfg).unwrap();
    for (missing, line) in [
        ("tether.working-load-n", "working-load-n = 40.0\n"),
        (
            "tether.drum-torque-limit-nm",
            "drum-torque-limit-nm = 5.0\n",
        ),
        (
            "tether.drum-speed-limit-mps",
            "drum-speed-limit-mps = 1.0\n",
        ),
    ] {
        let err = FilterConfig::from_toml_str(&full.replace(line, "")).unwrap_err();
        assert_eq!(err.key(), Some("tether.commands-winch"), "{err}");
        assert!(err.to_string().contains(missing), "{err}");
    }
    // A floor within twice the reading's error of the load leaves no band.
    for floor in ["0.0", "36.5", "50.0"] {
        let text = format!("{full}slack-floor-n = {floor}\n");
        let err = FilterConfig::from_toml_str(&text).unwrap_err();
        assert_eq!(err.key(), Some("tether.slack-floor-n"), "{floor}: {err}");
    }
    let cfg = FilterConfig::from_toml_str(&format!("{full}slack-floor-n = 8.0\n")).unwrap();
    SafetyFilter::new(cfg).unwrap();
}
