//! Test helpers: the library's envelope samplers.
#![allow(unused_imports)]

pub use filter_daemon::envelope::{Rng, envelope_state, nominal_command};
