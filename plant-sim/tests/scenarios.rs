//! Every shipped scenario, in-process: the vehicle stays inside L_max on every tick with the full
//! 6-DOF plant; without the filter the boundary scenarios leave the sphere.

use filter_daemon::SafetyFilter;
use plant_sim::scenario::Scenario;
use plant_sim::sim::{FilterLink, filter_config, run};
use std::path::PathBuf;

fn scenarios() -> Vec<Scenario> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios");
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
    assert!(list.len() >= 5, "the shipped scenarios");
    list
}

#[test]
fn every_scenario_stays_inside_the_tether_sphere_in_process() {
    for sc in scenarios() {
        let mut cfg = filter_config(&sc, sc.dt_s);
        cfg.solver.time_limit_us = 1_000_000; // wall time is for benchmarks
        let mut link = FilterLink::InProcess(Box::new(SafetyFilter::new(cfg).unwrap()));
        let (s, _) = run(&sc, &mut link, 0).unwrap();
        println!("{s:?}");
        assert_eq!(s.violation_ticks, 0, "{}: {s:?}", sc.name);
        assert!(s.max_radius_m <= s.l_max_m, "{}: {s:?}", sc.name);
        assert!(
            s.max_limit_excess_mps2 <= 1e-6,
            "{}: filtered commands within the limits",
            sc.name
        );
        assert_eq!(s.fallback_ticks, 0, "{}: {s:?}", sc.name);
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
