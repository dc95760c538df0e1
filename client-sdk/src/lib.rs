//! Leash client SDK: the wire contract shared by the autopilot, `filter-daemon` and `plant-sim`.
//!
//! Everything an integrator needs comes with one import:
//! ```
//! use client_sdk::prelude::*;
//! let state = VehicleState::default();
//! assert_eq!(state.contract_version, CONTRACT_VERSION);
//! ```

pub mod client;
pub mod clock;
pub mod contract;
pub mod service_names;
pub mod transport;

pub use client::{Client, ClientBuilder, ClientError};
pub use clock::monotonic_ns;
pub use contract::*;
pub use service_names::{ServiceNames, VehicleId, VehicleIdError};

/// The common surface in one import.
pub mod prelude {
    pub use crate::client::{Client, ClientBuilder, ClientError};
    pub use crate::clock::monotonic_ns;
    pub use crate::contract::{
        CONTRACT_VERSION, CommandStatus, DaemonState, Diagnostics, FallbackReason, FilteredCommand,
        LatencySummary, NominalCommand, VehicleState, command_flags, constraint_bit, state_flags,
    };
    pub use crate::service_names::{ServiceNames, VehicleId};
}
