//! Leash filter daemon: the real-time service around the pure filter of `leash-filter`.
//!
//! It serves one [`leash_filter::SafetyFilter`] per vehicle over iceoryx2 shared memory, with a
//! watchdog, latency histograms, diagnostics and `sd_notify` readiness (module [`daemon`]),
//! and replays recorded traffic through the filter offline (module [`replay`]). An autopilot
//! that embeds the filter in-process depends on `leash-filter` alone.

pub mod daemon;
pub mod logging;
pub mod process;
pub mod record;
pub mod replay;
pub mod stats;

pub use leash_filter::{BarrierGains, ConfigError, FilterConfig, FilterOutcome, SafetyFilter};
