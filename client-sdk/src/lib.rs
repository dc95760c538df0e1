//! Leash client SDK: the client an autopilot links, over the wire contract of `leash-contract`
//! (re-exported here, so one dependency is enough).
//!
//! Everything an integrator needs comes with one import:
//! ```
//! use client_sdk::prelude::*;
//! let state = VehicleState::default();
//! assert_eq!(state.contract_version, CONTRACT_VERSION);
//! ```

pub mod client;

/// The system libraries a C or C++ program linking Leash's static library (`libleash.a`, from
/// the `leash-c` crate) needs after it on Linux (what `rustc --print native-static-libs`
/// lists), as linker arguments.
pub const NATIVE_STATIC_LIBS: &[&str] = &[
    "-lgcc_s",
    "-lutil",
    "-lrt",
    "-lpthread",
    "-lm",
    "-ldl",
    "-lc",
];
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
