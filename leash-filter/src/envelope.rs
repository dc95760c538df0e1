//! Seeded samplers of the documented operating envelope, for tests, benchmarks and examples.

use crate::barrier::{Radial, TetherBarrier};
use crate::{FilterConfig, SafetyFilter};
use leash_contract::{NominalCommand, VehicleState, state_flags};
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

/// The most tension the envelope admits at `p`, N: the tension whose pull down the tether,
/// `T·z/‖p‖`, is the envelope tension (what the ground row is proven to absorb, BARRIER.md,
/// "The operating envelope"), within the working load where one is declared and within
/// [`ENVELOPE_TENSION_CAP_N`] otherwise.
pub fn envelope_tension_at(filter: &SafetyFilter, p: &Vector3<f64>) -> f64 {
    let pull = filter.gains().envelope_tension_n;
    let cap = filter
        .config()
        .tether
        .tension_limit_n()
        .unwrap_or(ENVELOPE_TENSION_CAP_N);
    if p.z <= 0.0 {
        return cap;
    }
    (pull * p.norm() / p.z).min(cap)
}

/// The highest tension the samplers draw without a working load, N: past any tether the plant
/// flies (its scenarios' working loads are 30 and 60 N).
pub const ENVELOPE_TENSION_CAP_N: f64 = 100.0;

/// A state of the documented operating envelope: inside the tether sphere less margin, above the
/// ground barrier, speed ≤ envelope speed, both ψ1 ≥ 0, the tension's pull down the tether
/// within the envelope tension ([`envelope_tension_at`]).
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
            rng.range(0.0, envelope_tension_at(filter, &p))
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

/// A state of the envelope for a drum Leash commands (`tether.commands-winch` with a working
/// load, a drum speed limit and a slack floor): as [`envelope_state`], farther than 1 m from
/// the winch and as [`unpredicted_envelope_state`], the drum at a
/// speed within its sustained one, the tether taut (from the floor up to `taut_to_n`) or up to
/// 0.3 m slack, and inside every row's set: the tension row's against the sustained speed, the
/// band's ends and the follow row's at the vehicle's rate, the tangential row's, the inward
/// speed's.
pub fn commanded_envelope_state(
    filter: &SafetyFilter,
    rng: &mut Rng,
    taut_to_n: f64,
) -> VehicleState {
    commanded_state_taut_to(filter, rng, |_| taut_to_n)
}

/// As [`commanded_envelope_state`], the tether taut up to what the envelope admits at the
/// vehicle's position ([`envelope_tension_at`]: the pull down the tether within the envelope
/// tension), and slack where that is under the floor.
pub fn commanded_pull_envelope_state(filter: &SafetyFilter, rng: &mut Rng) -> VehicleState {
    commanded_state_taut_to(filter, rng, |p| envelope_tension_at(filter, p))
}

/// As [`commanded_envelope_state`], the tether taut up to the band's top the filter holds at
/// the vehicle's position: what the envelope admits there, or the lowest top where that is
/// more (the floor and the band its rows need, [`SafetyFilter::lowest_band_top_n`]). Past
/// [`commanded_pull_envelope_state`] where the tether is steep: the floor's band is flown at
/// any height.
pub fn commanded_band_state(filter: &SafetyFilter, rng: &mut Rng) -> VehicleState {
    let lowest = filter.lowest_band_top_n().expect("a slack floor");
    commanded_state_taut_to(filter, rng, |p| envelope_tension_at(filter, p).max(lowest))
}

fn commanded_state_taut_to(
    filter: &SafetyFilter,
    rng: &mut Rng,
    taut_to_n: impl Fn(&Vector3<f64>) -> f64,
) -> VehicleState {
    let t = &filter.config().tether;
    let e_max_n = t.tension_limit_n().expect("a working load");
    let tension = *filter.tension_barrier().expect("a working load");
    let k = t.stiffness_npm;
    let (e_max, e_min) = (e_max_n / k, t.slack_floor_n.expect("a slack floor") / k);
    // The drum's speed up to what its rows sustain with the observer exact: at least what any
    // tick's rows allow.
    let v_s = filter
        .drum_sustained_bound_mps()
        .expect("a drum Leash commands");
    let budget = filter.tangent_budget_mps2();
    let alpha_v = t.rate_per_s.min(t.drum_tension_rate_per_s);
    loop {
        let mut s = unpredicted_envelope_state(filter, rng);
        let p = Vector3::from(s.position_m);
        let v = Vector3::from(s.velocity_mps);
        let r = p.norm();
        let rdot = p.dot(&v) / r;
        let v_perp2 = (v.norm_squared() - rdot * rdot).max(0.0);
        let rate = rng.range(-v_s, v_s);
        // Where the top is under the floor, no taut state is in the set: slack only.
        let top = taut_to_n(&p).min(e_max_n) / k;
        let taut = top > e_min && rng.one_in(2);
        let stretch = if taut {
            rng.range(e_min, top)
        } else {
            -rng.range(0.0, 0.3)
        };
        s.tether_length_m = r - stretch;
        s.tether_tension_n = k * stretch.max(0.0);
        s.tether_rate_mps = rate;
        s.flags |= state_flags::TETHER_RATE_VALID;
        let edot = rdot - rate;
        let inside = v_perp2 <= budget * r
            && rdot >= -v_s
            && tension.value(filter.stretch_upper_m(&s), rdot - v_s) >= 0.0
            && edot <= alpha_v * (e_max - stretch)
            && (!taut || edot >= -alpha_v * (stretch - e_min));
        if inside {
            return s;
        }
    }
}

/// A state of the envelope for a winch Leash does not command, its tension row on
/// (`tether.working-load-n`): as [`unpredicted_envelope_state`], half of them on a taut tether
/// up to `taut_to_n` at the vehicle's position, inside the tension row's set. Whether it is
/// also inside the tangential row's set is [`inside_tangent_set`].
pub fn tension_envelope_state(
    filter: &SafetyFilter,
    rng: &mut Rng,
    taut_to_n: impl Fn(&Vector3<f64>) -> f64,
) -> VehicleState {
    let tension = *filter.tension_barrier().expect("a working load");
    loop {
        let mut s = unpredicted_envelope_state(filter, rng);
        let p = Vector3::from(s.position_m);
        let r = p.norm();
        if rng.one_in(2) {
            let t = rng.range(0.0, taut_to_n(&p));
            s.tether_tension_n = t;
            s.tether_length_m = r - t / tension.stiffness_npm;
        }
        let rdot = p.dot(&Vector3::from(s.velocity_mps)) / r;
        if tension.value(filter.stretch_upper_m(&s), rdot) >= 0.0 {
            return s;
        }
    }
}

/// Whether `state` is inside the tangential row's set, `‖v⊥‖² ≤ a_c·r`
/// ([`SafetyFilter::tangent_budget_mps2`]).
pub fn inside_tangent_set(filter: &SafetyFilter, state: &VehicleState) -> bool {
    let p = Vector3::from(state.position_m);
    let v = Vector3::from(state.velocity_mps);
    Radial::of(&p, &v).is_none_or(|q| q.v_perp2 <= filter.tangent_budget_mps2() * q.r)
}

/// A state of [`envelope_state`] farther than 1 m from the winch, no faster than a tick
/// without a prediction admits and inside the braking curve of [`unpredicted_sphere`]: a state
/// the tether row holds whatever the filter's view of it.
pub fn unpredicted_envelope_state(filter: &SafetyFilter, rng: &mut Rng) -> VehicleState {
    let g = filter.gains();
    let lag = unpredicted_sphere(filter);
    loop {
        let s = envelope_state(filter, rng);
        let p = Vector3::from(s.position_m);
        let v = Vector3::from(s.velocity_mps);
        if p.norm() >= 1.0 && v.norm() <= g.unpredicted_speed_mps && lag.curve_margin(&p, &v) >= 0.0
        {
            return s;
        }
    }
}

/// The sphere's barrier on a tick without a prediction (the full lag margin), for samplers of
/// states the filter's tether row holds whatever its view.
pub fn unpredicted_sphere(filter: &SafetyFilter) -> TetherBarrier {
    let g = filter.gains();
    TetherBarrier::new(
        filter.config().barrier.l_max_m - g.unpredicted_margin_m,
        g.braking_accel_mps2,
        g.curve_smoothing_mps,
        g.recovery_rate_per_s,
    )
}

/// `cfg` with `barrier.predict-delay` and a drum Leash commands, as the examples and tests fly
/// it: a 30 N working load, a 1 m/s drum of 5 N·m and an 8 N slack floor.
pub fn commanded_drum(mut cfg: FilterConfig) -> FilterConfig {
    cfg.barrier.predict_delay = true;
    let t = &mut cfg.tether;
    t.working_load_n = Some(30.0);
    t.commands_winch = true;
    t.drum_torque_limit_nm = Some(5.0);
    t.drum_speed_limit_mps = Some(1.0);
    t.slack_floor_n = Some(8.0);
    cfg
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
