//! The `filter-daemon` child that flies one scenario: the scenario's filter configuration on
//! the shared launcher of `filter_daemon::process`.

use crate::scenario::Scenario;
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
    launch(
        binary,
        scenario,
        dir,
        config(scenario, vehicle, DaemonClock::Stamps),
    )
}

/// Slack on top of the telemetry period for the state's trip to the daemon, ms.
pub const STATE_TRANSPORT_SLACK_MS: f64 = 10.0;

/// [`start_for_scenario`] on the daemon's own monotonic clock, for a vehicle flying in real
/// time (`plant-sim mavlink` behind the MAVLink bridge), whose state arrives as telemetry
/// every `state_period_s`.
///
/// Between two telemetry messages the state the daemon filters with ages by up to a period,
/// so the daemon accepts states up to a period plus [`STATE_TRANSPORT_SLACK_MS`] old (never
/// less than its default), and the filter's margin counts that age (`barrier.state-delay-s`):
/// a state that old is a delay in the loop like any other.
pub fn start_on_wall_clock(
    binary: &Path,
    scenario: &Scenario,
    vehicle: &str,
    dir: &Path,
    state_period_s: f64,
) -> anyhow::Result<DaemonProcess> {
    let mut cfg = config(scenario, vehicle, DaemonClock::Monotonic);
    let max_age_ms = cfg
        .daemon
        .max_state_age_ms
        .max(state_period_s * 1e3 + STATE_TRANSPORT_SLACK_MS);
    cfg.daemon.max_state_age_ms = max_age_ms;
    cfg.filter.barrier.state_delay_s = cfg.filter.barrier.state_delay_s.max(max_age_ms * 1e-3);
    launch(binary, scenario, dir, cfg)
}

/// The daemon configuration that flies `scenario`'s vehicle on `clock`.
fn config(scenario: &Scenario, vehicle: &str, clock: DaemonClock) -> DaemonConfig {
    let mut cfg = DaemonConfig::default();
    cfg.daemon.vehicles = vec![vehicle.to_owned()];
    cfg.filter = scenario.filter_config();
    cfg.daemon.clock = clock;
    cfg
}

fn launch(
    binary: &Path,
    scenario: &Scenario,
    dir: &Path,
    cfg: DaemonConfig,
) -> anyhow::Result<DaemonProcess> {
    DaemonLaunch::new(
        binary,
        cfg,
        dir.join(format!("{}-daemon.toml", scenario.name)),
    )
    .log(dir.join(format!("{}-daemon.log", scenario.name)))
    .spawn()
}
