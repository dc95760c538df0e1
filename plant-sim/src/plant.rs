//! The tethered-UAV plant of the paper (eq. 1, Table 1), written consistently in the inertial
//! frame (z up, winch at the origin). Every deviation from the printed equations is in MODEL.md.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Plant parameters (paper Table 1 plus the values the paper does not give).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct PlantParams {
    /// Vehicle mass, kg.
    pub mass_kg: f64,
    /// Gravity, m/s².
    pub gravity_mps2: f64,
    /// Ixx, Iyy, Izz, kg·m².
    pub inertia_kgm2: [f64; 3],
    /// Linear drag A_x, A_y, A_z, N·s/m.
    pub drag_coeff_nspm: [f64; 3],
    /// Quadratic drag per axis, N·s²/m²: `c·|v_air|·v_air`, as rotors and airframe see it at
    /// speed (0: linear drag only). The filter's model stays linear; the rest is disturbance.
    pub quadratic_drag_nspm2: [f64; 3],
    /// Winch drum radius r_w, m.
    pub winch_radius_m: f64,
    /// Winch friction β_w, N·m·s/rad.
    pub winch_friction_nmspr: f64,
    /// Winch inertia I_w, kg·m².
    pub winch_inertia_kgm2: f64,
    /// Tether stiffness K_t, N/m.
    pub tether_stiffness_npm: f64,
    /// Tether linear density, kg/m (its weight is applied at the vehicle when `tether-weight`).
    pub tether_density_kgpm: f64,
    /// Apply half the paid-out tether's weight at the vehicle.
    pub tether_weight: bool,
    /// Maximum collective thrust over weight (the rotors saturate there).
    pub thrust_to_weight: f64,
    /// The drum motor's torque limit, N·m (none: unlimited). A tension above this over the
    /// drum radius back-drives the drum.
    pub drum_torque_limit_nm: Option<f64>,
    /// The drum's speed limit, both ways, m/s of tether (none: unlimited). Above it the
    /// drum's governor brakes, with no more than the torque limit.
    pub drum_speed_limit_mps: Option<f64>,
    /// The tether's working load T_max, N (none: not judged). The summary counts the ticks
    /// whose true tension exceeds it.
    pub tether_working_load_n: Option<f64>,
}

/// The drum governor's gain on the overspeed, per second of the drum's own inertia: it brings
/// the drum back to its speed limit within a few milliseconds when its torque suffices.
const DRUM_GOVERNOR_PER_S: f64 = 500.0;

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            mass_kg: 2.84,
            gravity_mps2: 9.81,
            inertia_kgm2: [0.5192, 0.4929, 0.0947],
            drag_coeff_nspm: [0.25, 0.25, 0.35],
            quadratic_drag_nspm2: [0.0; 3],
            winch_radius_m: 0.05,
            winch_friction_nmspr: 0.01,
            winch_inertia_kgm2: 0.002,
            tether_stiffness_npm: 1000.0,
            tether_density_kgpm: 0.034,
            tether_weight: true,
            thrust_to_weight: 2.0,
            drum_torque_limit_nm: None,
            drum_speed_limit_mps: None,
            tether_working_load_n: None,
        }
    }
}

/// The plant's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    /// Position, m.
    pub p: Vector3<f64>,
    /// Velocity, m/s.
    pub v: Vector3<f64>,
    /// Roll, pitch, yaw, rad.
    pub euler: Vector3<f64>,
    /// Euler-angle rates (the paper's p, q, r), rad/s.
    pub euler_rate: Vector3<f64>,
    /// Tether length paid out, m (the paper's r_w·ϑ plus an offset, integrated directly).
    pub tether_length_m: f64,
    /// Paying-out speed r_w·ϑ̇, m/s.
    pub tether_rate_mps: f64,
}

/// Actuator inputs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantInput {
    /// Collective thrust U_f, N (clamped to [0, T/W·m·g]).
    pub thrust_n: f64,
    /// Torques U_φ, U_θ, U_ψ, N·m.
    pub torque_nm: Vector3<f64>,
    /// Winch input U_win (acts through the drum radius like the tension does), N.
    pub winch_force_n: f64,
}

impl PlantParams {
    /// Tension of a taut tether, N: `K_t·max(0, ‖p‖ − ℓ)`.
    pub fn tension_n(&self, s: &PlantState) -> f64 {
        self.tether_stiffness_npm * (s.p.norm() - s.tether_length_m).max(0.0)
    }

    /// The force the drum's motor puts on the tether for a commanded `commanded_n` at the
    /// payout speed `rate_mps`, N: the command less the governor's brake above the speed
    /// limit, within the torque limit (both over the drum radius).
    pub fn drum_force_n(&self, commanded_n: f64, rate_mps: f64) -> f64 {
        let rw = self.winch_radius_m;
        let f_max = self.drum_torque_limit_nm.map_or(f64::INFINITY, |t| t / rw);
        let over = self
            .drum_speed_limit_mps
            .map_or(0.0, |v| rate_mps - rate_mps.clamp(-v, v));
        let k_gov = DRUM_GOVERNOR_PER_S * self.winch_inertia_kgm2 / (rw * rw);
        (commanded_n - k_gov * over).clamp(-f_max, f_max)
    }

    /// Rotation body → inertial, ZYX.
    pub fn rotation(euler: &Vector3<f64>) -> Matrix3<f64> {
        *Rotation3::from_euler_angles(euler.x, euler.y, euler.z).matrix()
    }

    /// Time derivative of the state under `input` and `wind_mps` (air velocity).
    pub fn derivative(
        &self,
        s: &PlantState,
        input: &PlantInput,
        wind_mps: &Vector3<f64>,
    ) -> PlantState {
        let m = self.mass_kg;
        let thrust = input
            .thrust_n
            .clamp(0.0, self.thrust_to_weight * m * self.gravity_mps2);
        let r = s.p.norm();
        let tether_dir = if r > 1e-9 { s.p / r } else { Vector3::zeros() };
        let tension = self.tension_n(s);
        let air = s.v - wind_mps;
        let (d, q) = (&self.drag_coeff_nspm, &self.quadratic_drag_nspm2);
        let drag = Vector3::from_fn(|i, _| (d[i] + q[i] * air[i].abs()) * air[i]);
        let tether_weight = if self.tether_weight {
            0.5 * self.tether_density_kgpm * s.tether_length_m.max(0.0) * self.gravity_mps2
        } else {
            0.0
        };
        let force = Self::rotation(&s.euler) * Vector3::z() * thrust
            - Vector3::z() * (m * self.gravity_mps2 + tether_weight)
            - tether_dir * tension
            - drag;
        let [ixx, iyy, izz] = self.inertia_kgm2;
        let (pr, qr, rr) = (s.euler_rate.x, s.euler_rate.y, s.euler_rate.z);
        let ang = Vector3::new(
            (input.torque_nm.x + qr * rr * (iyy - izz)) / ixx,
            (input.torque_nm.y + pr * rr * (izz - ixx)) / iyy,
            (input.torque_nm.z + pr * qr * (ixx - iyy)) / izz,
        );
        // Winch: I_w·ϑ̈ = −β_w·ϑ̇ + r_w·(U_win + T); the tension pays the tether out. U_win is
        // what the drum's motor delivers: within its torque limit, braking above its speed.
        let rw = self.winch_radius_m;
        let theta_dot = s.tether_rate_mps / rw;
        let drum = self.drum_force_n(input.winch_force_n, s.tether_rate_mps);
        let theta_ddot = (-self.winch_friction_nmspr * theta_dot + rw * (drum + tension))
            / self.winch_inertia_kgm2;
        PlantState {
            p: s.v,
            v: force / m,
            euler: s.euler_rate,
            euler_rate: ang,
            tether_length_m: s.tether_rate_mps,
            tether_rate_mps: theta_ddot * rw,
        }
    }

    /// One fixed RK4 step of `dt_s` with the input held.
    pub fn step(
        &self,
        s: &PlantState,
        input: &PlantInput,
        wind_mps: &Vector3<f64>,
        dt_s: f64,
    ) -> PlantState {
        let add = |a: &PlantState, k: &PlantState, h: f64| PlantState {
            p: a.p + k.p * h,
            v: a.v + k.v * h,
            euler: a.euler + k.euler * h,
            euler_rate: a.euler_rate + k.euler_rate * h,
            tether_length_m: a.tether_length_m + k.tether_length_m * h,
            tether_rate_mps: a.tether_rate_mps + k.tether_rate_mps * h,
        };
        let k1 = self.derivative(s, input, wind_mps);
        let k2 = self.derivative(&add(s, &k1, dt_s / 2.0), input, wind_mps);
        let k3 = self.derivative(&add(s, &k2, dt_s / 2.0), input, wind_mps);
        let k4 = self.derivative(&add(s, &k3, dt_s), input, wind_mps);
        let mut next = *s;
        next = add(&next, &k1, dt_s / 6.0);
        next = add(&next, &k2, dt_s / 3.0);
        next = add(&next, &k3, dt_s / 3.0);
        add(&next, &k4, dt_s / 6.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hover_input(p: &PlantParams) -> PlantInput {
        PlantInput {
            thrust_n: p.mass_kg * p.gravity_mps2,
            ..PlantInput::default()
        }
    }

    #[test]
    fn hover_with_a_slack_tether_stays_put() {
        let params = PlantParams {
            tether_weight: false,
            ..PlantParams::default()
        };
        let mut s = PlantState {
            p: Vector3::new(1.0, 2.0, 5.0),
            tether_length_m: 10.0,
            ..PlantState::default()
        };
        for _ in 0..1000 {
            s = params.step(&s, &hover_input(&params), &Vector3::zeros(), 0.001);
        }
        assert!((s.p - Vector3::new(1.0, 2.0, 5.0)).norm() < 1e-9);
        assert_eq!(params.tension_n(&s), 0.0);
    }

    #[test]
    fn a_taut_tether_pulls_toward_the_winch_and_pays_out() {
        let params = PlantParams::default();
        let s = PlantState {
            p: Vector3::new(10.1, 0.0, 0.0),
            tether_length_m: 10.0,
            ..PlantState::default()
        };
        assert!((params.tension_n(&s) - 100.0).abs() < 1e-9);
        let d = params.derivative(&s, &hover_input(&params), &Vector3::zeros());
        assert!(d.v.x < -30.0, "tension 100 N on 2.84 kg");
        assert!(
            d.tether_rate_mps > 0.0,
            "tension torque pays the tether out"
        );
    }

    /// A drum with limits pulled by a fixed tension (the vehicle held 0.05 m past the
    /// paid-out length, the length reset each step), its motor commanded to cancel the
    /// tension and pay out at `push_n` more: the payout speed after 2 s.
    fn drum_speed_after_pull(params: &PlantParams, push_n: f64) -> f64 {
        let mut s = PlantState {
            p: Vector3::new(10.05, 0.0, 0.0),
            tether_length_m: 10.0,
            ..PlantState::default()
        };
        let input = PlantInput {
            winch_force_n: push_n - params.tension_n(&s),
            ..hover_input(params)
        };
        for _ in 0..2000 {
            s = params.step(&s, &input, &Vector3::zeros(), 0.001);
            s.p = Vector3::new(10.05, 0.0, 0.0);
            s.v = Vector3::zeros();
            s.tether_length_m = 10.0;
        }
        s.tether_rate_mps
    }

    #[test]
    fn the_drum_governor_holds_its_speed_limit_while_its_torque_suffices() {
        let params = PlantParams {
            drum_speed_limit_mps: Some(1.5),
            drum_torque_limit_nm: Some(5.0),
            ..PlantParams::default()
        };
        // Tension 50 N against a 100 N drum: the motor cancels it, pushes 20 N more, and the
        // governor stops the drum at its limit.
        let v = drum_speed_after_pull(&params, 20.0);
        assert!(
            (v - 1.5).abs() < 0.05,
            "payout {v} m/s against the 1.5 m/s limit"
        );
        // Unlimited, the same push runs the drum far past it.
        let free = drum_speed_after_pull(&PlantParams::default(), 20.0);
        assert!(free > 3.0, "an unlimited drum paid out at {free} m/s");
    }

    #[test]
    fn a_tension_above_the_drum_torque_back_drives_it() {
        let params = PlantParams {
            drum_speed_limit_mps: Some(1.5),
            // 1 N·m over 0.05 m: 20 N, against the 50 N tension.
            drum_torque_limit_nm: Some(1.0),
            ..PlantParams::default()
        };
        assert_eq!(params.drum_force_n(-1000.0, 0.0), -20.0);
        assert_eq!(
            params.drum_force_n(0.0, 10.0),
            -20.0,
            "the governor brakes at most 20 N"
        );
        let v = drum_speed_after_pull(&params, 0.0);
        assert!(v > 3.0, "the tension back-drove the drum to only {v} m/s");
    }

    #[test]
    fn rk4_is_fourth_order_on_free_fall() {
        let params = PlantParams {
            drag_coeff_nspm: [0.0; 3],
            tether_weight: false,
            ..PlantParams::default()
        };
        let s0 = PlantState {
            p: Vector3::new(0.0, 0.0, 5.0),
            v: Vector3::new(1.0, 0.0, 0.0),
            tether_length_m: 100.0,
            ..Default::default()
        };
        let mut s = s0;
        for _ in 0..1000 {
            s = params.step(&s, &PlantInput::default(), &Vector3::zeros(), 0.001);
        }
        let exact_z = 5.0 - 0.5 * params.gravity_mps2;
        assert!((s.p.z - exact_z).abs() < 1e-9 && (s.p.x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn thrust_along_the_tilted_body_axis() {
        let params = PlantParams::default();
        let s = PlantState {
            euler: Vector3::new(0.0, 0.3, 0.0),
            p: Vector3::new(0.0, 0.0, 3.0),
            tether_length_m: 10.0,
            ..Default::default()
        };
        let d = params.derivative(&s, &hover_input(&params), &Vector3::zeros());
        assert!(d.v.x > 0.0, "positive pitch tilts thrust toward +x");
    }
}
