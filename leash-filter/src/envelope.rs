//! Seeded samplers of the documented operating envelope, for tests, benchmarks and examples.

use crate::SafetyFilter;
use leash_contract::{NominalCommand, VehicleState};
use nalgebra::Vector3;

/// SplitMix64: small, seeded, reproducible.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// True with probability 1/n.
    pub fn one_in(&mut self, n: u64) -> bool {
        self.next_u64().is_multiple_of(n)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform direction on the unit sphere.
    pub fn direction(&mut self) -> Vector3<f64> {
        loop {
            let v = Vector3::new(
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
            );
            let n = v.norm();
            if n > 1e-3 && n <= 1.0 {
                return v / n;
            }
        }
    }
    /// Uniform in the ball of radius `r`.
    pub fn in_ball(&mut self, r: f64) -> Vector3<f64> {
        self.direction() * r * self.unit().cbrt()
    }
}

/// A state of the documented operating envelope: inside the tether sphere less margin, above the
/// ground barrier, speed ≤ envelope speed, both ψ1 ≥ 0, tension within the envelope tension.
/// Half of the samples are drawn within 1 m of the sphere or the ground, where feasibility is hardest.
/// Draws one state; see the module doc.
pub fn envelope_state(filter: &SafetyFilter, rng: &mut Rng) -> VehicleState {
    let g = *filter.gains();
    let tether = *filter.tether_barrier();
    let ground = *filter.ground_barrier();
    loop {
        let dir = rng.direction();
        let r = match rng.next_u64() % 4 {
            0 | 1 => g.l_eff_m * rng.unit().cbrt(),
            _ => g.l_eff_m - rng.range(0.0, 1.0),
        };
        let mut p = dir * r;
        if rng.one_in(4) {
            p.z = ground.z_min_m + rng.range(0.0, 1.0);
        }
        if p.z < ground.z_min_m || p.norm() > g.l_eff_m {
            continue;
        }
        let v = if rng.one_in(3) {
            rng.direction() * g.envelope_speed_mps
        } else {
            rng.in_ball(g.envelope_speed_mps)
        };
        if tether.curve_margin(&p, &v) < 0.0 || ground.curve_margin(&p, &v) < 0.0 {
            continue;
        }
        let tension = if rng.one_in(2) {
            0.0
        } else {
            rng.range(0.0, g.envelope_tension_n)
        };
        return VehicleState {
            position_m: p.into(),
            velocity_mps: v.into(),
            attitude_rad: [
                rng.range(-0.6, 0.6),
                rng.range(-0.6, 0.6),
                rng.range(-3.0, 3.0),
            ],
            body_rates_radps: [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            ],
            tether_length_m: r + rng.range(0.0, 0.5),
            tether_tension_n: tension,
            ..VehicleState::default()
        };
    }
}

/// A valid nominal command: anything from gentle to well past the input limits.
pub fn nominal_command(rng: &mut Rng) -> NominalCommand {
    let radius = if rng.one_in(2) { 6.0 } else { 30.0 };
    let a = rng.in_ball(radius);
    NominalCommand {
        accel_mps2: a.into(),
        yaw_rad: rng.range(-3.0, 3.0),
        winch_torque_nm: rng.range(-1.0, 1.0),
        ..NominalCommand::default()
    }
}
