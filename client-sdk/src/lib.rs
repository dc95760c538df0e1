//! Leash client SDK: the client an autopilot links, over the wire contract of `leash-contract`
//! (re-exported here, so one dependency is enough).
//!
//! Everything an integrator needs comes with one import:
//! ```
//! use client_sdk::prelude::*;
//! let state = VehicleState::default();
//! assert_eq!(state.contract_version, CONTRACT_VERSION);
//! ```

pub mod capi;
pub mod client;
/// Rust only: not part of the C API (cbindgen:ignore).
/// cbindgen:ignore
pub use leash_transport::spin;
/// The transport the daemon shares, re-exported (`leash-transport`).
pub use leash_transport::{clock, transport};

pub use client::{Client, ClientBuilder, ClientError, WaitMode};
pub use clock::monotonic_ns;
pub use leash_contract::contract;
pub use leash_contract::contract::*;
pub use leash_contract::service_names;
pub use leash_contract::service_names::{ServiceNames, VehicleId, VehicleIdError};

/// The common surface in one import.
pub mod prelude {
    pub use crate::client::{Client, ClientBuilder, ClientError, WaitMode};
    pub use crate::clock::monotonic_ns;
    pub use leash_contract::prelude::*;
}
