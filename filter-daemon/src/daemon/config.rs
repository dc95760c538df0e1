//! The daemon's configuration file: service-loop settings plus the filter's.

use leash_contract::VehicleId;
use leash_filter::config::{ConfigError, FilterConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What "now" is when the daemon judges a state's age.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DaemonClock {
    /// CLOCK_MONOTONIC of the host: for real vehicles.
    #[default]
    Monotonic,
    /// The stamp of the nominal command being answered: for simulators that run faster than
    /// real time in lockstep and stamp their samples in simulated time (like ROS `use_sim_time`).
    Stamps,
}

/// How the event loop waits for one vehicle's commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitMode {
    /// Asleep on the command's event: no CPU between commands, one wake-up per command.
    Event,
    /// Learn the command period and spin shortly before each expected command, within
    /// `spin-budget` of the period; asleep otherwise, and asleep for a while when spins miss
    /// or lose their CPU.
    #[default]
    Hybrid,
}

/// `[daemon.wait]`, and each vehicle's override in `[daemon.wait-per-vehicle.<id>]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct WaitParams {
    /// Event or hybrid.
    pub mode: WaitMode,
    /// Largest share of the vehicle's command period the daemon spins for it (0.05: 50 µs
    /// a tick at 1 kHz, 500 µs at 100 Hz).
    pub spin_budget: f64,
    /// Spin from at least this long before the expected command (and as long after), µs,
    /// or four arrival jitters if that is longer; both capped by the budget.
    pub spin_lead_us: f64,
}

impl Default for WaitParams {
    fn default() -> Self {
        Self {
            mode: WaitMode::Hybrid,
            spin_budget: 0.05,
            spin_lead_us: 25.0,
        }
    }
}

/// A vehicle's `[daemon.wait-per-vehicle.<id>]`: the keys it sets replace `[daemon.wait]`'s.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct WaitOverride {
    /// See [`WaitParams::mode`].
    pub mode: Option<WaitMode>,
    /// See [`WaitParams::spin_budget`].
    pub spin_budget: Option<f64>,
    /// See [`WaitParams::spin_lead_us`].
    pub spin_lead_us: Option<f64>,
}

/// Service-loop settings (`[daemon]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct DaemonParams {
    /// Vehicles served when `--vehicle` is not given.
    pub vehicles: Vec<String>,
    /// A state older than this when a nominal command arrives is stale, ms; or 1.5 periods
    /// of the measured state stream when that is longer (`VehicleWorker::max_state_age_ns`).
    pub max_state_age_ms: f64,
    /// A state stamped more than this in the future is stale too, ms.
    pub max_future_skew_ms: f64,
    /// No nominal command for this long starts the watchdog fallback, ms.
    pub watchdog_timeout_ms: f64,
    /// Rate of watchdog fallback commands while the inputs are missing, Hz.
    pub fallback_rate_hz: f64,
    /// Tick latency budget (receipt to publication); slower ticks count as deadline misses, µs.
    pub tick_budget_us: u64,
    /// Period of the latency summary in the log and on diagnostics, s.
    pub summary_period_s: f64,
    /// Period of peer tracking and dead-node cleanup, ms.
    pub housekeeping_period_ms: f64,
    /// The clock state ages are judged by.
    pub clock: DaemonClock,
    /// How the loop waits for commands (every vehicle's default).
    pub wait: WaitParams,
    /// Per-vehicle overrides of `wait`.
    pub wait_per_vehicle: std::collections::BTreeMap<String, WaitOverride>,
}

impl DaemonParams {
    /// The wait parameters of `vehicle`: `[daemon.wait]` with its override applied.
    pub fn wait_for(&self, vehicle: &str) -> WaitParams {
        let mut w = self.wait;
        if let Some(o) = self.wait_per_vehicle.get(vehicle) {
            w.mode = o.mode.unwrap_or(w.mode);
            w.spin_budget = o.spin_budget.unwrap_or(w.spin_budget);
            w.spin_lead_us = o.spin_lead_us.unwrap_or(w.spin_lead_us);
        }
        w
    }
}

impl Default for DaemonParams {
    fn default() -> Self {
        Self {
            vehicles: vec!["uav1".to_owned()],
            max_state_age_ms: 20.0,
            max_future_skew_ms: 5.0,
            watchdog_timeout_ms: 50.0,
            fallback_rate_hz: 100.0,
            tick_budget_us: 250,
            summary_period_s: 5.0,
            housekeeping_period_ms: 100.0,
            clock: DaemonClock::Monotonic,
            wait: WaitParams::default(),
            wait_per_vehicle: std::collections::BTreeMap::new(),
        }
    }
}

/// The whole file: `[daemon]` and `[filter]` with the filter's own sections below it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct DaemonConfig {
    /// Service loop.
    pub daemon: DaemonParams,
    /// The filter.
    pub filter: FilterConfig,
}

fn range(key: &str, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::OutOfRange {
        key: key.into(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

fn positive(key: &str, v: f64, max: f64, unit: &str) -> Result<(), ConfigError> {
    leash_filter::config::check_open(key, v, 0.0, max, unit)
}

impl DaemonConfig {
    /// Parses and validates TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        leash_filter::config::parse_toml(text, Self::validate)
    }

    /// Reads, parses and validates a file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        leash_filter::config::read_toml(path, Self::validate)
    }

    /// Checks every key; the filter section is checked under the `filter.` prefix.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let d = &self.daemon;
        if d.vehicles.is_empty() || d.vehicles.len() > 64 {
            return Err(range(
                "daemon.vehicles",
                format!("{} ids", d.vehicles.len()),
                "1 to 64 vehicle ids",
            ));
        }
        for (i, v) in d.vehicles.iter().enumerate() {
            VehicleId::new(v).map_err(|e| {
                range(
                    &format!("daemon.vehicles[{i}]"),
                    format!("{v:?}"),
                    &e.to_string(),
                )
            })?;
        }
        positive(
            "daemon.max-state-age-ms",
            d.max_state_age_ms,
            10_000.0,
            "ms",
        )?;
        positive(
            "daemon.max-future-skew-ms",
            d.max_future_skew_ms,
            10_000.0,
            "ms",
        )?;
        positive(
            "daemon.watchdog-timeout-ms",
            d.watchdog_timeout_ms,
            10_000.0,
            "ms",
        )?;
        positive(
            "daemon.fallback-rate-hz",
            d.fallback_rate_hz,
            10_000.0,
            "Hz",
        )?;
        if !(1..=1_000_000).contains(&d.tick_budget_us) {
            return Err(range(
                "daemon.tick-budget-us",
                d.tick_budget_us,
                "1 ..= 1000000 µs",
            ));
        }
        positive("daemon.summary-period-s", d.summary_period_s, 3600.0, "s")?;
        positive(
            "daemon.housekeeping-period-ms",
            d.housekeeping_period_ms,
            60_000.0,
            "ms",
        )?;
        let check_wait = |prefix: &str, w: &WaitParams| -> Result<(), ConfigError> {
            positive(
                &format!("{prefix}.spin-budget"),
                w.spin_budget,
                0.5,
                "of the period",
            )?;
            if !(w.spin_lead_us.is_finite() && (0.0..=10_000.0).contains(&w.spin_lead_us)) {
                return Err(range(
                    &format!("{prefix}.spin-lead-us"),
                    w.spin_lead_us,
                    "0 ..= 10000 µs",
                ));
            }
            Ok(())
        };
        check_wait("daemon.wait", &d.wait)?;
        for id in d.wait_per_vehicle.keys() {
            let prefix = format!("daemon.wait-per-vehicle.{id}");
            VehicleId::new(id).map_err(|e| range(&prefix, format!("{id:?}"), &e.to_string()))?;
            check_wait(&prefix, &d.wait_for(id))?;
        }
        self.filter.validate().map_err(|e| match e {
            ConfigError::OutOfRange {
                key,
                value,
                allowed,
            } => ConfigError::OutOfRange {
                key: format!("filter.{key}"),
                value,
                allowed,
            },
            other => other,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vehicle_override_replaces_only_the_keys_it_sets() {
        let cfg = DaemonConfig::from_toml_str(
            "[daemon]\nvehicles = [\"a\", \"b\"]\n[daemon.wait]\nspin-budget = 0.1\n\
             [daemon.wait-per-vehicle.b]\nmode = \"event\"\n",
        )
        .unwrap();
        let a = cfg.daemon.wait_for("a");
        let b = cfg.daemon.wait_for("b");
        assert_eq!((a.mode, a.spin_budget), (WaitMode::Hybrid, 0.1));
        assert_eq!((b.mode, b.spin_budget), (WaitMode::Event, 0.1));
    }

    #[test]
    fn the_shipped_config_is_valid() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/config/filter-daemon.toml"
        );
        let cfg = DaemonConfig::from_file(Path::new(path)).unwrap();
        assert_eq!(
            cfg.filter,
            FilterConfig::default(),
            "the shipped file spells out the defaults"
        );
        assert_eq!(cfg.daemon, DaemonParams::default());
    }

    #[test]
    fn every_daemon_key_out_of_range_is_named() {
        for (key, value) in [
            ("vehicles", "[]"),
            ("vehicles", "[\"a/b\"]"),
            ("max-state-age-ms", "0.0"),
            ("max-future-skew-ms", "-1.0"),
            ("watchdog-timeout-ms", "nan"),
            ("fallback-rate-hz", "0.0"),
            ("tick-budget-us", "0"),
            ("summary-period-s", "1e9"),
            ("housekeeping-period-ms", "-5.0"),
            ("wait.spin-budget", "0.9"),
            ("wait.spin-lead-us", "-1.0"),
        ] {
            let text = match key.split_once('.') {
                Some((table, k)) => format!("[daemon.{table}]\n{k} = {value}\n"),
                None => format!("[daemon]\n{key} = {value}\n"),
            };
            let err = DaemonConfig::from_toml_str(&text).expect_err(&text);
            let named = err.key().unwrap_or_default();
            assert!(named.starts_with(&format!("daemon.{key}")), "{text}: {err}");
        }
        let err =
            DaemonConfig::from_toml_str("[daemon.wait-per-vehicle.uav2]\nspin-budget = 0.0\n")
                .unwrap_err();
        assert_eq!(err.key(), Some("daemon.wait-per-vehicle.uav2.spin-budget"));
        let err =
            DaemonConfig::from_toml_str("[filter.limits]\nmax-tilt-deg = 99.0\n").unwrap_err();
        assert_eq!(err.key(), Some("filter.limits.max-tilt-deg"));
        assert!(matches!(
            DaemonConfig::from_toml_str("[daemon]\nbogus = 1\n"),
            Err(ConfigError::Parse(_))
        ));
    }
}
