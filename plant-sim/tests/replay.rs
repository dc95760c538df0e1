//! A simulator run's telemetry replays through `filter-daemon replay` to the same filtered
//! commands, bit for bit: the telemetry is written in the daemon's tick schema, every tick kept.
//! Once with the filter in process, once through a daemon in lockstep.

use filter_daemon::SafetyFilter;
use filter_daemon::daemon::DaemonConfig;
use plant_sim::daemon_process::{daemon_binary, start_for_scenario};
use plant_sim::output::write_telemetry;
use plant_sim::scenario::Scenario;
use plant_sim::sim::{FilterLink, TickSample, run_recorded};
use std::path::{Path, PathBuf};
use std::process::Command;

fn scenario() -> Scenario {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    // Gusts, sensor noise and a boundary: modified, passthrough and observer-driven ticks.
    let mut sc = Scenario::from_file(&dir.join("gusty-boundary.toml")).unwrap();
    sc.duration_s = 6.0;
    sc
}

fn replay_check(dir: &Path, sc: &Scenario, ticks: &[TickSample]) -> String {
    assert!(ticks.len() >= 5000, "{} ticks", ticks.len());
    let modified = ticks
        .iter()
        .filter(|t| t.command.status == client_sdk::CommandStatus::Modified as u8)
        .count();
    assert!(
        modified > 100,
        "the run exercises the filter: {modified} modified ticks"
    );
    let telemetry = dir.join("telemetry.csv");
    write_telemetry(&telemetry, ticks).unwrap();
    let config = dir.join("filter.toml");
    let cfg = DaemonConfig {
        filter: sc.filter_config(),
        ..DaemonConfig::default()
    };
    std::fs::write(&config, toml::to_string(&cfg).unwrap()).unwrap();
    let out = Command::new(daemon_binary(None).unwrap())
        .args(["replay", "--check", "--input"])
        .arg(&telemetry)
        .arg("--output")
        .arg(dir.join("replayed.csv"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let n = ticks.len();
    assert!(
        said.contains(&format!("{n} of {n} reproduced bit for bit")),
        "{said}"
    );
    said
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("leash-replay-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn an_in_process_run_replays_bit_for_bit() {
    let sc = scenario();
    let mut cfg = sc.filter_config();
    cfg.solver.time_limit_us = 1_000_000; // as replay does: no answer depends on machine load
    let mut link = FilterLink::InProcess(Box::new(SafetyFilter::new(cfg).unwrap()));
    let (_, _, ticks) = run_recorded(&sc, &mut link, 0, 1).unwrap();
    replay_check(&scratch("inprocess"), &sc, &ticks);
}

#[test]
fn a_lockstep_run_through_the_daemon_replays_bit_for_bit() {
    let sc = scenario();
    let dir = scratch("lockstep");
    let vehicle = format!("replay{}", std::process::id());
    let binary = daemon_binary(None).unwrap();
    let daemon = start_for_scenario(&binary, &sc, &vehicle, &dir).unwrap();
    let client = client_sdk::Client::builder()
        .vehicle(&vehicle)
        .deadline(std::time::Duration::from_millis(200))
        .create()
        .unwrap();
    let mut link = FilterLink::Daemon {
        client: Box::new(client),
        realtime: false,
    };
    let (_, _, ticks) = run_recorded(&sc, &mut link, 0, 1).unwrap();
    daemon.stop().unwrap();
    replay_check(&dir, &sc, &ticks);
}
