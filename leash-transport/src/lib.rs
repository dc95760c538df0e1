//! Leash transport: what the daemon and every client share to meet over iceoryx2, and nothing
//! of either.
//! - [`transport`]: the services of one vehicle (names, payloads, buffers, quality of service),
//!   opened alike by whichever side starts first;
//! - [`clock`]: the monotonic clock every stamp of the contract is read on;
//! - [`spin`]: when a hybrid wait stops spinning, for the daemon's wait and the client's.
//!
//! The daemon and `client-sdk` both stand on this crate; neither depends on the other.

pub mod clock;
pub mod spin;
pub mod transport;

pub use clock::monotonic_ns;
