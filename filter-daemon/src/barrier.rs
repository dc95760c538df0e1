//! Barrier functions and the constraint rows they give in the decision variable `u`.
//!
//! The plant seen by the filter is `p̈ = u + f(x)` (u: thrust acceleration less gravity, f: drift).
//! Every barrier here has relative degree two in `u`, so each gives one exponential
//! (high-order) CBF row `ḧ + 2k·ḣ + k²·h ≥ 0`, i.e. `ψ̇1 + k·ψ1 ≥ 0` with `ψ1 = ḣ + k·h`, which is
//! affine in `u` and written as `normalᵀ·u ≤ bound`.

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

/// The drift acceleration the filter knows: measured tether tension along the tether and linear
/// drag, m/s². Wind, rotor drag beyond linear and the tether's weight are not modelled here;
/// they are covered by the margin (BARRIER.md).
pub fn drift_accel(
    position_m: &Vector3<f64>,
    velocity_mps: &Vector3<f64>,
    tension_n: f64,
    mass_kg: f64,
    drag_coeff_nspm: &[f64; 3],
) -> Vector3<f64> {
    let r = position_m.norm();
    let tether_dir = if r > 1e-9 {
        position_m / r
    } else {
        Vector3::zeros()
    };
    let drag = Vector3::new(
        drag_coeff_nspm[0] * velocity_mps.x,
        drag_coeff_nspm[1] * velocity_mps.y,
        drag_coeff_nspm[2] * velocity_mps.z,
    );
    -(tension_n.max(0.0) * tether_dir + drag) / mass_kg
}

/// Tether sphere `h = L² − ‖p‖²` (smooth at the winch, unlike `L − ‖p‖`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TetherBarrier {
    /// Effective reach (L_max less margin), m.
    pub l_eff_m: f64,
    /// Gain k (k1 = k2), 1/s.
    pub gain_per_s: f64,
}

impl TetherBarrier {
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

    /// ψ1 = ḣ + k·h, m²/s. The envelope requires ψ1 ≥ 0.
    pub fn psi1(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
        self.rate(p, v) + self.gain_per_s * self.value(p)
    }

    /// `ḧ + 2k·ḣ + k²·h ≥ 0` with `ḧ = −2‖v‖² − 2pᵀ(u + f)`, as `normalᵀu ≤ bound`, normalised by ‖p‖.
    pub fn row(&self, p: &Vector3<f64>, v: &Vector3<f64>, drift: &Vector3<f64>) -> LinearRow {
        let k = self.gain_per_s;
        let bound =
            -v.norm_squared() - p.dot(drift) + k * self.rate(p, v) + 0.5 * k * k * self.value(p);
        LinearRow::scaled(*p, bound, p.norm().max(ROW_SCALE_FLOOR_M))
    }
}

/// Ground plane `h = z − z_min`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundBarrier {
    /// Lowest altitude, m.
    pub z_min_m: f64,
    /// Gain k (k1 = k2), 1/s.
    pub gain_per_s: f64,
}

impl GroundBarrier {
    /// h, m.
    pub fn value(&self, p: &Vector3<f64>) -> f64 {
        p.z - self.z_min_m
    }

    /// ∇ₚh (dimensionless).
    pub fn gradient(&self, _p: &Vector3<f64>) -> Vector3<f64> {
        Vector3::z()
    }

    /// ψ1 = ż + k·h, m/s.
    pub fn psi1(&self, p: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
        v.z + self.gain_per_s * self.value(p)
    }

    /// `ḧ + 2k·ḣ + k²·h ≥ 0` with `ḧ = u_z + f_z`, as `−u_z ≤ f_z + 2k·v_z + k²·h`.
    pub fn row(&self, p: &Vector3<f64>, v: &Vector3<f64>, drift: &Vector3<f64>) -> LinearRow {
        let k = self.gain_per_s;
        LinearRow {
            normal: -Vector3::z(),
            bound: drift.z + 2.0 * k * v.z + k * k * self.value(p),
        }
    }
}

/// Keep-out sphere `h = ‖p − c‖² − R²` (the vehicle stays outside).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeepOutBarrier {
    /// Centre, m.
    pub center_m: Vector3<f64>,
    /// Radius plus margin, m.
    pub radius_m: f64,
    /// Gain k (k1 = k2), 1/s.
    pub gain_per_s: f64,
}

impl KeepOutBarrier {
    /// h, m².
    pub fn value(&self, p: &Vector3<f64>) -> f64 {
        (p - self.center_m).norm_squared() - self.radius_m * self.radius_m
    }

    /// ∇ₚh, m.
    pub fn gradient(&self, p: &Vector3<f64>) -> Vector3<f64> {
        2.0 * (p - self.center_m)
    }

    /// `ḧ + 2k·ḣ + k²·h ≥ 0` with `ḧ = 2‖v‖² + 2dᵀ(u + f)`, d = p − c, normalised by ‖d‖.
    pub fn row(&self, p: &Vector3<f64>, v: &Vector3<f64>, drift: &Vector3<f64>) -> LinearRow {
        let k = self.gain_per_s;
        let d = p - self.center_m;
        let rate = self.gradient(p).dot(v);
        let bound = v.norm_squared() + d.dot(drift) + k * rate + 0.5 * k * k * self.value(p);
        LinearRow::scaled(-d, bound, d.norm().max(ROW_SCALE_FLOOR_M))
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
        let b = TetherBarrier {
            l_eff_m: 12.7,
            gain_per_s: 0.6,
        };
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
            let cond = fd_condition(|x, y| b.psi1(x, y), b.gain_per_s, p, v, u + f);
            let scale = 2.0 * p.norm().max(ROW_SCALE_FLOOR_M);
            assert!(
                ((row.bound - row.normal.dot(&u)) * scale - cond).abs() < 1e-4 * (1.0 + cond.abs())
            );
        }
    }

    #[test]
    fn ground_value_gradient_and_row_match_finite_differences() {
        let b = GroundBarrier {
            z_min_m: 0.5,
            gain_per_s: 0.6,
        };
        for (p, v, u, f) in samples() {
            assert!((fd_gradient(|x| b.value(x), &p) - b.gradient(&p)).norm() < 1e-6);
            let row = b.row(&p, &v, &f);
            let cond = fd_condition(|x, y| b.psi1(x, y), b.gain_per_s, p, v, u + f);
            assert!(((row.bound - row.normal.dot(&u)) - cond).abs() < 1e-5 * (1.0 + cond.abs()));
        }
    }

    #[test]
    fn keep_out_value_gradient_and_row_match_finite_differences() {
        let b = KeepOutBarrier {
            center_m: Vector3::new(1.0, 2.0, 3.0),
            radius_m: 1.5,
            gain_per_s: 0.6,
        };
        let psi1 =
            |p: &Vector3<f64>, v: &Vector3<f64>| b.gradient(p).dot(v) + b.gain_per_s * b.value(p);
        for (p, v, u, f) in samples() {
            assert!((fd_gradient(|x| b.value(x), &p) - b.gradient(&p)).norm() < 1e-5);
            let row = b.row(&p, &v, &f);
            let cond = fd_condition(psi1, b.gain_per_s, p, v, u + f);
            let scale = 2.0 * (p - b.center_m).norm().max(ROW_SCALE_FLOOR_M);
            assert!(
                ((row.bound - row.normal.dot(&u)) * scale - cond).abs() < 1e-4 * (1.0 + cond.abs())
            );
        }
    }

    #[test]
    fn tether_row_is_bounded_at_the_winch() {
        let b = TetherBarrier {
            l_eff_m: 12.7,
            gain_per_s: 0.6,
        };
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
        let f = drift_accel(
            &Vector3::new(0.0, 3.0, 4.0),
            &Vector3::new(1.0, 0.0, 0.0),
            10.0,
            2.0,
            &[0.5, 0.5, 0.5],
        );
        assert!((f - Vector3::new(-0.25, -3.0, -4.0)).norm() < 1e-12);
        // A negative tension reading never pushes the vehicle outward.
        let f = drift_accel(
            &Vector3::new(0.0, 3.0, 4.0),
            &Vector3::zeros(),
            -10.0,
            2.0,
            &[0.0; 3],
        );
        assert_eq!(f, Vector3::zeros());
    }
}
