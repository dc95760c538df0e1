//! Pins the wire layout: a change here must come with a CONTRACT_VERSION bump.

use client_sdk::prelude::*;
use std::mem::{align_of, offset_of, size_of};

#[test]
fn contract_version_is_pinned() {
    assert_eq!(CONTRACT_VERSION, 2);
}

#[test]
fn vehicle_state_layout() {
    assert_eq!(size_of::<VehicleState>(), 168);
    assert_eq!(offset_of!(VehicleState, flags), 4);
    assert_eq!(offset_of!(VehicleState, accel_mps2), 136);
    assert_eq!(offset_of!(VehicleState, tether_rate_mps), 160);
    assert_eq!(align_of::<VehicleState>(), 8);
    assert_eq!(offset_of!(VehicleState, seq), 8);
    assert_eq!(offset_of!(VehicleState, stamp_ns), 16);
    assert_eq!(offset_of!(VehicleState, position_m), 24);
    assert_eq!(offset_of!(VehicleState, velocity_mps), 48);
    assert_eq!(offset_of!(VehicleState, attitude_rad), 72);
    assert_eq!(offset_of!(VehicleState, body_rates_radps), 96);
    assert_eq!(offset_of!(VehicleState, tether_length_m), 120);
    assert_eq!(offset_of!(VehicleState, tether_tension_n), 128);
}

#[test]
fn nominal_command_layout() {
    assert_eq!(size_of::<NominalCommand>(), 64);
    assert_eq!(align_of::<NominalCommand>(), 8);
    assert_eq!(offset_of!(NominalCommand, accel_mps2), 24);
    assert_eq!(offset_of!(NominalCommand, yaw_rad), 48);
    assert_eq!(offset_of!(NominalCommand, winch_torque_nm), 56);
}

#[test]
fn filtered_command_layout() {
    assert_eq!(size_of::<FilteredCommand>(), 184);
    assert_eq!(offset_of!(FilteredCommand, flags), 6);
    assert_eq!(offset_of!(FilteredCommand, disturbance_mps2), 144);
    assert_eq!(offset_of!(FilteredCommand, observer_error_mps2), 168);
    assert_eq!(offset_of!(FilteredCommand, command_period_s), 176);
    assert_eq!(align_of::<FilteredCommand>(), 8);
    assert_eq!(offset_of!(FilteredCommand, status), 4);
    assert_eq!(offset_of!(FilteredCommand, reason), 5);
    assert_eq!(offset_of!(FilteredCommand, seq), 8);
    assert_eq!(offset_of!(FilteredCommand, state_seq), 24);
    assert_eq!(offset_of!(FilteredCommand, nominal_seq), 40);
    assert_eq!(offset_of!(FilteredCommand, accel_mps2), 56);
    assert_eq!(offset_of!(FilteredCommand, active_constraints), 96);
    assert_eq!(offset_of!(FilteredCommand, tether_barrier_m2), 104);
    assert_eq!(offset_of!(FilteredCommand, solve_ns), 128);
    assert_eq!(offset_of!(FilteredCommand, iterations), 136);
}

#[test]
fn diagnostics_layout() {
    assert_eq!(size_of::<LatencySummary>(), 40);
    // v3: the wait mode in the old padding byte, the hybrid wait's figures appended.
    assert_eq!(size_of::<Diagnostics>(), 456);
    assert_eq!(offset_of!(Diagnostics, wait_mode), 5);
    assert_eq!(offset_of!(Diagnostics, learned_period_s), 384);
    assert_eq!(offset_of!(Diagnostics, spin_ns), 432);
    assert_eq!(offset_of!(Diagnostics, bound_exceeded), 328);
    assert_eq!(offset_of!(Diagnostics, margin_m), 352);
    assert_eq!(offset_of!(Diagnostics, disturbance_mps2), 360);
    assert_eq!(align_of::<Diagnostics>(), 8);
    assert_eq!(offset_of!(Diagnostics, fallback_by_reason), 64);
    assert_eq!(offset_of!(Diagnostics, solve), 208);
}

#[test]
fn defaults_carry_the_version() {
    assert_eq!(VehicleState::default().contract_version, CONTRACT_VERSION);
    assert_eq!(NominalCommand::default().contract_version, CONTRACT_VERSION);
    assert_eq!(
        FilteredCommand::default().contract_version,
        CONTRACT_VERSION
    );
    // A default filtered command is a flagged fallback, never an unflagged zero.
    assert!(FilteredCommand::default().is_fallback());
}

#[test]
fn enum_codes_round_trip_and_reject_unknown_bytes() {
    for (i, r) in FallbackReason::ALL.iter().enumerate() {
        assert_eq!(*r as u8 as usize, i);
        assert_eq!(FallbackReason::from_u8(i as u8), Some(*r));
    }
    assert_eq!(FallbackReason::from_u8(200), None);
    for s in [
        CommandStatus::Passthrough,
        CommandStatus::Modified,
        CommandStatus::Fallback,
    ] {
        assert_eq!(CommandStatus::from_u8(s as u8), Some(s));
    }
    assert_eq!(CommandStatus::from_u8(3), None);
    let cmd = FilteredCommand {
        status: 77,
        ..FilteredCommand::default()
    };
    assert!(
        cmd.is_fallback(),
        "an unknown status must be treated as a fallback"
    );
}
