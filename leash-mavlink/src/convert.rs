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
/// the simulated vehicle's command lines share it). One argument of three comma-separated
/// numbers, as the README writes it.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct WinchArg {
    /// The winch drum in the autopilot's local NED frame, m: N,E,D.
    #[arg(
        long = "winch-ned",
        value_name = "N,E,D",
        default_value = "0,0,0",
        value_parser = parse_ned,
        allow_hyphen_values = true
    )]
    pub winch_ned: [f64; 3],
}

impl WinchArg {
    /// The frames it gives.
    pub fn frames(&self) -> Frames {
        Frames {
            winch_ned: self.winch_ned,
        }
    }
}

/// Three finite comma-separated numbers, `N,E,D`.
pub fn parse_ned(text: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [n, e, d] = parts.as_slice() else {
        return Err(format!("{text:?}: three comma-separated numbers N,E,D, m"));
    };
    let num = |x: &str| match x.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!(
            "{x:?} in {text:?} is not a finite number of metres"
        )),
    };
    Ok([num(n)?, num(e)?, num(d)?])
}

/// A velocity or acceleration, NED to Leash (NWU).
pub fn vector_to_leash(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// A local setpoint's position, velocity and acceleration in the autopilot's local NED frame,
/// read from `frame` as ArduCopter reads `SET_POSITION_TARGET_LOCAL_NED` (its
/// `GCS_Mavlink.cpp`): the body frames (`BODY_NED`, `BODY_OFFSET_NED`) turn all three by the
/// vehicle's heading `yaw_ned`, and the offset frames (`LOCAL_OFFSET_NED`, and both body
/// frames) add the position `here_ned`. `None` for a frame that is not one of the four local
/// ones. (The body frames are deprecated for `BODY_FRD`, and still what ArduCopter reads.)
#[allow(deprecated)]
pub fn local_ned(
    frame: MavFrame,
    yaw_ned: f64,
    here_ned: [f64; 3],
    [p, v, a]: [[f64; 3]; 3],
) -> Option<[[f64; 3]; 3]> {
    use MavFrame::*;
    let (body, offset) = match frame {
        MAV_FRAME_LOCAL_NED => (false, false),
        MAV_FRAME_LOCAL_OFFSET_NED => (false, true),
        MAV_FRAME_BODY_NED | MAV_FRAME_BODY_OFFSET_NED => (true, true),
        _ => return None,
    };
    let (s, c) = yaw_ned.sin_cos();
    let turn = |x: [f64; 3]| {
        if body {
            [c * x[0] - s * x[1], s * x[0] + c * x[1], x[2]]
        } else {
            x
        }
    };
    let mut p = turn(p);
    if offset {
        p = [p[0] + here_ned[0], p[1] + here_ned[1], p[2] + here_ned[2]];
    }
    Some([p, turn(v), turn(a)])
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

/// Which parts of a `SET_POSITION_TARGET_*` setpoint the autopilot would fly, per axis
/// (north, east, down), as each autopilot reads the type mask.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SetpointParts {
    /// Position per axis.
    pub pos: [bool; 3],
    /// Velocity per axis.
    pub vel: [bool; 3],
    /// Acceleration per axis.
    pub acc: [bool; 3],
}

/// How an autopilot reads a type mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaskRule {
    /// ArduPilot: one set bit of a group (position, velocity, acceleration) ignores the group.
    ArduPilot,
    /// PX4 and the MAVLink definition: each bit ignores its own axis.
    PerAxis,
}

impl SetpointParts {
    /// The parts of a setpoint with `mask` (the raw `type_mask` bits) under `rule`.
    pub fn from_mask(mask: u16, rule: MaskRule) -> Self {
        let bits = |first: u16| [0, 1, 2].map(|i| mask & (first << i) == 0);
        let group = |axes: [bool; 3]| match rule {
            MaskRule::PerAxis => axes,
            MaskRule::ArduPilot => [axes.iter().all(|&a| a); 3],
        };
        Self {
            pos: group(bits(1)),
            vel: group(bits(1 << 3)),
            acc: group(bits(1 << 6)),
        }
    }
}

/// The documented outer loop that turns a position or velocity setpoint into an acceleration,
/// per axis:
/// - with a position: `a = a_sp + kp·(p_sp − p) + kv·(v_sp − v) + ki·∫(p_sp − p)`, with
///   `v_sp = 0` when the setpoint carries no velocity, so a position alone is damped;
/// - with a velocity only: `a = a_sp + kv·(v_sp − v) + kiv·∫(v_sp − v)`;
/// - with an acceleration only: `a = a_sp` (the application closes its own loop);
/// - with nothing for the axis: `a = −kv·v` (hold the speed at zero).
///
/// Then clamped to `max_accel` in norm, the vertical part first (the horizontal part gets what
/// is left), so that a far horizontal target does not starve the height hold, and its change
/// limited to `max_jerk` (from hover when a stream starts). The integrals (anti-windup) run only
/// near the setpoint (`integral_band`, 1 m; `velocity_integral_band`, 0.5 m/s), and on an axis
/// only while its part of the result is not clamped and the filter does not limit it. The jerk
/// limit does not stop them: an estimate whose velocity is noisy (PX4's on SIH, ±0.3 m/s) keeps
/// the command jerk-limited nearly every tick, and a height hold whose integral never ran let
/// the vehicle sink 2 m in a dash. They restart
/// when the setpoint's kind changes or after a gap, and each contributes at most
/// `max_integral_accel`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OuterLoop {
    /// Position gain, 1/s².
    pub kp: f64,
    /// Velocity gain, 1/s.
    pub kv: f64,
    /// Position integral gain, 1/s³.
    pub ki: f64,
    /// Velocity integral gain (velocity-only setpoints), 1/s².
    pub kiv: f64,
    /// Largest contribution of an integral, m/s².
    pub max_integral_accel: f64,
    /// Position error within which the position integral runs, m.
    pub integral_band: f64,
    /// Velocity error within which the velocity integral runs, m/s. Of a velocity-only
    /// setpoint it is a position hold in all but name: it keeps the height of an app that asks
    /// for zero climb while the filter corrects an outward push.
    pub velocity_integral_band: f64,
    /// Largest acceleration the loop asks for, m/s².
    pub max_accel: f64,
    /// Largest rate of change of what it asks for, m/s³: below the autopilot's own jerk limit
    /// (ArduCopter's `PSC_JERK_XY` is 5 m/s³), so the filter's input is a command the
    /// autopilot can follow without a lag longer than the one identified.
    pub max_jerk: f64,
}

impl Default for OuterLoop {
    fn default() -> Self {
        // kp = 1, kv = 2: a critically damped double integrator (ωn = 1 1/s, ζ = 1); the
        // integrals are slow beside it.
        Self {
            kp: 1.0,
            kv: 2.0,
            ki: 0.1,
            kiv: 0.5,
            max_integral_accel: 1.0,
            integral_band: 1.0,
            velocity_integral_band: 0.5,
            max_accel: 4.0,
            max_jerk: 4.0,
        }
    }
}

/// A setpoint in one frame: which parts it carries and their values.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Setpoint {
    /// Which parts are flown.
    pub parts: SetpointParts,
    /// Position, m.
    pub p: [f64; 3],
    /// Velocity, m/s.
    pub v: [f64; 3],
    /// Acceleration, m/s².
    pub a: [f64; 3],
}

/// The outer loop's integrals between setpoints.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tracker {
    integral: [f64; 3],
    parts: SetpointParts,
    /// The last acceleration asked for (hover, zero, at the start of a stream).
    last: [f64; 3],
}

impl Tracker {
    /// Forgets the integrals.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The acceleration for `sp` at state (`p`, `v`), `dt` after the last setpoint (`None`
    /// after a gap: the integrals restart). `hold` freezes an axis's integral (the filter
    /// changed the last command on that axis).
    pub fn accel(
        &mut self,
        gains: &OuterLoop,
        (p, v): ([f64; 3], [f64; 3]),
        sp: &Setpoint,
        dt: Option<f64>,
        hold: [bool; 3],
    ) -> [f64; 3] {
        if dt.is_none() {
            self.last = [0.0; 3];
        }
        if dt.is_none() || sp.parts != self.parts {
            self.integral = [0.0; 3];
            self.parts = sp.parts;
        }
        let parts = sp.parts;
        let mut a = [0.0; 3];
        let mut error = [0.0; 3];
        let mut ki = [0.0; 3];
        let mut band = [0.0; 3];
        for i in 0..3 {
            a[i] = if parts.acc[i] { sp.a[i] } else { 0.0 };
            let v_sp = if parts.vel[i] { sp.v[i] } else { 0.0 };
            if parts.pos[i] {
                error[i] = sp.p[i] - p[i];
                ki[i] = gains.ki;
                band[i] = gains.integral_band;
                a[i] += gains.kp * error[i] + gains.kv * (v_sp - v[i]);
            } else if parts.vel[i] {
                error[i] = v_sp - v[i];
                ki[i] = gains.kiv;
                band[i] = gains.velocity_integral_band;
                a[i] += gains.kv * error[i];
            } else if !parts.acc[i] {
                a[i] -= gains.kv * v[i];
            }
            a[i] += ki[i] * self.integral[i];
        }
        // Height first: the vertical part keeps its authority, and the horizontal part gets
        // what is left of max_accel. A far horizontal target, clamped together with a small
        // height error, would otherwise starve the height hold.
        let max = gains.max_accel;
        let z = a[2].clamp(-max, max);
        let room = (max * max - z * z).sqrt();
        let h = a[0].hypot(a[1]);
        let clamped = [h > room, h > room, z != a[2]];
        a[2] = z;
        if h > room {
            a[0] *= room / h;
            a[1] *= room / h;
        }
        // Then the jerk limit, from the last command (or hover, one period before, when a stream
        // starts).
        let step = gains.max_jerk * dt.unwrap_or(0.02);
        let change = [0, 1, 2].map(|i| a[i] - self.last[i]);
        let n = (change[0] * change[0] + change[1] * change[1] + change[2] * change[2]).sqrt();
        if n > step {
            a = [0, 1, 2].map(|i| self.last[i] + change[i] * step / n);
        }
        self.last = a;
        if let Some(dt) = dt {
            for i in 0..3 {
                if ki[i] > 0.0 && !clamped[i] && !hold[i] && error[i].abs() <= band[i] {
                    let bound = gains.max_integral_accel / ki[i];
                    self.integral[i] = (self.integral[i] + error[i] * dt).clamp(-bound, bound);
                }
            }
        }
        a
    }
}

#[cfg(test)]
mod tests {

    #[test]
    #[allow(deprecated)]
    fn the_local_frames_read_as_arducopter_reads_them() {
        use MavFrame::*;
        let here = [10.0, -2.0, -3.0];
        let pva = [[1.0, 0.0, -1.0], [2.0, 0.0, 0.0], [0.5, 0.0, 0.0]];
        let east = std::f64::consts::FRAC_PI_2;
        assert_eq!(local_ned(MAV_FRAME_LOCAL_NED, east, here, pva), Some(pva));
        let [p, v, a] = local_ned(MAV_FRAME_LOCAL_OFFSET_NED, east, here, pva).unwrap();
        assert_eq!(p, [11.0, -2.0, -4.0]);
        assert_eq!((v, a), (pva[1], pva[2]));
        // Heading east: the body's forward is east, for the position offset too.
        for frame in [MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED] {
            let [p, v, a] = local_ned(frame, east, here, pva).unwrap();
            let near = |x: [f64; 3], y: [f64; 3]| (0..3).all(|i| (x[i] - y[i]).abs() < 1e-12);
            assert!(near(p, [10.0, -1.0, -4.0]), "{p:?}");
            assert!(
                near(v, [0.0, 2.0, 0.0]) && near(a, [0.0, 0.5, 0.0]),
                "{v:?} {a:?}"
            );
        }
        for other in [
            MAV_FRAME_GLOBAL,
            MAV_FRAME_GLOBAL_RELATIVE_ALT,
            MAV_FRAME_BODY_FRD,
        ] {
            assert_eq!(local_ned(other, 0.0, here, pva), None, "{other:?}");
        }
    }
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
    fn winch_ned_parses_as_the_readme_writes_it() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            winch: WinchArg,
        }
        let parse = |args: &[&str]| Cli::try_parse_from(args).map(|c| c.winch.winch_ned);
        assert_eq!(
            parse(&["x", "--winch-ned", "1,-2.5,0"]).unwrap(),
            [1.0, -2.5, 0.0]
        );
        assert_eq!(
            parse(&["x", "--winch-ned=-1,2,3"]).unwrap(),
            [-1.0, 2.0, 3.0]
        );
        assert_eq!(parse(&["x"]).unwrap(), [0.0; 3]);
        for bad in ["1,2", "1,2,3,4", "1,x,3", "1,nan,3", "1,inf,0"] {
            assert!(parse(&["x", "--winch-ned", bad]).is_err(), "{bad}");
        }
    }

    #[test]
    fn masks_are_read_per_group_by_ardupilot_and_per_axis_by_px4() {
        // Position x ignored, y and z given; velocity all given; acceleration all ignored.
        let mask = 0b111_000_001;
        let ap = SetpointParts::from_mask(mask, MaskRule::ArduPilot);
        assert_eq!(
            ap.pos, [false; 3],
            "one bit ignores ArduPilot's whole group"
        );
        assert_eq!(ap.vel, [true; 3]);
        assert_eq!(ap.acc, [false; 3]);
        let px4 = SetpointParts::from_mask(mask, MaskRule::PerAxis);
        assert_eq!(px4.pos, [false, true, true]);
        assert_eq!(px4.vel, [true; 3]);
        // The yaw and FORCE bits belong to no group.
        let yaw_force = (1 << 9) | (1 << 10) | (1 << 11);
        let all = SetpointParts {
            pos: [true; 3],
            vel: [true; 3],
            acc: [true; 3],
        };
        assert_eq!(
            SetpointParts::from_mask(yaw_force, MaskRule::ArduPilot),
            all
        );
    }

    fn parts(pos: bool, vel: bool, acc: bool) -> SetpointParts {
        SetpointParts {
            pos: [pos; 3],
            vel: [vel; 3],
            acc: [acc; 3],
        }
    }

    #[test]
    fn the_outer_loop_sums_its_terms_and_clamps() {
        // The terms alone (the jerk limit has its own test).
        let l = OuterLoop {
            max_jerk: f64::INFINITY,
            ..OuterLoop::default()
        };
        let s = ([0.0; 3], [1.0, 0.0, 0.0]);
        let mut t = Tracker::default();
        let acc_only = Setpoint {
            parts: parts(false, false, true),
            a: [0.5, 0.0, 0.0],
            ..Setpoint::default()
        };
        assert_eq!(t.accel(&l, s, &acc_only, None, [false; 3]), [0.5, 0.0, 0.0]);
        // Hold still: −kv·v.
        let stop = Setpoint {
            parts: parts(false, true, false),
            ..Setpoint::default()
        };
        assert_eq!(t.accel(&l, s, &stop, None, [false; 3]), [-2.0, 0.0, 0.0]);
        // Nothing for an axis holds its speed at zero, too.
        let nothing = Setpoint::default();
        assert_eq!(t.accel(&l, s, &nothing, None, [false; 3]), [-2.0, 0.0, 0.0]);
        // Far position error: clamped to max_accel.
        let far = Setpoint {
            parts: parts(true, false, false),
            p: [100.0, 0.0, 0.0],
            ..Setpoint::default()
        };
        let a = t.accel(&l, s, &far, None, [false; 3]);
        assert!((a[0] - l.max_accel).abs() < 1e-12 && a[1] == 0.0);
    }

    #[test]
    fn the_command_changes_no_faster_than_the_jerk_limit() {
        let l = OuterLoop::default();
        let mut t = Tracker::default();
        let far = Setpoint {
            parts: parts(true, false, false),
            p: [100.0, 0.0, 0.0],
            ..Setpoint::default()
        };
        // From hover: 4 m/s³ over 20 ms periods reaches the 4 m/s² clamp in 1 s, not at once.
        let mut last = 0.0;
        for k in 0..60 {
            let dt = (k > 0).then_some(0.02);
            let a = t.accel(&l, ([0.0; 3], [0.0; 3]), &far, dt, [false; 3])[0];
            assert!(
                a - last <= l.max_jerk * 0.02 + 1e-12,
                "step {k}: {last} to {a}"
            );
            last = a;
        }
        assert!((last - l.max_accel).abs() < 1e-9, "{last}");
        // A reversal (the target behind) comes down at the same rate.
        let behind = Setpoint {
            p: [-100.0, 0.0, 0.0],
            ..far
        };
        let a = t.accel(&l, ([0.0; 3], [0.0; 3]), &behind, Some(0.02), [false; 3])[0];
        assert!((last - a - l.max_jerk * 0.02).abs() < 1e-9, "{a}");
    }

    #[test]
    fn a_far_horizontal_target_leaves_the_height_hold_its_authority() {
        let l = OuterLoop {
            max_jerk: f64::INFINITY,
            ..OuterLoop::default()
        };
        let mut t = Tracker::default();
        // 40 m short of the target horizontally, 1 m low (z up in Leash's frame).
        let far = Setpoint {
            parts: parts(true, false, false),
            p: [40.0, 0.0, 4.0],
            ..Setpoint::default()
        };
        let a = t.accel(&l, ([0.0, 0.0, 3.0], [0.0; 3]), &far, None, [false; 3]);
        assert!((a[2] - 1.0).abs() < 1e-9, "the whole kp·1 m upward: {a:?}");
        let norm = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        assert!((norm - l.max_accel).abs() < 1e-9, "{a:?}");
    }

    /// A point mass `ẍ = a + d` flown by the loop from rest at 0 toward `sp`; while
    /// `limited(t)`, a filter holds it at 9.5 m whatever the loop asks.
    fn fly(sp: Setpoint, d: f64, seconds: f64, limited: impl Fn(f64) -> bool) -> Vec<f64> {
        let l = OuterLoop::default();
        let mut t = Tracker::default();
        let (mut x, mut v, dt) = (0.0, 0.0, 0.02);
        let mut xs = Vec::new();
        for k in 0..(seconds / dt) as usize {
            let hold = limited(k as f64 * dt);
            let since = (k > 0).then_some(dt);
            let a = t.accel(&l, ([x, 0.0, 0.0], [v, 0.0, 0.0]), &sp, since, [hold; 3])[0];
            let a = if hold {
                -4.0 * v - 4.0 * (x - 9.5) - d
            } else {
                a
            };
            v += (a + d) * dt;
            x += v * dt;
            xs.push(x);
        }
        xs
    }

    fn to_10() -> Setpoint {
        Setpoint {
            parts: parts(true, false, false),
            p: [10.0, 0.0, 0.0],
            ..Setpoint::default()
        }
    }

    #[test]
    fn a_position_alone_is_damped_and_the_integral_removes_a_steady_push() {
        let xs = fly(to_10(), 0.0, 30.0, |_| false);
        let peak = xs.iter().copied().fold(f64::MIN, f64::max);
        assert!(peak < 10.3, "overshoot {peak}: the loop is damped");
        assert!((xs.last().unwrap() - 10.0).abs() < 0.05);
        // Undamped (the loop before: kp alone on a position), the same step swings to twice
        // the target and back.
        let kp = OuterLoop::default().kp;
        let (mut x, mut v, mut peak_undamped) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..500 {
            v += kp * (10.0 - x) * 0.02;
            x += v * 0.02;
            peak_undamped = peak_undamped.max(x);
        }
        assert!(peak_undamped > 19.0, "{peak_undamped}");
        // A steady 0.3 m/s² push (a wind the autopilot does not correct) leaves a 0.3 m offset
        // under kp alone; the integral takes it out.
        let xs = fly(to_10(), -0.3, 120.0, |_| false);
        assert!(
            (xs.last().unwrap() - 10.0).abs() < 0.05,
            "{}",
            xs.last().unwrap()
        );
    }

    #[test]
    fn a_noisy_velocity_keeps_the_command_jerk_limited_and_the_height_integral_still_runs() {
        // A velocity-only dash: 3 m/s out, no climb. The estimate's horizontal velocity jumps
        // ±0.3 m/s from tick to tick, so the horizontal command jumps ±0.6 m/s² and the jerk
        // limit (0.08 m/s² a tick) shapes every command; the autopilot realises 0.5 m/s² less
        // than asked upward. The height must still come back.
        let l = OuterLoop::default();
        let mut t = Tracker::default();
        let sp = Setpoint {
            parts: parts(false, true, false),
            v: [3.0, 0.0, 0.0],
            ..Setpoint::default()
        };
        let (mut z, mut vz, dt) = (0.0f64, 0.0f64, 0.02);
        let mut lowest = 0.0f64;
        for k in 0..(60.0 / dt) as usize {
            let noise = if k % 2 == 0 { 0.3 } else { -0.3 };
            let a = t.accel(
                &l,
                ([0.0, 0.0, z], [2.9 + noise, 0.0, vz]),
                &sp,
                (k > 0).then_some(dt),
                [false; 3],
            );
            vz += (a[2] + 0.5) * dt;
            z += vz * dt;
            lowest = lowest.max(z);
        }
        // Down is +z: damping alone would settle at 0.25 m/s of sink; the integral brings the
        // sink to zero and the height back within the band's reach.
        assert!(vz.abs() < 0.02, "still sinking at {vz} m/s");
        assert!(lowest < 1.0, "sank {lowest} m");
    }

    #[test]
    fn the_integral_does_not_wind_up_while_the_filter_limits() {
        // Something pushes back at 0.3 m/s², and the filter holds the mass 0.5 m short of the
        // target (inside the integral's band) for 20 s, then lets go: the integral must not
        // have wound up meanwhile and throw it past.
        let xs = fly(to_10(), -0.3, 80.0, |t| t < 20.0);
        let held = xs[(19.9 / 0.02) as usize];
        assert!((held - 9.5).abs() < 0.01, "{held}");
        let peak = xs[(20.0 / 0.02) as usize..]
            .iter()
            .copied()
            .fold(f64::MIN, f64::max);
        assert!(peak < 10.3, "overshoot after release {peak}");
    }
}
