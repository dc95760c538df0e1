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

use mavlink::dialects::common::{MavFrame, ODOMETRY_DATA};

/// What an `ODOMETRY` message says, in the autopilot's local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Odometry {
    /// Position, NED, m.
    pub position: [f64; 3],
    /// Velocity, NED, m/s.
    pub velocity: [f64; 3],
    /// Roll, pitch, yaw of the body FRD in NED, rad.
    pub euler: [f64; 3],
    /// Body rates, rad/s.
    pub rates: [f64; 3],
}

/// An `ODOMETRY` whose pose is in `MAV_FRAME_LOCAL_NED` and whose velocity is in
/// `MAV_FRAME_LOCAL_NED` or `MAV_FRAME_BODY_FRD` (PX4 sends the latter), in NED; `None` for
/// other frames or a quaternion far from unit length.
pub fn odometry_to_ned(m: &ODOMETRY_DATA) -> Option<Odometry> {
    let body = match (m.frame_id, m.child_frame_id) {
        (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_LOCAL_NED) => false,
        (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_BODY_FRD) => true,
        _ => return None,
    };
    let q = m.q.map(f64::from);
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !(norm.is_finite() && (norm - 1.0).abs() < 0.1) {
        return None;
    }
    let q = q.map(|x| x / norm);
    let v = [m.vx, m.vy, m.vz].map(f64::from);
    Some(Odometry {
        position: [m.x, m.y, m.z].map(f64::from),
        velocity: if body { rotate(q, v) } else { v },
        euler: quaternion_to_euler(q),
        rates: [m.rollspeed, m.pitchspeed, m.yawspeed].map(f64::from),
    })
}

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

/// `--winch-ned N,E,D`: where the winch drum sits in the local NED frame, m (the bridge's and
/// the simulated vehicle's command lines share it).
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct WinchArg {
    /// The winch drum in the autopilot's local NED frame, m: N,E,D.
    #[arg(
        long = "winch-ned",
        value_delimiter = ',',
        default_value = "0,0,0",
        num_args = 3,
        allow_hyphen_values = true
    )]
    pub winch_ned: Vec<f64>,
}

impl WinchArg {
    /// The frames it gives (clap guarantees three values).
    pub fn frames(&self) -> Frames {
        Frames {
            winch_ned: [self.winch_ned[0], self.winch_ned[1], self.winch_ned[2]],
        }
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

/// A body-frame vector in the earth frame, for the attitude quaternion `q = [w, x, y, z]`
/// (MAVLink's convention: the rotation from the body FRD frame to NED), normalised.
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    // v' = v + 2w(u × v) + 2u × (u × v), u = (x, y, z).
    let u = [x, y, z];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v);
    let t2 = cross(u, t);
    [0, 1, 2].map(|i| v[i] + 2.0 * w * t[i] + 2.0 * t2[i])
}

/// Roll, pitch, yaw (Z-Y-X Euler angles) of the normalised quaternion `q = [w, x, y, z]`.
pub fn quaternion_to_euler(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// The normalised quaternion `[w, x, y, z]` of roll, pitch, yaw (Z-Y-X), the inverse of
/// [`quaternion_to_euler`].
pub fn euler_to_quaternion([roll, pitch, yaw]: [f64; 3]) -> [f64; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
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
    fn quaternions_rotate_body_vectors_and_give_back_their_angles() {
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12);
        // Yawed 90° (nose east): body forward is east in NED.
        let q = euler_to_quaternion([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        assert!(close(rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        // Pitched up 90°: body forward points up, which is −down.
        let q = euler_to_quaternion([0.0, std::f64::consts::FRAC_PI_2, 0.0]);
        assert!(close(rotate(q, [1.0, 0.0, 0.0]), [0.0, 0.0, -1.0]));
        // Rolled right 90°: body right (FRD y) points down.
        let q = euler_to_quaternion([std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
        assert!(close(rotate(q, [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]));
        let rpy = [0.1, -0.2, 2.5];
        assert!(close(quaternion_to_euler(euler_to_quaternion(rpy)), rpy));
    }

    #[test]
    fn odometry_velocity_in_the_body_frame_is_rotated_into_ned() {
        let yawed_east = euler_to_quaternion([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let m = ODOMETRY_DATA {
            x: 12.0,
            z: -2.0,
            q: yawed_east.map(|x| x as f32),
            vx: 0.0,
            vy: -1.0, // body left, which is north when the nose points east
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..ODOMETRY_DATA::default()
        };
        let o = odometry_to_ned(&m).unwrap();
        assert_eq!(o.position, [12.0, 0.0, -2.0]);
        assert!((o.velocity[0] - 1.0).abs() < 1e-6 && o.velocity[1].abs() < 1e-6);
        assert!((o.euler[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        // The same numbers with the velocity declared in NED are taken as they are.
        let ned = ODOMETRY_DATA {
            child_frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            ..m.clone()
        };
        assert_eq!(odometry_to_ned(&ned).unwrap().velocity, [0.0, -1.0, 0.0]);
        // A pose in another frame, or a broken quaternion, is refused.
        let frd = ODOMETRY_DATA {
            frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
            ..m.clone()
        };
        assert_eq!(odometry_to_ned(&frd), None);
        let broken = ODOMETRY_DATA {
            q: [0.0; 4],
            ..m.clone()
        };
        assert_eq!(odometry_to_ned(&broken), None);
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
