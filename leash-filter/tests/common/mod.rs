//! Test helpers: the library's envelope samplers.
#![allow(unused_imports)]

pub use leash_filter::envelope::{Rng, commanded_envelope_state, envelope_state, nominal_command};
