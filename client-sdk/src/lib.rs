//! Leash client SDK: the wire contract shared by the autopilot, `filter-daemon` and `plant-sim`.
//!
//! Everything an integrator needs comes with one import:
//! ```
//! use client_sdk::prelude::*;
//! let state = VehicleState::default();
//! assert_eq!(state.contract_version, CONTRACT_VERSION);
//! ```

pub mod contract;
pub mod service_names;

pub use contract::*;
pub use service_names::{ServiceNames, VehicleId, VehicleIdError};

/// The common surface in one import.
pub mod prelude {
    pub use crate::contract::{
        CONTRACT_VERSION, CommandStatus, DaemonState, Diagnostics, FallbackReason, FilteredCommand,
        LatencySummary, NominalCommand, VehicleState, constraint_bit,
    };
    pub use crate::service_names::{ServiceNames, VehicleId};
}
