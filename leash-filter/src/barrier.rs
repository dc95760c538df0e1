//! Barrier functions and the constraint rows they give in the decision variable `u`.
//!
//! The plant seen by the filter is `p̈ = u + f(x)` (u: thrust acceleration less gravity, f: drift).
//! Every position barrier here has relative degree two in `u`, so each gives one exponential
//! (high-order) CBF row `ḧ + 2k·ḣ + k²·h ≥ 0`, i.e. `ψ̇1 + k·ψ1 ≥ 0` with `ψ1 = ḣ + k·h`, which is
//! affine in `u` and written as `normalᵀ·u ≤ bound`. The speed barrier has relative degree one.

use crate::config::VehicleParams;
use nalgebra::Vector3;

/// One half-space `normalᵀ·u ≤ bound` in the acceleration space, m/s².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearRow {
    /// Row normal (unit length for barrier rows whose gradient is not tiny).
    pub normal: Vector3<f64>,
    /// Right-hand side, m/s².
    pub bound: f64,
}

impl LinearRow {
    /// A row that every `u` satisfies; used for unused keep-out slots.
    pub const SLACK: LinearRow = LinearRow {
        normal: Vector3::new(0.0, 0.0, 0.0),
        bound: 1.0,
    };

    /// How far `u` violates the row (positive: violated), m/s².
    pub fn residual(&self, u: &Vector3<f64>) -> f64 {
        self.normal.dot(u) - self.bound
    }

    /// Divides the row by `scale` so that the normal has the magnitude of a unit vector.
    fn scaled(normal: Vector3<f64>, bound: f64, scale: f64) -> Self {
        Self {
            normal: normal / scale,
            bound: bound / scale,
        }
    }
}

/// Position norms below this are treated as this, m: keeps rows bounded at the winch.
pub const ROW_SCALE_FLOOR_M: f64 = 0.1;

/// The braking curve `s(h) = sign(h)·(sqrt(4·a·L·|h| + s0²) − s0)` of the tether barrier in
/// `h = L² − ‖p‖²` units (m²/s), and its slope. `s0 = 2·L·v_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrakingCurve {
    /// 4·a·L (tether) or 2·a (ground).
    pub scale: f64,
    /// Smoothing s0.
    pub s0: f64,
}

impl BrakingCurve {
    /// Curve of the tether sphere of radius `l`.
    pub fn tether(braking: f64, l: f64, smoothing: f64) -> Self {
        Self {
            scale: 4.0 * braking * l,
            s0: 2.0 * l * smoothing,
        }
    }

    /// Curve of the ground plane.
    pub fn ground(braking: f64, smoothing: f64) -> Self {
        Self {
            scale: 2.0 * braking,
            s0: smoothing,
        }
    }

    /// s(h).
    pub fn value(&self, h: f64) -> f64 {
        let r = (self.scale * h.abs() + self.s0 * self.s0).sqrt() - self.s0;
        if h >= 0.0 { r } else { -r }
    }

    /// ds/dh.
    pub fn slope(&self, h: f64) -> f64 {
        0.5 * self.scale / (self.scale * h.abs() + self.s0 * self.s0).sqrt()
    }
}

/// The drift acceleration the filter knows: measured tether tension along the tether, the
/// weight of the paid-out tether that hangs on the vehicle, and linear drag, m/s². What it
/// leaves out (wind, nonlinear drag, mass error, sensor errors) the disturbance observer
/// estimates and the robust term covers (BARRIER.md).
pub fn drift_accel(
    position_m: &Vector3<f64>,
    velocity_mps: &Vector3<f64>,
    tension_n: f64,
    tether_length_m: f64,
    vehicle: &VehicleParams,
) -> Vector3<f64> {
    let r = position_m.norm();
    let tether_dir = if r > 1e-9 {
        position_m / r
    } else {
        Vector3::zeros()
    };
    let d = &vehicle.drag_coeff_nspm;
    let drag = Vector3::new(
        d[0] * velocity_mps.x,
        d[1] * velocity_mps.y,
        d[2] * velocity_mps.z,
    );
    let weight = vehicle.tether_weight_fraction
        * vehicle.tether_density_kgpm
        * tether_length_m.max(0.0)
        * vehicle.gravity_mps2;
    -(tension_n.max(0.0) * tether_dir + drag + Vector3::z() * weight) / vehicle.mass_kg
}

/// Tether sphere `h = L² − ‖p‖²` (smooth at the winch, unlike `L − ‖p‖`) with the braking-curve
/// barrier `h_b = s(h) + ḣ ≥ 0`: the outward speed may not exceed what a deceleration `a`
/// can stop before the sphere, `v_out ≲ sqrt(2·a·(L − ‖p‖))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TetherBarrier {
    /// Effective reach (L_max less margin), m.
    pub l_eff_m: f64,
    /// The braking curve s(h).
    pub curve: BrakingCurve,
    /// Rate γ at which h_b may decay, 1/s.
    pub rate_per_s: f64,
}

impl TetherBarrier {
    /// The barrier of radius `l_eff` with deceleration `braking`, smoothing and rate.
    pub fn new(l_eff_m: f64, braking: f64, smoothing: f64, rate_per_s: f64) -> Self {
        Self {
            l_eff_m,
            curve: BrakingCurve::tether(braking, l_eff_m, smoothing),
            rate_per_s,
        }
    }

    /// h, m².
    pub fn value(&self, p: &Vector3<f64>) -> f64 {
        self.l_eff_m * self.l_eff_m - p.norm_squared()
    }

    /// ∇ₚh, m.
    pub fn gradient(&self, p: &Vector3<f64>) -> Vector3<f64> {
        -2.0 * p
    }

    /// ḣ = ∇h·v, m²/s.
    pub fn rate(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
        self.gradient(p).dot(v)
    }

    /// h_b = s(h) + ḣ, m²/s. The envelope requires h_b ≥ 0.
    pub fn curve_margin(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
        self.curve.value(self.value(p)) + self.rate(p, v)
    }

    /// `ḣ_b + γ·h_b ≥ 0` with `ḣ_b = s'(h)·ḣ + ḧ` and `ḧ = −2‖v‖² − 2pᵀ(u + f)`, as
    /// `normalᵀu ≤ bound`, normalised by ‖p‖.
    pub fn row(&self, p: &Vector3<f64>, v: &Vector3<f64>, drift: &Vector3<f64>) -> LinearRow {
        self.row_of_tube(p, v, v, 0.0, drift)
    }

    /// The row of the worst point `(p, v)` of a tube around a moving centre: `p` is the centre
    /// pushed `push_m` outward along `p̂`, `v` its velocity pushed outward by a constant amount,
    /// and the centre moves at `motion` (BARRIER.md, "Prediction over the delay"). The push is
    /// constant, so the worst point moves with the centre: `ḣ = −2pᵀ·motion`, and
    /// `d(pᵀv)/dt = motionᵀv + push·‖motion_⊥‖²/r_c + pᵀ(u + f)` (the push turns with `p̂`, at
    /// `motion_⊥/r_c`, `r_c = ‖p‖ − push`). With `motion = v` and no push it is [`Self::row`].
    pub fn row_of_tube(
        &self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        motion: &Vector3<f64>,
        push_m: f64,
        drift: &Vector3<f64>,
    ) -> LinearRow {
        let h = self.value(p);
        let r = p.norm();
        let turn = if push_m > 0.0 && r > 0.0 {
            let n = p / r;
            let across = motion - n * n.dot(motion);
            push_m * across.norm_squared() / (r - push_m).max(ROW_SCALE_FLOOR_M)
        } else {
            0.0
        };
        let bound = -motion.dot(v) - turn - p.dot(drift)
            + 0.5
                * (self.curve.slope(h) * self.rate(p, motion)
                    + self.rate_per_s * self.curve_margin(p, v));
        LinearRow::scaled(*p, bound, r.max(ROW_SCALE_FLOOR_M))
    }
}

/// Ground plane `h = z − z_min` with the braking-curve barrier `h_b = s(h) + ż ≥ 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundBarrier {
    /// Lowest altitude, m.
    pub z_min_m: f64,
    /// The braking curve s(h).
    pub curve: BrakingCurve,
    /// Rate γ, 1/s.
    pub rate_per_s: f64,
}

impl GroundBarrier {
    /// The barrier at `z_min` with deceleration `braking`, smoothing and rate.
    pub fn new(z_min_m: f64, braking: f64, smoothing: f64, rate_per_s: f64) -> Self {
        Self {
            z_min_m,
            curve: BrakingCurve::ground(braking, smoothing),
            rate_per_s,
        }
    }

    /// h, m.
    pub fn value(&self, p: &Vector3<f64>) -> f64 {
        p.z - self.z_min_m
    }

    /// ∇ₚh (dimensionless).
    pub fn gradient(&self, _p: &Vector3<f64>) -> Vector3<f64> {
        Vector3::z()
    }

    /// h_b = s(h) + ż, m/s.
    pub fn curve_margin(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
        self.curve.value(self.value(p)) + v.z
    }

    /// `s'(h)·ż + ḧ + γ·h_b ≥ 0` with `ḧ = u_z + f_z`, as `−u_z ≤ bound`.
    pub fn row(&self, p: &Vector3<f64>, v: &Vector3<f64>, drift: &Vector3<f64>) -> LinearRow {
        self.row_of_tube(p, v, v, drift)
    }

    /// The row of the worst point `(p, v)` of a tube whose centre moves at `motion` (`p` and
    /// `v` pushed down by constant amounts): `ḣ = motion_z`, `ḧ = u_z + f_z`. With
    /// `motion = v` it is [`Self::row`].
    pub fn row_of_tube(
        &self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        motion: &Vector3<f64>,
        drift: &Vector3<f64>,
    ) -> LinearRow {
        let h = self.value(p);
        LinearRow {
            normal: -Vector3::z(),
            bound: drift.z
                + self.curve.slope(h) * motion.z
                + self.rate_per_s * self.curve_margin(p, v),
        }
    }
}

/// Speeds below this give no speed row (its direction is undefined, and the limit far), m/s.
pub const SPEED_ROW_FLOOR_MPS: f64 = 1e-3;

/// The envelope speed `h = v_max − ‖v‖ ≥ 0`, the one barrier of relative degree one: the proof
/// that the other rows are feasible holds only up to `v_max`, so the filter keeps the vehicle
/// there rather than assuming it. `ḣ = −v̂ᵀ(u + f) ≥ −γ·h`. Its rate is at most `1/(e·s)` for
/// the loop's delay `s` (period, lag and state age), the largest at which a delayed first-order
/// approach does not overshoot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedBarrier {
    /// The envelope speed, m/s.
    pub v_max_mps: f64,
    /// Rate γ, 1/s.
    pub rate_per_s: f64,
}

impl SpeedBarrier {
    /// h, m/s.
    pub fn value(&self, v: &Vector3<f64>) -> f64 {
        self.v_max_mps - v.norm()
    }

    /// `v̂ᵀu ≤ γ·h − v̂ᵀf`; slack when the vehicle is (nearly) at rest.
    pub fn row(&self, v: &Vector3<f64>, drift: &Vector3<f64>) -> LinearRow {
        let speed = v.norm();
        if speed < SPEED_ROW_FLOOR_MPS {
            return LinearRow::SLACK;
        }
        let dir = v / speed;
        LinearRow {
            normal: dir,
            bound: self.rate_per_s * self.value(v) - dir.dot(drift),
        }
    }
}

/// Radial speeds below this give no tension row: at rest the barrier does not change, m/s.
pub const TENSION_ROW_FLOOR_MPS: f64 = 1e-3;

/// The tether's tension `T ≤ T_max` for a drum Leash does not command (BARRIER.md, "The
/// tether's tension"). What the drum does is not known; it is assumed to pay out at some
/// speed `ℓ̇ ≥ 0` and never to reel in, and the worst case is that it holds from now on.
/// Held, with the vehicle braking inward at `a` against a tether of stiffness `K`, the tension
/// of a vehicle of mass `m` moving outward at `ṙ` peaks at
/// `T_peak = −m·a + sqrt((T + m·a)² + m·K·ṙ²)`, and a slack tether (stretch `e < 0`) is met
/// at the speed `sqrt(ṙ² + 2·a·e)`. So the barrier is the braking curve of the tension,
/// `h = (T_max + m·a)² − Φ(e) − m·K·ṙ₊² ≥ 0` with `Φ(e) = (m·a + K·e)²` taut and
/// `(m·a)² + 2·m·K·a·e` slack (C¹ at `e = 0`): the peak stays within `T_max`. It has relative
/// degree one where `ṙ > 0`: `ḣ = −Φ'(e)·ė − 2·m·K·ṙ·r̈` with `ė = ṙ − ℓ̇ ≤ ṙ` and
/// `r̈ = t̂ᵀ(u + f) + ‖v⊥‖²/r`, which gives the row `ḣ ≥ −α·h`, affine in `u`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TensionBarrier {
    /// T_max, N.
    pub limit_n: f64,
    /// K, N/m.
    pub stiffness_npm: f64,
    /// The largest mass the vehicle may have, kg (the peak grows with it).
    pub mass_kg: f64,
    /// The inward braking deceleration the curve assumes, m/s².
    pub braking_mps2: f64,
    /// α, 1/s.
    pub rate_per_s: f64,
}

impl TensionBarrier {
    /// Φ(e) and Φ'(e), N² and N²/m.
    fn phi(&self, stretch_m: f64) -> (f64, f64) {
        let (m, k, a) = (self.mass_kg, self.stiffness_npm, self.braking_mps2);
        if stretch_m >= 0.0 {
            let x = m * a + k * stretch_m;
            (x * x, 2.0 * k * x)
        } else {
            (
                (m * a).powi(2) + 2.0 * m * k * a * stretch_m,
                2.0 * m * k * a,
            )
        }
    }

    /// h at the stretch `e` (‖p‖ − ℓ, m) and the radial speed `ṙ`, N².
    pub fn value(&self, stretch_m: f64, radial_speed_mps: f64) -> f64 {
        let top = self.limit_n + self.mass_kg * self.braking_mps2;
        top * top
            - self.phi(stretch_m).0
            - self.mass_kg * self.stiffness_npm * radial_speed_mps.max(0.0).powi(2)
    }

    /// The tension the vehicle would reach on a held drum if it braked at `a` now, N (0: a
    /// slack tether it never reaches).
    pub fn peak_n(&self, stretch_m: f64, radial_speed_mps: f64) -> f64 {
        let top = self.limit_n + self.mass_kg * self.braking_mps2;
        let h = self.value(stretch_m, radial_speed_mps);
        ((top * top - h).max(0.0).sqrt() - self.mass_kg * self.braking_mps2).max(0.0)
    }

    /// `t̂ᵀu ≤ (α·h − Φ'(e)·ṙ)/(2·m·K·ṙ) − t̂ᵀf − ‖v⊥‖²/r` at position `p`, velocity `v` and
    /// stretch `e` (an upper bound of it); slack while the vehicle does not move outward. The
    /// drum is assumed to pay out at some `ℓ̇ ≥ 0`, so `ṙ` bounds the stretch's rate.
    pub fn row(
        &self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        stretch_m: f64,
        drift: &Vector3<f64>,
    ) -> LinearRow {
        self.row_on_drum(p, v, stretch_m, 0.0, drift)
    }

    /// The row against a drum paying out at `drum_rate_mps`: the curve in the stretch's rate
    /// `ė = ṙ − ℓ̇`, the drum at that speed from now on. For a drum Leash commands this is the
    /// speed it can sustain (its band's top row pays it out as far as that): the row binds
    /// only a vehicle that would outrun the drum. With `drum_rate_mps = 0` it is
    /// [`TensionBarrier::row`].
    pub fn row_on_drum(
        &self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        stretch_m: f64,
        drum_rate_mps: f64,
        drift: &Vector3<f64>,
    ) -> LinearRow {
        let Some(Radial {
            t,
            r,
            rdot,
            v_perp2,
        }) = Radial::of(p, v)
        else {
            return LinearRow::SLACK;
        };
        let edot = rdot - drum_rate_mps;
        if edot < TENSION_ROW_FLOOR_MPS {
            return LinearRow::SLACK;
        }
        let h = self.value(stretch_m, edot);
        let dphi = self.phi(stretch_m).1;
        let c = 2.0 * self.mass_kg * self.stiffness_npm * edot;
        LinearRow {
            normal: t,
            bound: (self.rate_per_s * h - dphi * edot) / c - t.dot(drift) - v_perp2 / r,
        }
    }
}

/// The radial frame of a vehicle at `p` moving at `v`: the tether's direction, the distance,
/// the radial speed and the squared tangential speed; `None` within [`ROW_SCALE_FLOOR_M`] of
/// the winch.
pub(crate) struct Radial {
    pub(crate) t: Vector3<f64>,
    pub(crate) r: f64,
    pub(crate) rdot: f64,
    pub(crate) v_perp2: f64,
}

impl Radial {
    pub(crate) fn of(p: &Vector3<f64>, v: &Vector3<f64>) -> Option<Self> {
        let r = p.norm();
        (r >= ROW_SCALE_FLOOR_M).then(|| {
            let t = p / r;
            let rdot = t.dot(v);
            Self {
                t,
                r,
                rdot,
                v_perp2: (v.norm_squared() - rdot * rdot).max(0.0),
            }
        })
    }
}

/// While a tether is kept taut: the vehicle's inward radial speed within `v_in`, what the drum
/// reels in at most, as a first-order barrier `h = ṙ + v_in ≥ 0`, `r̈ ≥ −α·h`:
/// `−t̂ᵀu ≤ t̂ᵀf + ‖v⊥‖²/r + α·(ṙ + v_in)` at `p`, `v`.
pub fn inward_speed_row(
    p: &Vector3<f64>,
    v: &Vector3<f64>,
    inward_limit_mps: f64,
    rate_per_s: f64,
    drift: &Vector3<f64>,
) -> LinearRow {
    Radial::of(p, v).map_or(LinearRow::SLACK, |q| LinearRow {
        normal: -q.t,
        bound: q.t.dot(drift) + q.v_perp2 / q.r + rate_per_s * (q.rdot + inward_limit_mps),
    })
}

/// Beside a tether the vehicle strains: its tangential speed within what a centripetal budget
/// `a_c` turns at its distance, `h = a_c·r − ‖v⊥‖² ≥ 0`. The tension row asks the vehicle to
/// brake inward by its curve's deceleration plus `‖v⊥‖²/r` (what holding the distance takes);
/// near the winch that term is unbounded, and a vehicle flying past the winch's top at speed
/// would leave the row no input to satisfy. With `‖v⊥‖²/r ≤ a_c` the row asks for at most
/// `a_b + a_c`. First-order: `d/dt‖v⊥‖² = 2·v⊥ᵀ(u + f) − 2·ṙ·‖v⊥‖²/r`, so `ḣ ≥ −γ·h` is
/// `v̂⊥ᵀu ≤ (a_c·ṙ + 2·ṙ·‖v⊥‖²/r + γ·h)/(2·‖v⊥‖) − v̂⊥ᵀf` at `p`, `v`; slack for a vehicle
/// (nearly) without tangential speed.
pub fn tangential_speed_row(
    p: &Vector3<f64>,
    v: &Vector3<f64>,
    budget_mps2: f64,
    rate_per_s: f64,
    drift: &Vector3<f64>,
) -> LinearRow {
    let Some(q) = Radial::of(p, v) else {
        return LinearRow::SLACK;
    };
    let speed = q.v_perp2.sqrt();
    if speed < SPEED_ROW_FLOOR_MPS {
        return LinearRow::SLACK;
    }
    let n = (v - q.t * q.rdot) / speed;
    let h = budget_mps2 * q.r - q.v_perp2;
    LinearRow {
        normal: n,
        bound: (budget_mps2 * q.rdot + 2.0 * q.rdot * q.v_perp2 / q.r + rate_per_s * h)
            / (2.0 * speed)
            - n.dot(drift),
    }
}

/// The deceleration of a slack tether's closing speed as it nears the floor, m/s²: the
/// recovery meets the tether at `sqrt(2·a·e_min)` (0.18 m/s at 8 N on 1000 N/m), not at
/// `tether.slack-recovery-mps`.
pub const SLACK_CONTACT_DECEL_MPS2: f64 = 2.0;

/// The band's top where it follows the vehicle: the stretch, its rate and its acceleration,
/// lower bounds, m, m/s and m/s² ([`DrumTension::pull_top`]). A top that does not move has
/// rate and acceleration 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandTop {
    /// The top's stretch `e_top`, m.
    pub stretch_m: f64,
    /// Its rate `ė_top`, m/s.
    pub rate_mps: f64,
    /// Its acceleration `ë_top`, m/s².
    pub accel_mps2: f64,
}

/// The pull cap on a band's top ([`DrumTension::pull_top`]): the pull down the tether the
/// ground row is proven to absorb, the lowest the top may go, and the errors of the estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PullCap {
    /// The envelope tension `T_env` over the stiffness: the stretch whose tension pulls the
    /// vehicle down by `T_env` on a vertical tether, m.
    pub pull_m: f64,
    /// The lowest top, m: the slack floor plus the band the floor needs, or 0 without one.
    pub lowest_m: f64,
    /// The position's error, m.
    pub position_error_m: f64,
    /// The velocity's error, m/s.
    pub velocity_error_mps: f64,
    /// The acceleration's error: how far what the vehicle realises may be from `accel`, m/s².
    pub accel_error_mps2: f64,
}

/// The tension band a drum Leash commands holds (BARRIER.md, "A drum Leash commands"): the
/// stretch `e = ‖p‖ − ℓ` within `[e_min, e_max]` (`T_min/K`, `T_max/K`), each end a
/// second-order barrier on the drum's acceleration alone, `ḧ + 2·α·ḣ + α²·h ≥ 0` with
/// `ë = r̈ − a_w`. The vehicle's radial acceleration `r̈` is not a variable of these rows but a
/// bounded quantity: what its inner loop realises now, within the observer's and the inner
/// loop's error. The drum has no lag to speak of, so it holds the band; the vehicle's own rows
/// keep it from outrunning the drum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrumTension {
    /// e_max, m: the tension limit over K.
    pub top_m: f64,
    /// e_min, m: the slack floor over K (none: no floor).
    pub floor_m: Option<f64>,
    /// α, 1/s.
    pub rate_per_s: f64,
    /// v_rec, m/s: how fast a slack tether is taken in, at most.
    pub recovery_mps: f64,
}

impl DrumTension {
    /// The band's top at a vehicle at `p` moving at `v` and accelerating at `accel`, capped so
    /// that its pull down the tether stays within what the ground row is proven to absorb
    /// (BARRIER.md, "The pull on the vehicle"): `T·z/r ≤ T_env`, the top
    /// `e_top = min(e_max, max(c·r/z, e_lowest))` with `c = T_env/K`. Where the pull's piece
    /// is the least, it moves with the vehicle: with `f = r/z`,
    /// `ḟ = (ṙ·z − r·ż)/z²` and `f̈ = (r̈·z − r·z̈)/z² − 2·ż·ḟ/z`; the errors of the position,
    /// the velocity and the acceleration lower each (a lower top, rate or acceleration asks
    /// more of the drum). Elsewhere, and within [`ROW_SCALE_FLOOR_M`] of the winch or below
    /// it, the top stands still.
    pub fn pull_top(
        &self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        accel: &Vector3<f64>,
        cap: &PullCap,
    ) -> BandTop {
        let still = |stretch_m: f64| BandTop {
            stretch_m,
            rate_mps: 0.0,
            accel_mps2: 0.0,
        };
        let Some(q) = Radial::of(p, v) else {
            return still(self.top_m);
        };
        if p.z <= cap.position_error_m {
            return still(self.top_m);
        }
        // The lowest `r/z` the position's error allows.
        let f_low = (q.r - cap.position_error_m).max(0.0) / (p.z + cap.position_error_m);
        let top = cap.pull_m * f_low;
        if top >= self.top_m {
            return still(self.top_m);
        }
        if top <= cap.lowest_m {
            return still(cap.lowest_m.min(self.top_m));
        }
        let z = p.z;
        // |∂ḟ/∂v| = |∂f̈/∂p̈| = |t̂·z − r·ẑ|/z² = (horizontal distance)/z².
        let lever = (q.r * q.r - z * z).max(0.0).sqrt() / (z * z);
        let f_dot = (q.rdot * z - q.r * v.z) / (z * z);
        let r_ddot = q.t.dot(accel) + q.v_perp2 / q.r;
        let f_ddot = (r_ddot * z - q.r * accel.z) / (z * z) - 2.0 * v.z * f_dot / z;
        BandTop {
            stretch_m: top,
            rate_mps: cap.pull_m * (f_dot - lever * cap.velocity_error_mps),
            accel_mps2: cap.pull_m * (f_ddot - lever * cap.accel_error_mps2),
        }
    }

    /// The least drum acceleration that keeps `e ≤ e_max`, m/s², from upper bounds of the
    /// stretch, its rate and the vehicle's radial acceleration:
    /// `a_w ≥ r̈ + 2·α·ė − α²·(e_max − e)`.
    pub fn min_accel_mps2(&self, stretch_m: f64, stretch_rate_mps: f64, radial_mps2: f64) -> f64 {
        let a = self.rate_per_s;
        radial_mps2 + 2.0 * a * stretch_rate_mps - a * a * (self.top_m - stretch_m)
    }

    /// The most radial acceleration the vehicle may have for the band's top to stay within a
    /// drum that accelerates at most at `reach_mps2`, m/s²: the top as a second-order barrier
    /// at the vehicle's rate `α_v` with `a_w = reach`, `r̈ ≤ reach + α_v²·(e_max − e) − 2·α_v·ė`
    /// (upper bounds of the stretch and its rate). Inside its set (`ė ≤ α_v·(e_max − e)`)
    /// the drum's own row at `α ≥ α_v` is then within reach: `r̈ + 2·α·ė − α²·(e_max − e) ≤
    /// reach` as `2·(α − α_v)·ė ≤ (α² − α_v²)·(e_max − e)`.
    pub fn follow_radial_max_mps2(
        &self,
        stretch_m: f64,
        stretch_rate_mps: f64,
        reach_mps2: f64,
        rate_per_s: f64,
    ) -> f64 {
        let a = rate_per_s.min(self.rate_per_s);
        reach_mps2 + a * a * (self.top_m - stretch_m) - 2.0 * a * stretch_rate_mps
    }

    /// The most drum acceleration that keeps `e ≥ e_min`, m/s², from lower bounds of the
    /// stretch, its rate and the vehicle's radial acceleration:
    /// `a_w ≤ r̈ + 2·α·ė + α²·(e − e_min)`. `None` without a floor, or below it: a slack tether
    /// is outside the barrier's set, and is recovered by [`DrumTension::recovery_accel_mps2`].
    pub fn max_accel_mps2(
        &self,
        stretch_m: f64,
        stretch_rate_mps: f64,
        radial_mps2: f64,
    ) -> Option<f64> {
        let floor = self.floor_m?;
        let a = self.rate_per_s;
        (stretch_m >= floor)
            .then_some(radial_mps2 + 2.0 * a * stretch_rate_mps + a * a * (stretch_m - floor))
    }

    /// Below the floor: the drum's acceleration that closes the slack, m/s², given the lower
    /// bound of the stretch, the stretch's rate and the vehicle's radial acceleration. The
    /// closing speed it tracks (at the band's rate α) is a braking curve on the gap to the
    /// floor, `ė* = max(v_min, min(v_rec, sqrt(2·a_c·(e_min − e))))` with a_c
    /// [`SLACK_CONTACT_DECEL_MPS2`]: the drum follows the vehicle out at its radial speed less
    /// ė*, and the tether is met slowly enough for the band's rows to take it up:
    /// `a_w = r̈ − α·(ė* − ė)`. `v_min` (`min_closing_mps`) is what the tracking's errors
    /// (the drum's acceleration off by its offset, over α; the rate's reading) could hold
    /// back: at less, the recovery could stall under the floor. `None` without a floor.
    pub fn recovery_accel_mps2(
        &self,
        stretch_m: f64,
        radial_mps2: f64,
        stretch_rate_mps: f64,
        min_closing_mps: f64,
    ) -> Option<f64> {
        let gap = (self.floor_m? - stretch_m).max(0.0);
        let closing = self
            .recovery_mps
            .min((2.0 * SLACK_CONTACT_DECEL_MPS2 * gap).sqrt())
            .max(min_closing_mps);
        Some(radial_mps2 - self.rate_per_s * (closing - stretch_rate_mps))
    }
}

/// A drum Leash commands: `I_w·ϑ̈ = −β·ϑ̇ + r_w·(τ/r_w + T)`, so its acceleration of the
/// paid-out length is `ℓ̈ = (r_w·τ + r_w²·T − β·ℓ̇)/I_w`. The QP's drum variable is `a_w = ℓ̈`;
/// the torque follows from it and the measured tension.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrumModel {
    /// r_w, m.
    pub radius_m: f64,
    /// I_w, kg·m².
    pub inertia_kgm2: f64,
    /// β, N·m·s/rad.
    pub friction_nmspr: f64,
    /// τ_max, N·m.
    pub torque_limit_nm: f64,
    /// v_max, m/s (both ways).
    pub speed_limit_mps: f64,
    /// α of the speed rows, 1/s.
    pub rate_per_s: f64,
}

impl DrumModel {
    /// The drum's acceleration under `torque_nm` at `tension_n` and `rate_mps`, m/s².
    pub fn accel_mps2(&self, torque_nm: f64, tension_n: f64, rate_mps: f64) -> f64 {
        let rw = self.radius_m;
        (rw * torque_nm + rw * rw * tension_n - self.friction_nmspr * rate_mps) / self.inertia_kgm2
    }

    /// The torque that gives the acceleration `accel_mps2` at `tension_n` and `rate_mps`, N·m.
    pub fn torque_nm(&self, accel_mps2: f64, tension_n: f64, rate_mps: f64) -> f64 {
        let rw = self.radius_m;
        (self.inertia_kgm2 * accel_mps2 - rw * rw * tension_n + self.friction_nmspr * rate_mps) / rw
    }

    /// How far the drum's true acceleration may be from the one commanded, m/s²: the tension
    /// reading's error times `r_w²/I_w`.
    pub fn accel_error_mps2(&self, tension_error_n: f64) -> f64 {
        self.radius_m * self.radius_m * tension_error_n / self.inertia_kgm2
    }

    /// The rows on the drum alone, each `c·a_w ≤ b` as `(c, b)`: the payout speed out and in
    /// (`ℓ̇ ≤ v_max`, `ℓ̇ ≥ −v_max` as first-order barriers, robust to the speed reading's error
    /// `rate_error_mps` and the acceleration's `accel_error_mps2`), then the torque's upper and
    /// lower limits (exact: the torque is what Leash sends).
    pub fn rows(
        &self,
        tension_n: f64,
        rate_mps: f64,
        rate_error_mps: f64,
        accel_error_mps2: f64,
    ) -> [(f64, f64); 4] {
        let (v, a) = (self.speed_limit_mps, self.rate_per_s);
        let hi = self.accel_mps2(self.torque_limit_nm, tension_n, rate_mps);
        let lo = self.accel_mps2(-self.torque_limit_nm, tension_n, rate_mps);
        [
            (1.0, a * (v - rate_mps - rate_error_mps) - accel_error_mps2),
            (-1.0, a * (v + rate_mps - rate_error_mps) - accel_error_mps2),
            (1.0, hi),
            (-1.0, -lo),
        ]
    }
}

/// Keep-out sphere, in distance coordinates `h = ‖p − c‖ − R` (the vehicle stays outside), with
/// the braking-curve barrier `h_b = s(h) + ḣ ≥ 0`: the approach speed may not exceed what the
/// braking deceleration stops before the surface, at any distance. (In `‖p − c‖² − R²`
/// coordinates the curve would flatten far away; the centre is inside the forbidden region, so
/// the distance is smooth wherever the barrier matters.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeepOutBarrier {
    /// Centre, m.
    pub center_m: Vector3<f64>,
    /// Radius plus margin, m.
    pub radius_m: f64,
    /// The braking curve s(h) (the ground's: distance coordinates).
    pub curve: BrakingCurve,
    /// Rate γ, 1/s.
    pub rate_per_s: f64,
}

impl KeepOutBarrier {
    /// The barrier of a sphere with deceleration `braking`, smoothing and rate.
    pub fn new(
        center_m: Vector3<f64>,
        radius_m: f64,
        braking: f64,
        smoothing: f64,
        rate_per_s: f64,
    ) -> Self {
        Self {
            center_m,
            radius_m,
            curve: BrakingCurve::ground(braking, smoothing),
            rate_per_s,
        }
    }

    /// h = distance to the surface, m.
    pub fn value(&self, p: &Vector3<f64>) -> f64 {
        (p - self.center_m).norm() - self.radius_m
    }

    /// ∇ₚh: the unit vector away from the centre (dimensionless).
    pub fn gradient(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let d = p - self.center_m;
        d / d.norm().max(ROW_SCALE_FLOOR_M)
    }

    /// h_b = s(h) + ḣ, m/s.
    pub fn curve_margin(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
        self.curve.value(self.value(p)) + self.gradient(p).dot(v)
    }

    /// `s'(h)·ḣ + ḧ + γ·h_b ≥ 0` with `ḧ = n̂ᵀ(u + f) + (‖v‖² − ḣ²)/‖p − c‖`, as
    /// `−n̂ᵀu ≤ bound`.
    pub fn row(&self, p: &Vector3<f64>, v: &Vector3<f64>, drift: &Vector3<f64>) -> LinearRow {
        let dist = (p - self.center_m).norm().max(ROW_SCALE_FLOOR_M);
        let n = self.gradient(p);
        let h = self.value(p);
        let hdot = n.dot(v);
        let centripetal = (v.norm_squared() - hdot * hdot).max(0.0) / dist;
        LinearRow {
            normal: -n,
            bound: n.dot(drift)
                + centripetal
                + self.curve.slope(h) * hdot
                + self.rate_per_s * (self.curve.value(h) + hdot),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-6;

    fn fd_gradient(f: impl Fn(&Vector3<f64>) -> f64, p: &Vector3<f64>) -> Vector3<f64> {
        let mut g = Vector3::zeros();
        for i in 0..3 {
            let mut hi = *p;
            let mut lo = *p;
            hi[i] += EPS;
            lo[i] -= EPS;
            g[i] = (f(&hi) - f(&lo)) / (2.0 * EPS);
        }
        g
    }

    /// Integrates p̈ = u + f for a short time and returns d/dt ψ1 + k ψ1 by central differences.
    fn fd_condition(
        psi1: impl Fn(&Vector3<f64>, &Vector3<f64>) -> f64,
        k: f64,
        p: Vector3<f64>,
        v: Vector3<f64>,
        acc: Vector3<f64>,
    ) -> f64 {
        let dt = 1e-5;
        let at = |t: f64| (p + v * t + 0.5 * acc * t * t, v + acc * t);
        let (p1, v1) = at(dt);
        let (p0, v0) = at(-dt);
        (psi1(&p1, &v1) - psi1(&p0, &v0)) / (2.0 * dt) + k * psi1(&p, &v)
    }

    /// (position, velocity, input, drift) samples.
    type Sample = (Vector3<f64>, Vector3<f64>, Vector3<f64>, Vector3<f64>);

    fn samples() -> Vec<Sample> {
        vec![
            (
                Vector3::new(3.0, -4.0, 5.0),
                Vector3::new(1.0, 0.5, -0.3),
                Vector3::new(0.2, -1.0, 0.7),
                Vector3::new(-0.1, 0.2, -0.3),
            ),
            (
                Vector3::new(0.05, 0.0, 0.02),
                Vector3::new(-2.0, 1.0, 0.0),
                Vector3::new(1.5, 0.0, -2.0),
                Vector3::new(0.0, 0.0, -0.5),
            ),
            (
                Vector3::new(-9.0, 7.0, 3.0),
                Vector3::new(0.0, 0.0, 0.0),
                Vector3::new(-3.0, 2.0, 1.0),
                Vector3::new(0.4, -0.4, -0.1),
            ),
        ]
    }

    #[test]
    fn tether_value_gradient_and_row_match_finite_differences() {
        let b = TetherBarrier::new(12.7, 1.5, 0.5, 2.0);
        for (p, v, u, f) in samples() {
            let g = fd_gradient(|x| b.value(x), &p);
            assert!(
                (g - b.gradient(&p)).norm() < 1e-5,
                "gradient {g} vs {}",
                b.gradient(&p)
            );
            // ḣ is the gradient along v.
            let hdot = (b.value(&(p + v * EPS)) - b.value(&(p - v * EPS))) / (2.0 * EPS);
            assert!((hdot - b.rate(&p, &v)).abs() < 1e-5);
            // The row's slack equals the CBF condition ψ̇1 + kψ1 up to the row scale.
            let row = b.row(&p, &v, &f);
            let cond = fd_condition(|x, y| b.curve_margin(x, y), b.rate_per_s, p, v, u + f);
            let scale = 2.0 * p.norm().max(ROW_SCALE_FLOOR_M);
            assert!(
                ((row.bound - row.normal.dot(&u)) * scale - cond).abs() < 1e-4 * (1.0 + cond.abs())
            );
        }
    }

    #[test]
    fn ground_value_gradient_and_row_match_finite_differences() {
        let b = GroundBarrier::new(0.5, 1.5, 0.5, 2.0);
        for (p, v, u, f) in samples() {
            assert!((fd_gradient(|x| b.value(x), &p) - b.gradient(&p)).norm() < 1e-6);
            let row = b.row(&p, &v, &f);
            let cond = fd_condition(|x, y| b.curve_margin(x, y), b.rate_per_s, p, v, u + f);
            assert!(((row.bound - row.normal.dot(&u)) - cond).abs() < 1e-4 * (1.0 + cond.abs()));
        }
    }

    /// ψ̇1 + kψ1 of `psi1` at the worst point of a tube (the centre pushed by `push` along
    /// `dir(centre)` in position and `push_v` in velocity), the centre moving under `acc`.
    fn fd_tube_condition(
        psi1: impl Fn(&Vector3<f64>, &Vector3<f64>) -> f64,
        dir: impl Fn(&Vector3<f64>) -> Vector3<f64>,
        k: f64,
        (p, v): (Vector3<f64>, Vector3<f64>),
        (push, push_v): (f64, f64),
        acc: Vector3<f64>,
    ) -> f64 {
        let worst = |t: f64| {
            let (pc, vc) = (p + v * t + 0.5 * acc * t * t, v + acc * t);
            let n = dir(&pc);
            psi1(&(pc + n * push), &(vc + n * push_v))
        };
        let dt = 1e-5;
        (worst(dt) - worst(-dt)) / (2.0 * dt) + k * worst(0.0)
    }

    #[test]
    fn tube_rows_are_the_condition_at_the_tubes_worst_point() {
        let t = TetherBarrier::new(12.7, 1.5, 0.5, 2.0);
        let g = GroundBarrier::new(0.5, 1.5, 0.5, 2.0);
        let (push, push_v) = (0.07, 0.49);
        // Within ROW_SCALE_FLOOR_M of the winch the push's turning rate is floored (the row
        // is slack there by orders of magnitude); the samples beyond it are exact.
        for (p, v, u, f) in samples()
            .into_iter()
            .filter(|s| s.0.norm() > ROW_SCALE_FLOOR_M)
        {
            let n = p.normalize();
            let (pw, vw) = (p + n * push, v + n * push_v);
            let row = t.row_of_tube(&pw, &vw, &v, push, &f);
            let cond = fd_tube_condition(
                |x, y| t.curve_margin(x, y),
                |c| c.normalize(),
                t.rate_per_s,
                (p, v),
                (push, push_v),
                u + f,
            );
            let scale = 2.0 * pw.norm().max(ROW_SCALE_FLOOR_M);
            let slack = (row.bound - row.normal.dot(&u)) * scale;
            assert!(
                (slack - cond).abs() < 1e-4 * (1.0 + cond.abs()),
                "{slack} vs {cond}"
            );
            // The row of the worst point as if it moved at its own (pushed) velocity is not
            // this condition: the test tells the two apart.
            let still = (t.row(&pw, &vw, &f).bound - row.normal.dot(&u)) * scale;
            assert!((still - cond).abs() > 0.1, "{still} vs {cond}");

            let down = -Vector3::z();
            let (pg, vg) = (p + down * push, v + down * push_v);
            let row = g.row_of_tube(&pg, &vg, &v, &f);
            let cond = fd_tube_condition(
                |x, y| g.curve_margin(x, y),
                |_| down,
                g.rate_per_s,
                (p, v),
                (push, push_v),
                u + f,
            );
            let slack = row.bound - row.normal.dot(&u);
            assert!(
                (slack - cond).abs() < 1e-4 * (1.0 + cond.abs()),
                "{slack} vs {cond}"
            );
        }
    }

    #[test]
    fn tangential_speed_row_matches_finite_differences() {
        let (budget, rate) = (0.7, 3.0);
        let h = |p: &Vector3<f64>, v: &Vector3<f64>| {
            let r = p.norm();
            let rdot = p.dot(v) / r;
            budget * r - (v.norm_squared() - rdot * rdot)
        };
        for (p, v, u, f) in samples() {
            if p.norm() < 0.5 {
                continue;
            }
            let row = tangential_speed_row(&p, &v, budget, rate, &f);
            let cond = fd_condition(h, rate, p, v, u + f);
            let q = Radial::of(&p, &v).unwrap();
            let scale = 2.0 * q.v_perp2.sqrt();
            if scale == 0.0 {
                assert_eq!(row, LinearRow::SLACK);
                continue;
            }
            let slack = (row.bound - row.normal.dot(&u)) * scale;
            assert!(
                (slack - cond).abs() < 1e-4 * (1.0 + cond.abs()),
                "{slack} vs {cond}"
            );
        }
    }

    #[test]
    fn pull_top_moves_as_its_pull_and_its_bounds_are_lower() {
        let band = DrumTension {
            top_m: 0.06,
            floor_m: Some(0.008),
            rate_per_s: 40.0,
            recovery_mps: 0.5,
        };
        let exact = PullCap {
            pull_m: 0.00342,
            lowest_m: 0.0213,
            position_error_m: 0.0,
            velocity_error_mps: 0.0,
            accel_error_mps2: 0.0,
        };
        let top = |p: &Vector3<f64>| {
            let f = p.norm() / p.z;
            (exact.pull_m * f).clamp(exact.lowest_m, band.top_m)
        };
        let mut moving = 0;
        let mut rng = crate::envelope::Rng::new(0x9a11);
        for _ in 0..2000 {
            // A vehicle above the ground, off the winch.
            let mut p = rng.in_ball(13.0);
            p.z = p.z.abs() + 0.5;
            let (v, u) = (rng.in_ball(3.0), rng.in_ball(6.0));
            let t = band.pull_top(&p, &v, &u, &exact);
            assert!((t.stretch_m - top(&p)).abs() < 1e-12);
            let at = |s: f64| top(&(p + v * s + 0.5 * u * s * s));
            let dt = 1e-4;
            let (fd_rate, fd_accel) = (
                (at(dt) - at(-dt)) / (2.0 * dt),
                (at(dt) - 2.0 * at(0.0) + at(-dt)) / (dt * dt),
            );
            let pull = exact.pull_m * p.norm() / p.z;
            if pull <= exact.lowest_m || pull >= band.top_m {
                assert_eq!((t.rate_mps, t.accel_mps2), (0.0, 0.0));
                continue;
            }
            // Off the kinks: the whole stencil on the moving piece.
            let inside = |s: f64| {
                let q = p + v * s + 0.5 * u * s * s;
                let pull = exact.pull_m * q.norm() / q.z;
                pull > exact.lowest_m && pull < band.top_m
            };
            if inside(dt) && inside(-dt) {
                moving += 1;
                assert!(
                    (t.rate_mps - fd_rate).abs() < 1e-6 * (1.0 + fd_rate.abs()),
                    "{} vs {fd_rate} at {p:?} {v:?} pull {pull}",
                    t.rate_mps
                );
                assert!(
                    (t.accel_mps2 - fd_accel).abs() < 1e-3 * (1.0 + fd_accel.abs()),
                    "{} vs {fd_accel}",
                    t.accel_mps2
                );
            }
            // With the estimate's errors, every bound is lower.
            let rough = PullCap {
                position_error_m: 0.05,
                velocity_error_mps: 0.1,
                accel_error_mps2: 2.0,
                ..exact
            };
            let b = band.pull_top(&p, &v, &u, &rough);
            assert!(b.stretch_m <= t.stretch_m);
            if b.stretch_m > rough.lowest_m && b.stretch_m < band.top_m {
                assert!(b.rate_mps <= t.rate_mps && b.accel_mps2 <= t.accel_mps2);
            }
        }
        assert!(moving > 100, "only {moving} samples on the moving piece");
    }

    #[test]
    fn keep_out_value_gradient_and_row_match_finite_differences() {
        let b = KeepOutBarrier::new(Vector3::new(1.0, 2.0, 3.0), 1.5, 1.5, 0.5, 2.0);
        for (p, v, u, f) in samples() {
            if (p - b.center_m).norm() < 0.5 {
                continue; // inside the forbidden region, where the distance is not smooth
            }
            assert!((fd_gradient(|x| b.value(x), &p) - b.gradient(&p)).norm() < 1e-5);
            let row = b.row(&p, &v, &f);
            let cond = fd_condition(|x, y| b.curve_margin(x, y), b.rate_per_s, p, v, u + f);
            assert!(
                ((row.bound - row.normal.dot(&u)) - cond).abs() < 1e-4 * (1.0 + cond.abs()),
                "row slack {} vs condition {cond}",
                row.bound - row.normal.dot(&u)
            );
        }
    }

    #[test]
    fn a_far_keep_out_sphere_leaves_room() {
        // 20 m away at rest: the curve admits sqrt(2·a·20) ≈ 7.7 m/s of approach; the row is slack
        // by far more than any robust tightening.
        let b = KeepOutBarrier::new(Vector3::new(21.0, 0.0, 5.0), 1.0, 1.5, 0.5, 2.0);
        let row = b.row(
            &Vector3::new(0.0, 0.0, 5.0),
            &Vector3::zeros(),
            &Vector3::zeros(),
        );
        assert!(row.bound > 10.0, "{row:?}");
    }

    #[test]
    fn tether_row_is_bounded_at_the_winch() {
        let b = TetherBarrier::new(12.7, 1.5, 0.5, 2.0);
        let row = b.row(
            &Vector3::zeros(),
            &Vector3::new(1.0, 0.0, 0.0),
            &Vector3::zeros(),
        );
        assert!(row.normal.iter().all(|x| x.is_finite()) && row.bound.is_finite());
        assert!(row.bound > 0.0, "the winch is deep inside the safe set");
    }

    #[test]
    fn drift_points_along_the_tether_and_against_velocity() {
        let vehicle = VehicleParams {
            mass_kg: 2.0,
            drag_coeff_nspm: [0.5; 3],
            tether_density_kgpm: 0.0,
            ..VehicleParams::default()
        };
        let f = drift_accel(
            &Vector3::new(0.0, 3.0, 4.0),
            &Vector3::new(1.0, 0.0, 0.0),
            10.0,
            5.0,
            &vehicle,
        );
        assert!((f - Vector3::new(-0.25, -3.0, -4.0)).norm() < 1e-12);
        // A negative tension reading never pushes the vehicle outward.
        let still = VehicleParams {
            drag_coeff_nspm: [0.0; 3],
            ..vehicle.clone()
        };
        let f = drift_accel(
            &Vector3::new(0.0, 3.0, 4.0),
            &Vector3::zeros(),
            -10.0,
            5.0,
            &still,
        );
        assert_eq!(f, Vector3::zeros());
        // Half of 10 m of 0.1 kg/m tether hangs on a 2 kg vehicle: 0.25·g down.
        let heavy = VehicleParams {
            tether_density_kgpm: 0.1,
            ..still
        };
        let f = drift_accel(
            &Vector3::new(0.0, 3.0, 4.0),
            &Vector3::zeros(),
            0.0,
            10.0,
            &heavy,
        );
        assert!((f.z + 0.25 * heavy.gravity_mps2).abs() < 1e-12);
    }

    fn tension_barrier() -> TensionBarrier {
        TensionBarrier {
            limit_n: 40.0,
            stiffness_npm: 1000.0,
            mass_kg: 2.84,
            braking_mps2: 3.0,
            rate_per_s: 5.0,
        }
    }

    /// The held drum simulated: a vehicle of mass m braking at `a` from stretch `e` and radial
    /// speed `ṙ`, the tether a spring of stiffness K while taut. Returns the largest tension.
    fn simulated_peak(b: &TensionBarrier, mut e: f64, mut rdot: f64) -> f64 {
        let dt = 1e-6;
        let mut peak = b.stiffness_npm * e.max(0.0);
        while rdot > 0.0 || e > 0.0 {
            let tension = b.stiffness_npm * e.max(0.0);
            peak = peak.max(tension);
            let acc = -b.braking_mps2 - tension / b.mass_kg;
            rdot += acc * dt;
            e += rdot * dt;
            if rdot < 0.0 && e <= 0.0 {
                break;
            }
        }
        peak
    }

    #[test]
    fn the_tension_curve_is_the_peak_a_held_drum_sees() {
        let b = tension_barrier();
        for (e, rdot) in [
            (0.01, 0.5),
            (0.0, 1.0),
            (-0.2, 1.5),
            (0.03, 0.0),
            (-0.05, 0.3),
        ] {
            let sim = simulated_peak(&b, e, rdot);
            let formula = b.peak_n(e, rdot);
            assert!(
                (sim - formula).abs() < 0.05,
                "e {e} m, ṙ {rdot} m/s: simulated {sim} N, curve {formula} N"
            );
            // h ≥ 0 exactly where the peak stays within T_max.
            assert_eq!(
                b.value(e, rdot) >= 0.0,
                formula <= b.limit_n,
                "e {e}, ṙ {rdot}"
            );
        }
    }

    #[test]
    fn the_tension_curve_is_c1_where_the_tether_goes_taut() {
        let b = tension_barrier();
        let d = 1e-7;
        let (lo, hi) = (b.value(-d, 1.0), b.value(d, 1.0));
        // The slope (2·K·m·a ≈ 1.7e4 N²/m) over 2e-7 m is 3.4e-3 N²; a jump would be O(K·e).
        assert!((hi - lo).abs() < 1e-2, "continuous: {lo} against {hi}");
        let slope = |e: f64| (b.value(e + d, 1.0) - b.value(e - d, 1.0)) / (2.0 * d);
        let (sl, sh) = (slope(-10.0 * d), slope(10.0 * d));
        assert!((sl - sh).abs() < 1e-3 * sl.abs(), "slopes {sl} and {sh}");
    }

    #[test]
    fn the_tension_row_brakes_at_the_curve_and_is_slack_inward() {
        let b = tension_barrier();
        let p = Vector3::new(10.0, 0.0, 0.0);
        // On the curve (h = 0), moving out: the row asks for the braking deceleration net of
        // the drift the tension itself gives (which the filter's drift holds).
        let rdot = 0.8;
        let (k, m) = (b.stiffness_npm, b.mass_kg);
        // Solve h(e, ṙ) = 0 for e ≥ 0: (T + m·a)² = (T_max + m·a)² − m·K·ṙ².
        let top = b.limit_n + m * b.braking_mps2;
        let t = (top * top - m * k * rdot * rdot).sqrt() - m * b.braking_mps2;
        let e = t / k;
        assert!(b.value(e, rdot).abs() < 1e-6);
        let drift = -Vector3::x() * t / m;
        let row = b.row(&p, &Vector3::new(rdot, 0.0, 0.0), e, &drift);
        assert_eq!(row.normal, Vector3::x());
        assert!(
            (row.bound + b.braking_mps2).abs() < 1e-9,
            "net radial acceleration −a: u_r ≤ {} with drift {}",
            row.bound,
            drift.x
        );
        // Moving inward or at rest: nothing to brake.
        assert_eq!(
            b.row(&p, &Vector3::new(-0.5, 0.0, 0.0), e, &drift),
            LinearRow::SLACK
        );
        assert_eq!(b.row(&p, &Vector3::zeros(), e, &drift), LinearRow::SLACK);
    }
}
