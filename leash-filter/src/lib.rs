//! Leash filter: the CBF-QP tether safety filter as a pure library (no I/O, no allocation per
//! tick), usable in-process by an autopilot, the simulator and the benchmarks.
//!
//! ```
//! use leash_filter::prelude::*;
//!
//! let mut filter = SafetyFilter::new(FilterConfig::default()).unwrap();
//! // 0.8 m inside the enforced sphere, drifting outward at 1 m/s, asked to speed up outward.
//! let state = VehicleState { position_m: [12.0, 0.0, 2.0], velocity_mps: [1.0, 0.0, 0.0], ..Default::default() };
//! let nominal = NominalCommand { accel_mps2: [4.0, 0.0, 0.0], ..Default::default() };
//! let safe = filter.filter(&state, &nominal);
//! assert_eq!(safe.status(), Some(CommandStatus::Modified));
//! assert!(safe.accel_mps2[0] < 0.0, "the filter brakes toward the winch");
//! // 3 m/s outward there is past the braking curve: the flagged maximum brake.
//! let fast = VehicleState { velocity_mps: [3.0, 0.0, 0.0], ..state };
//! let brake = filter.filter(&fast, &nominal);
//! assert!(brake.is_fallback() && brake.flags & command_flags::MAX_BRAKE != 0);
//! assert!(brake.accel_mps2[0] < -10.0, "about 11 m/s² of horizontal braking while climbing");
//! ```
//!
//! The barrier formulation, the gain rule and the operating envelope are in `BARRIER.md`.
//!
//! Its dependencies are nalgebra, clarabel (default features off), serde, thiserror and the
//! plain wire types of `leash-contract`; the `toml` feature adds configuration files. No IPC,
//! no logging, no threads: the daemon (`filter-daemon`) is the service around it.

pub mod barrier;
pub mod config;
pub mod dual;
pub mod envelope;
pub mod exact;
pub mod filter;
pub mod gains;
pub mod observer;
pub mod predictor;
pub mod qp;
pub mod supervisor;
pub mod validate;
pub mod validated;

pub use config::{ConfigError, FilterConfig};
pub use filter::{CARRY_LIMIT_S, DrumWatch, FilterOutcome, SafetyFilter};
pub use gains::BarrierGains;
pub use leash_contract as contract;
pub use supervisor::{Arrival, StateAge, Supervisor};

/// The filter and the contract types it reads and writes, in one import.
pub mod prelude {
    pub use crate::{BarrierGains, ConfigError, FilterConfig, FilterOutcome, SafetyFilter};
    pub use leash_contract::prelude::*;
}
