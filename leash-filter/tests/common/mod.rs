//! Test helpers: the library's envelope samplers.
#![allow(unused_imports)]

pub use leash_filter::envelope::{Rng, envelope_state, nominal_command};
