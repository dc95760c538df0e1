//! The nominal autopilot: the paper's backstepping law per axis (section IV.A) for the virtual
//! accelerations `u_x, u_y, u_z`, an inner loop from `u` to thrust and attitude with backstepping
//! attitude control, and a winch law that keeps the tether slightly slack. It knows nothing of
//! L_max: that is the filter's job.

use crate::plant::{PlantInput, PlantParams, PlantState};
use nalgebra::Vector3;

/// Gains and limits of the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerGains {
    /// Backstepping position gains k1, k2, 1/s.
    pub position: (f64, f64),
    /// The position error fed to the law is clamped to this norm, m: the autopilot's speed
    /// limit (steady approach speed ≈ this × k1·k2/(k1 + k2)), which keeps the flight inside the
    /// filter's envelope speed.
    pub max_position_error_m: f64,
    /// Backstepping attitude gains k1, k2, 1/s.
    pub attitude: (f64, f64),
    /// Tether slack the winch law keeps, m.
    pub winch_slack_m: f64,
    /// Winch length-loop gain, 1/s.
    pub winch_gain_per_s: f64,
}

impl Default for ControllerGains {
    fn default() -> Self {
        Self {
            position: (1.0, 2.0),
            max_position_error_m: 3.0,
            attitude: (12.0, 24.0),
            winch_slack_m: 0.3,
            winch_gain_per_s: 4.0,
        }
    }
}

/// Backstepping for a double integrator `ë = u`: `V1 = ½e²`, `z1 = ė + k1·e`,
/// `ż1 = −k2·z1 − e`, so `u = −(1 + k1·k2)·e − (k1 + k2)·ė`.
pub fn backstepping(e: f64, e_dot: f64, (k1, k2): (f64, f64)) -> f64 {
    -(1.0 + k1 * k2) * e - (k1 + k2) * e_dot
}

/// The nominal virtual acceleration `u_nom` (thrust acceleration less gravity) that tracks
/// `reference` (position, velocity, acceleration), cancelling the drift the autopilot knows:
/// measured tether tension along the tether, drag, and the weight of the paid-out tether.
pub fn nominal_accel(
    gains: &ControllerGains,
    params: &PlantParams,
    s: &PlantState,
    measured_tension_n: f64,
    reference: &(Vector3<f64>, Vector3<f64>, Vector3<f64>),
) -> Vector3<f64> {
    let (r, r_dot, r_ddot) = reference;
    let mut e = s.p - r;
    if e.norm() > gains.max_position_error_m {
        e *= gains.max_position_error_m / e.norm();
    }
    let e_dot = s.v - r_dot;
    let virtual_accel =
        Vector3::from_fn(|i, _| backstepping(e[i], e_dot[i], gains.position)) + r_ddot;
    let dist = s.p.norm();
    let tether_dir = if dist > 1e-9 {
        s.p / dist
    } else {
        Vector3::zeros()
    };
    let drag = Vector3::from_fn(|i, _| params.drag_coeff_nspm[i] * s.v[i]);
    let tether_weight = if params.tether_weight {
        0.5 * params.tether_density_kgpm * s.tether_length_m.max(0.0) * params.gravity_mps2
    } else {
        0.0
    };
    virtual_accel
        + (tether_dir * measured_tension_n.max(0.0) + drag + Vector3::z() * tether_weight)
            / params.mass_kg
}

/// Inner loop: thrust and attitude references from the safe `u`, then backstepping torques.
pub fn inner_loop(
    gains: &ControllerGains,
    params: &PlantParams,
    s: &PlantState,
    u_safe: &Vector3<f64>,
    yaw_ref_rad: f64,
) -> (f64, Vector3<f64>) {
    let a = u_safe + Vector3::z() * params.gravity_mps2;
    let thrust = params.mass_kg * a.norm();
    let z_b = if a.norm() > 1e-6 {
        a / a.norm()
    } else {
        Vector3::z()
    };
    let (sy, cy) = yaw_ref_rad.sin_cos();
    let x_yaw = cy * z_b.x + sy * z_b.y;
    let y_yaw = -sy * z_b.x + cy * z_b.y;
    let roll_ref = (-y_yaw).clamp(-1.0, 1.0).asin();
    let pitch_ref = x_yaw.atan2(z_b.z);
    let refs = Vector3::new(roll_ref, pitch_ref, yaw_ref_rad);
    let [ixx, iyy, izz] = params.inertia_kgm2;
    let inertia = Vector3::new(ixx, iyy, izz);
    let (p, q, r) = (s.euler_rate.x, s.euler_rate.y, s.euler_rate.z);
    // Cancel the gyroscopic coupling of the plant's Euler equations.
    let gyro = Vector3::new(
        q * r * (iyy - izz),
        p * r * (izz - ixx),
        p * q * (ixx - iyy),
    );
    let torque = Vector3::from_fn(|i, _| {
        let e = wrap_angle(s.euler[i] - refs[i]);
        inertia[i] * backstepping(e, s.euler_rate[i], gains.attitude) - gyro[i]
    });
    (thrust, torque)
}

/// What the winch's own controller does (Leash does not command the winch).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WinchLaw {
    /// Hold the paid-out length at distance plus slack.
    Follow,
    /// Hold the drum at the paid-out length it was braked at (a braked drum: it gives way only
    /// when the tension back-drives it, and never winds in; `WinchController` keeps the
    /// length the longest paid out since the brake came on).
    Hold {
        /// The paid-out length when the brake came on, m.
        length_m: f64,
    },
}

/// Winch law: follow (hold the paid-out length at distance plus slack) or hold the drum, at
/// no more than the drum's speed limit, cancelling the measured tension.
pub fn winch_force(
    gains: &ControllerGains,
    params: &PlantParams,
    s: &PlantState,
    measured_tension_n: f64,
    law: WinchLaw,
) -> f64 {
    let dist = s.p.norm();
    let radial_speed = if dist > 1e-9 {
        s.p.dot(&s.v) / dist
    } else {
        0.0
    };
    let length_error = s.tether_length_m - (dist + gains.winch_slack_m);
    let rate_ref = match law {
        WinchLaw::Follow => radial_speed - gains.winch_gain_per_s * length_error,
        // Back to the braked length: the tension feedforward's error (a biased reading) leaves
        // an offset of the length, not a creep of the drum (0.125 m/s per 2 N on the default drum
        // with a rate reference of zero).
        WinchLaw::Hold { length_m } => -gains.winch_gain_per_s * (s.tether_length_m - length_m),
    };
    let limit = params.drum_speed_limit_mps.unwrap_or(f64::INFINITY);
    let rate_ref = rate_ref.clamp(-limit, limit);
    let rw = params.winch_radius_m;
    // I_w·ϑ̈ = −β·ϑ̇ + r_w·(U + T): choose ϑ̈ to drive the rate to its reference in ~50 ms.
    let theta_ddot = (rate_ref - s.tether_rate_mps) / rw * 20.0;
    (params.winch_inertia_kgm2 * theta_ddot + params.winch_friction_nmspr * s.tether_rate_mps / rw)
        / rw
        - measured_tension_n.max(0.0)
}

/// The full actuator command for a safe `u`.
pub fn actuate(
    gains: &ControllerGains,
    params: &PlantParams,
    s: &PlantState,
    u_safe: &Vector3<f64>,
    yaw_ref_rad: f64,
    winch_force_n: f64,
) -> PlantInput {
    let (thrust_n, torque_nm) = inner_loop(gains, params, s, u_safe, yaw_ref_rad);
    PlantInput {
        thrust_n,
        torque_nm,
        winch_force_n,
    }
}

/// Wraps an angle difference into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + two_pi
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backstepping_makes_the_lyapunov_function_decrease() {
        // ë = u with the law: V = ½e² + ½z1², V̇ = −k1e² − k2z1² < 0.
        let (k1, k2) = (1.0, 2.0);
        let (mut e, mut ed) = (2.0, 0.5);
        let v = |e: f64, ed: f64| 0.5 * e * e + 0.5 * (ed + k1 * e).powi(2);
        let mut last = v(e, ed);
        for _ in 0..15_000 {
            let u = backstepping(e, ed, (k1, k2));
            ed += u * 0.001;
            e += ed * 0.001;
            let now = v(e, ed);
            assert!(now <= last + 1e-12);
            last = now;
        }
        assert!(e.abs() < 1e-3);
    }

    #[test]
    fn inner_loop_tilts_toward_the_commanded_acceleration() {
        let params = PlantParams::default();
        let s = PlantState {
            p: Vector3::new(0.0, 0.0, 5.0),
            ..PlantState::default()
        };
        let (thrust, torque) = inner_loop(
            &ControllerGains::default(),
            &params,
            &s,
            &Vector3::new(2.0, 0.0, 0.0),
            0.0,
        );
        assert!(thrust > params.mass_kg * params.gravity_mps2);
        assert!(torque.y > 0.0, "pitch up toward +x");
        assert!(torque.x.abs() < 1e-9);
    }

    #[test]
    fn a_braked_drum_holds_its_length_with_a_biased_tension_reading() {
        // The vehicle held 2 cm past a 10 m paid-out length (20 N), the winch's reading 2 N
        // high: its feedforward over-cancels, and a rate reference of zero crept the drum
        // inward at 0.125 m/s, against a tension it was meant to hold.
        let (gains, params) = (ControllerGains::default(), PlantParams::default());
        let mut s = PlantState {
            p: Vector3::new(10.02, 0.0, 0.0),
            tether_length_m: 10.0,
            ..PlantState::default()
        };
        let law = WinchLaw::Hold { length_m: 10.0 };
        for _ in 0..5000 {
            let reading = params.tension_n(&s) + 2.0;
            let input = PlantInput {
                winch_force_n: winch_force(&gains, &params, &s, reading, law),
                thrust_n: params.mass_kg * params.gravity_mps2,
                torque_nm: Vector3::zeros(),
            };
            s = params.step(&s, &input, &Vector3::zeros(), 0.001);
            s.p = Vector3::new(10.02, 0.0, 0.0);
            s.v = Vector3::zeros();
        }
        assert!(
            (s.tether_length_m - 10.0).abs() < 0.05,
            "the braked drum moved to {} m in 5 s",
            s.tether_length_m
        );
        assert!(s.tether_rate_mps.abs() < 0.01, "{} m/s", s.tether_rate_mps);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for a in [-10.0, -3.2, 0.0, 3.2, 7.0] {
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI && w <= std::f64::consts::PI);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-12
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-12
            );
        }
    }
}
