//! The daemon's configuration file: service-loop settings plus the filter's.

use client_sdk::VehicleId;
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

/// Service-loop settings (`[daemon]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct DaemonParams {
    /// Vehicles served when `--vehicle` is not given.
    pub vehicles: Vec<String>,
    /// A state older than this when a nominal command arrives is stale, ms.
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
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads, parses and validates a file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text)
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
        ] {
            let text = format!("[daemon]\n{key} = {value}\n");
            let err = DaemonConfig::from_toml_str(&text).expect_err(&text);
            let named = err.key().unwrap_or_default();
            assert!(named.starts_with(&format!("daemon.{key}")), "{text}: {err}");
        }
        let err =
            DaemonConfig::from_toml_str("[filter.limits]\nmax-tilt-deg = 99.0\n").unwrap_err();
        assert_eq!(err.key(), Some("filter.limits.max-tilt-deg"));
        assert!(matches!(
            DaemonConfig::from_toml_str("[daemon]\nbogus = 1\n"),
            Err(ConfigError::Parse(_))
        ));
    }
}
