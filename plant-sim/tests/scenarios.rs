//! Every shipped scenario, in-process: the vehicle stays inside L_max on every tick with the full
//! 6-DOF plant; without the filter the boundary scenarios leave the sphere.

use client_sdk::prelude::*;
use filter_daemon::SafetyFilter;
use nalgebra::Vector3;
use plant_sim::daemon_process::{daemon_binary, start_for_scenario};
use plant_sim::scenario::Scenario;
use plant_sim::sim::{FilterLink, RunSummary, run};
use std::path::PathBuf;
use std::time::Duration;

fn in_process(sc: &Scenario) -> RunSummary {
    let mut cfg = sc.filter_config();
    cfg.solver.time_limit_us = 1_000_000; // wall time is for benchmarks
    let mut link = FilterLink::InProcess(Box::new(SafetyFilter::new(cfg).unwrap()));
    run(sc, &mut link, 0).unwrap().0
}

fn scenarios() -> Vec<Scenario> {
    let list = scenarios_in("scenarios");
    assert!(list.len() >= 5, "the shipped scenarios");
    list
}

fn scenarios_in(sub: &str) -> Vec<Scenario> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(sub);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let list: Vec<_> = files
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| Scenario::from_file(p).unwrap())
        .collect();
    list
}

/// The tether's own limits (issue #21): without a filter each tether scenario breaks one.
/// - On a winch Leash does not command, each carries the tether past its working load, and the
///   dash runs the drum past its speed limit.
/// - On one Leash commands with a slack floor (`commanded-*`, `slack-recovery`), the tether
///   goes slack or stays slack; the commanded pull and dash also go past the working load.
///
/// With the filter (the scenarios declare the working load, the drum's torque and
/// `predict-delay`), the tension stays within the working load and the payout within the
/// drum's limit on every tick; where a floor is asked for, the tether gets taut and stays at
/// least at the floor from then on; and the sphere and the ground hold, without a fallback
/// (the commanded dash, three times faster than its drum sustains, expects flagged maximum
/// brakes where the tether goes taut).
#[test]
fn the_tethers_limits_hold_that_the_scenarios_break_without_the_filter() {
    let list = scenarios_in("scenarios/tether");
    assert!(list.len() >= 5, "the tether scenarios");
    for sc in list {
        let (off, _) = run(&sc, &mut FilterLink::Off, 0).unwrap();
        let on = in_process(&sc);
        println!("{}: off {off:?}\non {on:?}", sc.name);
        let load = sc.vehicle.tether_working_load_n.unwrap();
        let slack_off = off.taut_at_s.is_none() || off.slack_ticks > 0;
        if sc.winch.slack_floor_n.is_some() {
            assert!(
                slack_off,
                "{}: filter off, the tether stayed taut: {off:?}",
                sc.name
            );
            assert!(
                on.taut_at_s.is_some() && on.slack_ticks == 0,
                "{}: {on:?}",
                sc.name
            );
        }
        if sc.name != "slack-recovery" {
            assert!(
                off.tension_over_ticks > 0 && off.max_tension_n > load,
                "{}: filter off, the tension stayed within {load} N: {off:?}",
                sc.name
            );
        }
        if sc.winch.hold_from_s.is_none() {
            assert!(
                off.payout_over_ticks > 0,
                "{}: filter off, the drum stayed within its speed limit: {off:?}",
                sc.name
            );
        }
        assert_eq!(on.tension_over_ticks, 0, "{}: {on:?}", sc.name);
        assert!(on.max_tension_n <= load, "{}: {on:?}", sc.name);
        assert_eq!(on.payout_over_ticks, 0, "{}: {on:?}", sc.name);
        assert_eq!(
            on.violation_ticks + on.ground_violation_ticks,
            0,
            "{}: {on:?}",
            sc.name
        );
        if sc.expect_fallback {
            // Faster than the drum follows (commanded-dash): the maximum brake, flagged.
            assert_eq!(on.fallback_ticks, on.max_brake_ticks, "{}: {on:?}", sc.name);
        } else {
            assert_eq!(on.fallback_ticks, 0, "{}: {on:?}", sc.name);
        }
    }
}

#[test]
fn every_scenario_stays_inside_the_tether_sphere_in_process() {
    for sc in scenarios() {
        let s = in_process(&sc);
        println!("{s:?}");
        assert_eq!(s.violation_ticks, 0, "{}: {s:?}", sc.name);
        assert!(s.max_radius_m <= s.l_max_m, "{}: {s:?}", sc.name);
        assert!(
            s.max_limit_excess_mps2 <= 1e-6,
            "{}: filtered commands within the limits",
            sc.name
        );
        assert_eq!(s.ground_violation_ticks, 0, "{}: {s:?}", sc.name);
        if !sc.expect_fallback {
            assert_eq!(s.fallback_ticks, 0, "{}: {s:?}", sc.name);
        }
        if sc.expect_tracking {
            assert!(
                s.settled_tracking_error_m < 0.05,
                "{}: settled error {}",
                sc.name,
                s.settled_tracking_error_m
            );
            assert_eq!(
                s.modified_ticks, 0,
                "{}: the filter must stay out of the way inside",
                sc.name
            );
        } else {
            assert!(
                s.modified_ticks > 100,
                "{}: the boundary scenarios need the filter",
                sc.name
            );
        }
    }
}

#[test]
fn without_the_filter_the_boundary_scenarios_leave_the_sphere() {
    for sc in scenarios().into_iter().filter(|s| !s.expect_tracking) {
        let (s, _) = run(&sc, &mut FilterLink::Off, 0).unwrap();
        assert!(
            s.max_radius_m > s.l_max_m,
            "{}: filter off reached only {} m",
            sc.name,
            s.max_radius_m
        );
    }
}

/// The filter must settle the vehicle at the boundary without chattering: the filtered command
/// changes no faster than the nominal command does with the filter off (chatter = RMS of the
/// command's rate of change over the second half of the run).
/// Entering at 10 m/s, 4 m inside: far outside the envelope. Every tick whose state is past the
/// braking curve is a flagged maximum brake, and the peak stays within what the cones allow: the
/// horizontal braking limit while climbing (T/W·g·sin tilt) over the distance `v²/(2a)`, plus
/// the inner loop's lag at entry speed.
#[test]
fn a_fast_entry_gets_the_flagged_maximum_brake() {
    let sc = scenarios()
        .into_iter()
        .find(|s| s.name == "fast-entry")
        .unwrap();
    let cfg = sc.filter_config();
    let mut link = FilterLink::InProcess(Box::new(SafetyFilter::new(cfg.clone()).unwrap()));
    let (s, samples) = run(&sc, &mut link, 1).unwrap();
    let v0 = sc.initial.velocity_mps[0];
    let r0 = sc.initial.position_m[0];
    let brake = cfg.limits.thrust_to_weight
        * cfg.vehicle.gravity_mps2
        * cfg.limits.max_tilt_deg.to_radians().sin();
    let physical = r0 + v0 * v0 / (2.0 * brake) + v0 * cfg.barrier.inner_loop_lag_s;
    assert!(s.max_radius_m <= physical, "{s:?} against {physical}");
    assert!(
        s.max_brake_ticks > 0 && s.max_brake_ticks == s.fallback_ticks,
        "{s:?}"
    );
    let unflagged = samples
        .iter()
        // Past the curve by more than the declared velocity noise (+0.05 m/s) radially.
        .filter(|x| {
            let r = Vector3::from(x.p).norm();
            x.tether_curve_m2ps / (2.0 * r) < -(cfg.robust.velocity_noise_mps + 0.05) - 1e-3
        })
        .filter(|x| {
            x.flags & command_flags::MAX_BRAKE == 0 || x.status != CommandStatus::Fallback as u8
        })
        .count();
    assert_eq!(unflagged, 0, "every tick past the braking curve is flagged");
}

#[test]
fn the_filter_adds_no_chatter() {
    // Holding a gusty vehicle at the boundary, the command must follow the disturbance it
    // rejects: allowed is the filter-off chatter plus the declared rate of the disturbance.
    let rate = filter_daemon::FilterConfig::default()
        .robust
        .max_disturbance_rate_mps3;
    for sc in scenarios() {
        let on = in_process(&sc);
        let (off, _) = run(&sc, &mut FilterLink::Off, 0).unwrap();
        assert!(
            on.chatter_mps3 <= off.chatter_mps3 * 1.1 + 0.05 + 0.2 * rate,
            "{}: chatter {} m/s³ with the filter, {} without",
            sc.name,
            on.chatter_mps3,
            off.chatter_mps3
        );
    }
}

/// One scenario in lockstep through a real filter-daemon process gives the same flight as the
/// in-process filter.
#[test]
fn line_scenario_through_the_real_daemon_matches_in_process() {
    let sc = scenarios()
        .into_iter()
        .find(|s| s.name == "line-outside")
        .unwrap();
    let dir = std::env::temp_dir().join(format!("plant-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let vehicle = format!("simtest{}", std::process::id());
    let binary =
        daemon_binary(None).expect("filter-daemon binary (cargo test --workspace builds it)");
    let daemon = start_for_scenario(&binary, &sc, &vehicle, &dir).unwrap();
    let client = Client::builder()
        .vehicle(&vehicle)
        .deadline(Duration::from_millis(200))
        .create()
        .unwrap();
    let mut link = FilterLink::Daemon {
        client: Box::new(client),
        realtime: false,
    };
    let (through_daemon, _) = run(&sc, &mut link, 0).unwrap();
    drop(link);
    daemon.stop().unwrap();
    let local = in_process(&sc);
    assert_eq!(through_daemon.violation_ticks, 0);
    assert_eq!(through_daemon.ground_violation_ticks, 0);
    assert_eq!(through_daemon.fallback_ticks, 0, "{through_daemon:?}");
    assert_eq!(
        through_daemon.min_altitude_m, local.min_altitude_m,
        "lockstep is deterministic"
    );
    assert_eq!(
        through_daemon.max_radius_m, local.max_radius_m,
        "lockstep is deterministic"
    );
    assert_eq!(through_daemon.modified_ticks, local.modified_ticks);
}
