//! Input validation: every field of a state or nominal command is checked before it reaches the
//! barrier rows, and each kind of defect has its own reason code.

use crate::config::InputEnvelope;
use leash_contract::{CONTRACT_VERSION, FallbackReason, NominalCommand, VehicleState, state_flags};

fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn norm3(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Checks a state sample. `Ok(())` or the reason it cannot be used.
pub fn check_state(s: &VehicleState, env: &InputEnvelope) -> Result<(), FallbackReason> {
    // A flag bit this contract does not define means the sender speaks another version.
    if s.contract_version != CONTRACT_VERSION || s.flags & !state_flags::KNOWN != 0 {
        return Err(FallbackReason::ContractMismatch);
    }
    let accel = s.measured_accel();
    let rate = s.measured_tether_rate();
    let finite = all_finite(&s.position_m)
        && accel.is_none_or(|a| all_finite(&a))
        && rate.is_none_or(f64::is_finite)
        && all_finite(&s.velocity_mps)
        && all_finite(&s.attitude_rad)
        && all_finite(&s.body_rates_radps)
        && s.tether_length_m.is_finite()
        && s.tether_tension_n.is_finite();
    if !finite {
        return Err(FallbackReason::NonFiniteState);
    }
    if s.tether_length_m < 0.0 {
        return Err(FallbackReason::NegativeTetherLength);
    }
    let inside = norm3(&s.position_m) <= env.max_range_m
        && norm3(&s.velocity_mps) <= env.max_speed_mps
        && s.attitude_rad[0].abs() <= env.max_roll_pitch_rad
        && s.attitude_rad[1].abs() <= env.max_roll_pitch_rad
        && s.attitude_rad[2].abs() <= env.max_abs_yaw_rad
        && s.body_rates_radps
            .iter()
            .all(|r| r.abs() <= env.max_rate_radps)
        && s.tether_length_m <= env.max_tether_length_m
        && (0.0..=env.max_tension_n).contains(&s.tether_tension_n)
        && rate.is_none_or(|r| r.abs() <= env.max_tether_rate_mps)
        && accel.is_none_or(|a| a.iter().all(|x| x.abs() <= env.max_nominal_accel_mps2));
    if !inside {
        return Err(FallbackReason::StateOutOfEnvelope);
    }
    Ok(())
}

/// Checks a nominal command. `Ok(())` or the reason it cannot be used.
pub fn check_nominal(n: &NominalCommand, env: &InputEnvelope) -> Result<(), FallbackReason> {
    if n.contract_version != CONTRACT_VERSION {
        return Err(FallbackReason::ContractMismatch);
    }
    if !(all_finite(&n.accel_mps2) && n.yaw_rad.is_finite() && n.winch_torque_nm.is_finite()) {
        return Err(FallbackReason::NonFiniteNominal);
    }
    let in_range = n
        .accel_mps2
        .iter()
        .all(|a| a.abs() <= env.max_nominal_accel_mps2)
        && n.yaw_rad.abs() <= env.max_abs_yaw_rad
        && n.winch_torque_nm.abs() <= env.max_winch_torque_nm;
    if !in_range {
        return Err(FallbackReason::NominalOutOfRange);
    }
    Ok(())
}
