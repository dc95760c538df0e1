//! Test helpers: the library's envelope samplers, a client and a hover state.
#![allow(unused_imports, dead_code)]

use client_sdk::prelude::*;
use std::time::Duration;

pub use leash_filter::envelope::{Rng, envelope_state, nominal_command};

/// How long the process tests wait for an answer.
pub const DEADLINE: Duration = Duration::from_millis(200);

/// A client of `vehicle` with the default wait and [`DEADLINE`].
pub fn client(vehicle: &str) -> Client {
    Client::builder()
        .vehicle(vehicle)
        .deadline(DEADLINE)
        .create()
        .unwrap()
}

/// Hovering well inside the tether.
pub fn hover_state() -> VehicleState {
    VehicleState {
        position_m: [2.0, 1.0, 5.0],
        tether_length_m: 6.0,
        ..VehicleState::default()
    }
}
