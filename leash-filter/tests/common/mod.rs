//! Test helpers: the library's envelope samplers.
#![allow(unused_imports)]

pub use leash_filter::envelope::{
    Rng, commanded_band_state, commanded_envelope_state, commanded_pull_envelope_state,
    envelope_state, envelope_tension_at, inside_tangent_set, nominal_command,
    tension_envelope_state, unpredicted_envelope_state,
};
