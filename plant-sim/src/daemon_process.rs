//! The `filter-daemon` child that flies one scenario: the scenario's filter configuration on
//! the shared launcher of `filter_daemon::process`.

use crate::scenario::Scenario;
use crate::sim::filter_config;
use filter_daemon::daemon::{DaemonClock, DaemonConfig};
pub use filter_daemon::process::{DaemonLaunch, DaemonProcess, daemon_binary};
use std::path::Path;

/// Starts a daemon serving `vehicle` with the scenario's filter, in lockstep (`clock =
/// "stamps"`), its configuration and log in `dir`; returns once it serves.
pub fn start_for_scenario(
    binary: &Path,
    scenario: &Scenario,
    vehicle: &str,
    dir: &Path,
) -> anyhow::Result<DaemonProcess> {
    // Lockstep runs faster than real time: state age is judged by the simulator's own stamps.
    start(binary, scenario, vehicle, dir, DaemonClock::Stamps)
}

/// [`start_for_scenario`] on the daemon's own monotonic clock, for a vehicle flying in real
/// time (`plant-sim mavlink` behind the MAVLink bridge).
pub fn start_on_wall_clock(
    binary: &Path,
    scenario: &Scenario,
    vehicle: &str,
    dir: &Path,
) -> anyhow::Result<DaemonProcess> {
    start(binary, scenario, vehicle, dir, DaemonClock::Monotonic)
}

fn start(
    binary: &Path,
    scenario: &Scenario,
    vehicle: &str,
    dir: &Path,
    clock: DaemonClock,
) -> anyhow::Result<DaemonProcess> {
    let mut cfg = DaemonConfig::default();
    cfg.daemon.vehicles = vec![vehicle.to_owned()];
    cfg.filter = filter_config(scenario);
    cfg.daemon.clock = clock;
    DaemonLaunch::new(
        binary,
        cfg,
        dir.join(format!("{}-daemon.toml", scenario.name)),
    )
    .log(dir.join(format!("{}-daemon.log", scenario.name)))
    .spawn()
}
