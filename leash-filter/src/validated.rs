//! A filter configuration checked whole, once: every key in range (`config`), then the
//! barrier feasible on the declared envelope, which is deriving its gains (`gains`). The
//! filter is built from a [`Validated`] configuration and keeps the gains derived here.

use crate::config::{ConfigError, FilterConfig};
use crate::gains::BarrierGains;

/// A configuration whose every key is in range and whose barrier is feasible, with the gains
/// derived from it.
#[derive(Debug, Clone)]
pub struct Validated {
    config: FilterConfig,
    gains: BarrierGains,
}

impl Validated {
    /// Checks `config` and derives its gains, or names the key that fails.
    pub fn new(config: FilterConfig) -> Result<Self, ConfigError> {
        config.check_fields()?;
        let gains = BarrierGains::derive(&config)?;
        Ok(Self { config, gains })
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.config
    }

    /// The gains derived from it.
    pub fn gains(&self) -> &BarrierGains {
        &self.gains
    }

    /// Both, by value.
    pub fn into_parts(self) -> (FilterConfig, BarrierGains) {
        (self.config, self.gains)
    }
}

impl FilterConfig {
    /// Checks every key against its range, then the derived gains against the feasibility
    /// rule: what [`crate::SafetyFilter::new`] requires.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_fields()?;
        BarrierGains::derive(self).map(|_| ())
    }

    /// Parses TOML text and validates it.
    #[cfg(feature = "toml")]
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        crate::config::parse_toml(text, Self::validate)
    }

    /// Reads, parses and validates a TOML file.
    #[cfg(feature = "toml")]
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        crate::config::read_toml(path, Self::validate)
    }
}
