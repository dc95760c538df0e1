//! Frames and conventions between MAVLink and Leash.
//!
//! MAVLink's local frame is NED (north, east, down) around the autopilot's origin; Leash's is
//! x north, y west, z up around the winch drum (right-handed: NWU). With the winch at
//! `winch_ned` in the autopilot's local frame:
//! `p_leash = (n − n_w, −(e − e_w), −(d − d_w))`, and vectors (velocity, acceleration) map
//! the same way without the offset. Euler angles of a body FRD in NED become those of a body
//! FLU in NWU: roll stays, pitch and yaw change sign.
//!
//! Accelerations: Leash's `u` is the thrust acceleration less gravity, hover is `u = 0`. PX4's
//! and ArduPilot's acceleration setpoints (`SET_POSITION_TARGET_LOCAL_NED.af{x,y,z}` with the
//! FORCE bit clear) are the kinematic acceleration the vehicle is asked for, also 0 in hover:
//! their controllers add gravity when they turn it into thrust. So the setpoint is `u` in NED.
//! Neither autopilot models the tether, so the drift Leash accounts for (tension, drag) is, for
//! the autopilot, a disturbance its velocity loop does not see in an acceleration setpoint.

/// Where the winch drum sits in the autopilot's local NED frame, m.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Frames {
    /// The drum's position, NED, m.
    pub winch_ned: [f64; 3],
}

impl Frames {
    /// A position in the autopilot's local NED frame, in Leash's winch frame.
    pub fn position_to_leash(&self, p_ned: [f64; 3]) -> [f64; 3] {
        let w = self.winch_ned;
        vector_to_leash([p_ned[0] - w[0], p_ned[1] - w[1], p_ned[2] - w[2]])
    }

    /// A position in Leash's winch frame, in the autopilot's local NED frame.
    pub fn position_to_ned(&self, p: [f64; 3]) -> [f64; 3] {
        let v = vector_to_ned(p);
        let w = self.winch_ned;
        [v[0] + w[0], v[1] + w[1], v[2] + w[2]]
    }
}

/// A velocity or acceleration, NED to Leash (NWU).
pub fn vector_to_leash(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// A velocity or acceleration, Leash (NWU) to NED.
pub fn vector_to_ned(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// Roll, pitch, yaw of FRD in NED, as Leash's FLU-in-NWU angles (rates the same way).
pub fn euler_to_leash(rpy: [f64; 3]) -> [f64; 3] {
    [rpy[0], -rpy[1], -rpy[2]]
}

/// The documented outer loop that turns a position or velocity setpoint into an acceleration:
/// `a = a_sp + kv·(v_sp − v) + kp·(p_sp − p)`, each term only when the setpoint carries it,
/// then clamped to `max_accel` in norm. All in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OuterLoop {
    /// Position gain, 1/s².
    pub kp: f64,
    /// Velocity gain, 1/s.
    pub kv: f64,
    /// Largest acceleration the loop asks for, m/s².
    pub max_accel: f64,
}

impl Default for OuterLoop {
    fn default() -> Self {
        Self {
            kp: 1.0,
            kv: 2.0,
            max_accel: 6.0,
        }
    }
}

impl OuterLoop {
    /// The acceleration for the given setpoint parts at state (`p`, `v`).
    pub fn accel(
        &self,
        (p, v): ([f64; 3], [f64; 3]),
        p_sp: Option<[f64; 3]>,
        v_sp: Option<[f64; 3]>,
        a_sp: Option<[f64; 3]>,
    ) -> [f64; 3] {
        let mut a = a_sp.unwrap_or([0.0; 3]);
        for i in 0..3 {
            if let Some(vs) = v_sp {
                a[i] += self.kv * (vs[i] - v[i]);
            }
            if let Some(ps) = p_sp {
                a[i] += self.kp * (ps[i] - p[i]);
            }
        }
        let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        if n > self.max_accel {
            a = a.map(|x| x * self.max_accel / n);
        }
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_vectors() {
        let f = Frames {
            winch_ned: [1.0, 2.0, 0.5],
        };
        // 3 m north of and 4 m east of the winch, 5 m above it.
        let p = f.position_to_leash([4.0, 6.0, -4.5]);
        assert_eq!(p, [3.0, -4.0, 5.0]);
        assert_eq!(f.position_to_ned(p), [4.0, 6.0, -4.5]);
        // Climbing at 1 m/s is v_d = −1; flying east is −y in NWU.
        assert_eq!(vector_to_leash([0.0, 2.0, -1.0]), [0.0, -2.0, 1.0]);
        // Hover is 0 in both conventions; u = +1 m/s² up is af_z = −1 (NED down).
        assert_eq!(vector_to_ned([0.0, 0.0, 0.0]), [0.0, 0.0, 0.0]);
        assert_eq!(vector_to_ned([0.5, 0.0, 1.0]), [0.5, 0.0, -1.0]);
        // Yaw 90° (facing east in NED) is facing −y (west is +y): yaw −90° in NWU.
        let e = euler_to_leash([0.1, 0.2, std::f64::consts::FRAC_PI_2]);
        assert_eq!(e, [0.1, -0.2, -std::f64::consts::FRAC_PI_2]);
    }

    #[test]
    fn the_outer_loop_sums_its_terms_and_clamps() {
        let l = OuterLoop::default();
        let s = ([0.0; 3], [1.0, 0.0, 0.0]);
        assert_eq!(
            l.accel(s, None, None, Some([0.5, 0.0, 0.0])),
            [0.5, 0.0, 0.0]
        );
        // Hold still: −kv·v.
        assert_eq!(l.accel(s, None, Some([0.0; 3]), None), [-2.0, 0.0, 0.0]);
        // Far position error: clamped to max_accel.
        let a = l.accel(s, Some([100.0, 0.0, 0.0]), None, None);
        assert!((a[0] - 6.0).abs() < 1e-12 && a[1] == 0.0);
    }
}
