//! Leash wire contract: the plain `#[repr(C)]` types that the autopilot, `filter-daemon`,
//! `plant-sim` and the pure filter share, the status codes, and the service names.
//!
//! This crate has no dependencies. With the `iceoryx2` feature the message types also derive
//! iceoryx2's `ZeroCopySend` under pinned type names (`leash::VehicleState`, ...), which is what
//! `client-sdk` and the daemon use; the pure filter (`leash-filter`) leaves it off.
//!
//! ```
//! use leash_contract::prelude::*;
//! let state = VehicleState::default();
//! assert_eq!(state.contract_version, CONTRACT_VERSION);
//! ```

pub mod contract;
pub mod service_names;

pub use contract::*;
pub use service_names::{ServiceNames, VehicleId, VehicleIdError};

/// The contract's common surface in one import.
pub mod prelude {
    pub use crate::contract::{
        CONTRACT_VERSION, CommandStatus, DaemonState, Diagnostics, FallbackReason, FilteredCommand,
        LatencySummary, NominalCommand, VehicleState, command_flags, constraint_bit, nominal_flags,
        state_flags,
    };
    pub use crate::service_names::{ServiceNames, VehicleId};
}
