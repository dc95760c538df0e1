//! `plant-sim mavlink`: the simulated tethered vehicle behind a MAVLink 2 link over UDP, the way
//! PX4 SITL presents itself to an offboard application.
//!
//! What it emulates of PX4 (and only this):
//! - `HEARTBEAT` at 1 Hz (quadrotor, PX4, custom mode: main mode in bits 16–23, sub mode in
//!   24–31), and at the telemetry rate `LOCAL_POSITION_NED` (or `ODOMETRY`, pose in local NED,
//!   velocity in body FRD), `ATTITUDE`, and the tether station's `NAMED_VALUE_FLOAT`s
//!   `TETH_LEN` (m) and `TETH_TEN` (N).
//! - Offboard mode: `MAV_CMD_DO_SET_MODE` (or `SET_MODE`) with main mode 6, accepted only while
//!   setpoints stream (one within the last 0.5 s, as PX4 requires). `SET_POSITION_TARGET_LOCAL_NED`
//!   in `MAV_FRAME_LOCAL_NED` as an acceleration (position and velocity ignored, FORCE clear),
//!   a velocity or a position, each with the feed-forwards its mask keeps. No setpoint for
//!   `COM_OF_LOSS_T` seconds: it leaves offboard for hold (AUTO.LOITER) and says so in a
//!   `STATUSTEXT`.
//! - A cascaded position and velocity loop for position, velocity and hold
//!   (`MPC_XY_P`, `MPC_XY_VEL_P_ACC`, `MPC_XY_VEL_I_ACC`, `MPC_XY_VEL_MAX`, `MPC_ACC_HOR_MAX`,
//!   used on all three axes). Like PX4 it knows nothing of the tether: tension is a disturbance.
//!   An acceleration setpoint is flown as the thrust acceleration less gravity, which is PX4's
//!   convention too (it adds gravity when it makes thrust).
//! - The parameter protocol (`PARAM_REQUEST_LIST`, `PARAM_REQUEST_READ`, `PARAM_SET`) over the
//!   parameters above, and `COMMAND_ACK` for every `COMMAND_LONG` addressed to it.
//!
//! It starts armed, hovering at the scenario's initial position in hold: take-off, landing,
//! missions, failsafes other than offboard loss, and estimator error are not modelled. The plant
//! is the scenario's (mass error, wind and gusts included); the telemetry is the true state.

use crate::controller::{ControllerGains, actuate, winch_force};
use crate::plant::{PlantParams, PlantState};
use crate::scenario::{Gusts, Scenario, WinchController};
use leash_mavlink::convert::{
    Frames, euler_to_leash, euler_to_quaternion, rotate, vector_to_leash, vector_to_ned,
};
use leash_mavlink::frame::{encode, split};
use mavlink::MavHeader;
use mavlink::dialects::common::*;
use nalgebra::Vector3;
use serde::Serialize;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// PX4's main mode numbers (`custom_mode` bits 16–23).
const PX4_MAIN_AUTO: u32 = 4;
const PX4_MAIN_OFFBOARD: u32 = 6;
/// AUTO's sub mode LOITER (bits 24–31): PX4's hold.
const PX4_SUB_LOITER: u32 = 3;

/// Where the simulated vehicle talks.
#[derive(Debug, Clone)]
pub struct SitlConfig {
    /// Where it receives (PX4 SITL's offboard link listens on 14580).
    pub listen: SocketAddr,
    /// Where it sends until someone talks to it; then it answers the last sender (PX4 SITL
    /// sends to 14540).
    pub remote: SocketAddr,
    /// Rate of the state and tether messages, Hz.
    pub telemetry_hz: f64,
    /// Send `ODOMETRY` instead of `LOCAL_POSITION_NED`.
    pub odometry: bool,
    /// The winch drum in the local NED frame, m.
    pub winch_ned: [f64; 3],
    /// Stop after this long of wall-clock time, s.
    pub duration_s: f64,
}

/// What the flight did, from the simulator's ground truth.
#[derive(Debug, Clone, Serialize, Default)]
pub struct SitlSummary {
    /// Scenario name.
    pub scenario: String,
    /// The tether's reach, m.
    pub l_max_m: f64,
    /// Largest true distance from the winch, m.
    pub max_radius_m: f64,
    /// Physics steps with the vehicle beyond L_max.
    pub violation_steps: u64,
    /// Lowest true altitude above the winch, m.
    pub min_altitude_m: f64,
    /// [`max_radius_m`](Self::max_radius_m) while in offboard mode (flying the application's,
    /// or through the bridge Leash's, setpoints), m.
    pub offboard_max_radius_m: f64,
    /// [`violation_steps`](Self::violation_steps) while in offboard mode.
    pub offboard_violation_steps: u64,
    /// [`min_altitude_m`](Self::min_altitude_m) while in offboard mode, m.
    pub offboard_min_altitude_m: f64,
    /// Final true position in the winch frame, m.
    pub final_position_m: [f64; 3],
    /// Wall-clock time spent in offboard mode, s.
    pub offboard_s: f64,
    /// Setpoints flown, by kind.
    pub accel_setpoints: u64,
    /// See `accel_setpoints`.
    pub velocity_setpoints: u64,
    /// See `accel_setpoints`.
    pub position_setpoints: u64,
    /// Setpoints refused (wrong target or frame, FORCE set, nothing to fly).
    pub refused_setpoints: u64,
    /// Times offboard was left because setpoints stopped.
    pub offboard_losses: u64,
    /// Parameter values sent.
    pub param_values_sent: u64,
    /// Datagrams that did not parse.
    pub bad_datagrams: u64,
    /// Physics steps flown.
    pub steps: u64,
    /// Physics steps skipped because the host fell behind real time by more than 50 ms.
    pub skipped_steps: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Hold this point (winch frame).
    Hold(Vector3<f64>),
    Offboard,
}

/// The last setpoint, in the winch frame.
#[derive(Debug, Clone, Copy, Default)]
struct Setpoint {
    p: Option<Vector3<f64>>,
    v: Option<Vector3<f64>>,
    a: Option<Vector3<f64>>,
    yaw: Option<f64>,
    at: Option<Instant>,
}

/// PX4's parameters the emulation uses.
#[derive(Debug, Clone)]
struct Params(Vec<(&'static str, f32)>);

impl Params {
    fn new() -> Self {
        Self(vec![
            ("COM_OF_LOSS_T", 1.0),
            ("MPC_XY_P", 0.95),
            ("MPC_XY_VEL_P_ACC", 1.8),
            ("MPC_XY_VEL_I_ACC", 0.4),
            ("MPC_XY_VEL_MAX", 5.0),
            ("MPC_ACC_HOR_MAX", 5.0),
        ])
    }

    fn get(&self, name: &str) -> f64 {
        self.0
            .iter()
            .find(|(n, _)| *n == name)
            .map_or(0.0, |(_, v)| f64::from(*v))
    }
}

struct Link {
    sock: UdpSocket,
    peer: SocketAddr,
    seq: u8,
}

impl Link {
    fn send(&mut self, component_id: u8, msg: &MavMessage) {
        let header = MavHeader {
            system_id: 1,
            component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let _ = self.sock.send_to(&encode(header, msg), self.peer);
    }
}

/// The PX4-like loop: cascaded position (P) and velocity (PI) control, clamped like PX4.
#[derive(Debug, Default)]
struct PositionLoop {
    integral: Vector3<f64>,
}

impl PositionLoop {
    /// The acceleration for a position, velocity and acceleration setpoint (each optional).
    fn accel(&mut self, params: &Params, s: &PlantState, sp: &Setpoint, dt: f64) -> Vector3<f64> {
        let mut v_cmd = sp.v.unwrap_or_else(Vector3::zeros);
        if let Some(p) = sp.p {
            v_cmd += params.get("MPC_XY_P") * (p - s.p);
        }
        let v_max = params.get("MPC_XY_VEL_MAX");
        if v_cmd.norm() > v_max {
            v_cmd *= v_max / v_cmd.norm();
        }
        let e = v_cmd - s.v;
        self.integral += e * dt;
        let a_max = params.get("MPC_ACC_HOR_MAX");
        let ki = params.get("MPC_XY_VEL_I_ACC");
        if ki > 0.0 && (ki * self.integral).norm() > a_max {
            self.integral *= a_max / (ki * self.integral.norm());
        }
        let mut a = params.get("MPC_XY_VEL_P_ACC") * e
            + ki * self.integral
            + sp.a.unwrap_or_else(Vector3::zeros);
        if a.norm() > a_max {
            a *= a_max / a.norm();
        }
        a
    }
}

/// Flies `scenario`'s vehicle behind MAVLink until `cfg.duration_s` has passed or `stop` is
/// set (the binary sets it on SIGINT and SIGTERM).
pub fn run(
    scenario: &Scenario,
    cfg: &SitlConfig,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<SitlSummary> {
    let sock = UdpSocket::bind(cfg.listen)?;
    sock.set_read_timeout(Some(Duration::from_micros(500)))?;
    let mut link = Link {
        sock,
        peer: cfg.remote,
        seq: 0,
    };
    let frames = Frames {
        winch_ned: cfg.winch_ned,
    };
    let dt = scenario.dt_s;
    let model = scenario.vehicle.clone();
    let plant = scenario.true_plant();
    let gains = ControllerGains::default();
    let gusts = Gusts::new(&scenario.disturbance);
    let p0 = Vector3::from(scenario.initial.position_m);
    let mut s = PlantState {
        p: p0,
        euler: Vector3::new(0.0, 0.0, scenario.initial.yaw_rad),
        tether_length_m: p0.norm() + gains.winch_slack_m,
        ..PlantState::default()
    };
    let l_max = scenario.l_max();
    let mut params = Params::new();
    let mut mode = Mode::Hold(p0);
    let mut winch = WinchController::new(&scenario.winch);
    let mut sp = Setpoint::default();
    let mut yaw_sp = scenario.initial.yaw_rad;
    let mut outer = PositionLoop::default();
    let mut summary = SitlSummary {
        scenario: scenario.name.clone(),
        l_max_m: l_max,
        min_altitude_m: f64::INFINITY,
        offboard_min_altitude_m: f64::INFINITY,
        ..SitlSummary::default()
    };
    let start = Instant::now();
    let (mut next_heartbeat, mut next_telemetry) = (0.0, 0.0);
    let telemetry_period = 1.0 / cfg.telemetry_hz.max(1.0);
    let mut k: u64 = 0;
    let mut buf = [0u8; 2048];
    let mut offboard_since: Option<Instant> = None;
    while start.elapsed().as_secs_f64() < cfg.duration_s
        && !stop.load(std::sync::atomic::Ordering::Relaxed)
    {
        // Everything that has arrived.
        while let Ok((n, from)) = link.sock.recv_from(&mut buf) {
            link.peer = from;
            let Ok(parsed) = split(&buf[..n]) else {
                summary.bad_datagrams += 1;
                continue;
            };
            for f in parsed {
                let Some(msg) = f.message else { continue };
                handle(
                    &msg,
                    &mut Ctx {
                        link: &mut link,
                        params: &mut params,
                        mode: &mut mode,
                        sp: &mut sp,
                        summary: &mut summary,
                        frames: &frames,
                        s: &s,
                    },
                );
            }
        }
        // Offboard loss.
        let loss = Duration::from_secs_f64(params.get("COM_OF_LOSS_T").max(0.0));
        if mode == Mode::Offboard && sp.at.is_none_or(|at| at.elapsed() > loss) {
            mode = Mode::Hold(s.p);
            summary.offboard_losses += 1;
            link.send(
                1,
                &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity: MavSeverity::MAV_SEVERITY_WARNING,
                    text: "Offboard signal lost, holding".into(),
                    ..STATUSTEXT_DATA::default()
                }),
            );
        }
        match (mode, offboard_since) {
            (Mode::Offboard, None) => {
                offboard_since = Some(Instant::now());
                outer.integral = Vector3::zeros();
            }
            (Mode::Hold(_), Some(t)) => {
                summary.offboard_s += t.elapsed().as_secs_f64();
                offboard_since = None;
                outer.integral = Vector3::zeros();
            }
            _ => {}
        }
        // Physics up to now, at most 50 ms behind.
        let now_s = start.elapsed().as_secs_f64();
        let due = (now_s / dt) as u64;
        if due > k + (0.05 / dt) as u64 {
            summary.skipped_steps += due - k - (0.05 / dt) as u64;
            k = due - (0.05 / dt) as u64;
        }
        while k < due {
            let t = k as f64 * dt;
            let (u, hold) = match mode {
                Mode::Hold(p) => {
                    let hold = Setpoint {
                        p: Some(p),
                        ..Setpoint::default()
                    };
                    (outer.accel(&params, &s, &hold, dt), true)
                }
                Mode::Offboard => match (sp.p, sp.v, sp.a) {
                    (None, None, Some(a)) => (a, false),
                    _ => (outer.accel(&params, &s, &sp, dt), false),
                },
            };
            if !hold && let Some(y) = sp.yaw {
                yaw_sp = y;
            }
            let measured = tether_tension(&plant, scenario, &s);
            let input = actuate(
                &gains,
                &model,
                &s,
                &u,
                yaw_sp,
                winch_force(
                    &gains,
                    &model,
                    &s,
                    measured,
                    winch.law(t, s.tether_length_m),
                ),
            );
            s = plant.step(&s, &input, &gusts.at(t), dt);
            if !s.p.iter().all(|x| x.is_finite()) {
                anyhow::bail!("the plant diverged at t = {t:.3} s");
            }
            let r = s.p.norm();
            summary.max_radius_m = summary.max_radius_m.max(r);
            summary.violation_steps += u64::from(r > l_max);
            summary.min_altitude_m = summary.min_altitude_m.min(s.p.z);
            if mode == Mode::Offboard {
                summary.offboard_max_radius_m = summary.offboard_max_radius_m.max(r);
                summary.offboard_violation_steps += u64::from(r > l_max);
                summary.offboard_min_altitude_m = summary.offboard_min_altitude_m.min(s.p.z);
            }
            summary.steps += 1;
            k += 1;
        }
        // Telemetry.
        let boot_ms = (now_s * 1e3) as u32;
        if now_s >= next_heartbeat {
            next_heartbeat += 1.0;
            link.send(1, &heartbeat(mode));
        }
        if now_s >= next_telemetry {
            next_telemetry += telemetry_period;
            let tension = tether_tension(&plant, scenario, &s);
            telemetry(&mut link, &frames, &s, tension, boot_ms, cfg.odometry);
        }
    }
    if let Some(t) = offboard_since {
        summary.offboard_s += t.elapsed().as_secs_f64();
    }
    summary.final_position_m = s.p.into();
    Ok(summary)
}

/// What the tether station measures: the true tension plus the scenario's bias.
fn tether_tension(plant: &PlantParams, scenario: &Scenario, s: &PlantState) -> f64 {
    (plant.tension_n(s) + scenario.disturbance.tension_bias_n).max(0.0)
}

fn heartbeat(mode: Mode) -> MavMessage {
    let custom_mode = match mode {
        Mode::Offboard => PX4_MAIN_OFFBOARD << 16,
        Mode::Hold(_) => (PX4_MAIN_AUTO << 16) | (PX4_SUB_LOITER << 24),
    };
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn telemetry(
    link: &mut Link,
    frames: &Frames,
    s: &PlantState,
    tension_n: f64,
    boot_ms: u32,
    odometry: bool,
) {
    let p = frames.position_to_ned(s.p.into()).map(|x| x as f32);
    let v_ned = vector_to_ned(s.v.into());
    let v = v_ned.map(|x| x as f32);
    // The plant's FLU-in-NWU angles and rates as FRD-in-NED (the same sign flips both ways).
    let rpy = euler_to_leash(s.euler.into());
    let rates = euler_to_leash(s.euler_rate.into()).map(|x| x as f32);
    if odometry {
        let q = euler_to_quaternion(rpy);
        let conj = [q[0], -q[1], -q[2], -q[3]];
        let vb = rotate(conj, v_ned).map(|x| x as f32);
        link.send(
            1,
            &MavMessage::ODOMETRY(ODOMETRY_DATA {
                time_usec: u64::from(boot_ms) * 1000,
                x: p[0],
                y: p[1],
                z: p[2],
                q: q.map(|x| x as f32),
                vx: vb[0],
                vy: vb[1],
                vz: vb[2],
                rollspeed: rates[0],
                pitchspeed: rates[1],
                yawspeed: rates[2],
                frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                ..ODOMETRY_DATA::default()
            }),
        );
    } else {
        link.send(
            1,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: boot_ms,
                x: p[0],
                y: p[1],
                z: p[2],
                vx: v[0],
                vy: v[1],
                vz: v[2],
            }),
        );
    }
    let rpy = rpy.map(|x| x as f32);
    link.send(
        1,
        &MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: boot_ms,
            roll: rpy[0],
            pitch: rpy[1],
            yaw: rpy[2],
            rollspeed: rates[0],
            pitchspeed: rates[1],
            yawspeed: rates[2],
        }),
    );
    for (name, value) in [("TETH_LEN", s.tether_length_m), ("TETH_TEN", tension_n)] {
        link.send(
            1,
            &MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: boot_ms,
                value: value as f32,
                name: name.into(),
            }),
        );
    }
}

struct Ctx<'a> {
    link: &'a mut Link,
    params: &'a mut Params,
    mode: &'a mut Mode,
    sp: &'a mut Setpoint,
    summary: &'a mut SitlSummary,
    frames: &'a Frames,
    s: &'a PlantState,
}

fn for_us(system: u8, component: u8) -> bool {
    matches!(system, 0 | 1) && matches!(component, 0 | 1)
}

// SET_MODE is deprecated in favour of MAV_CMD_DO_SET_MODE, but PX4 still honours it and
// pymavlink's `set_mode` sends it.
#[allow(deprecated)]
fn handle(msg: &MavMessage, cx: &mut Ctx<'_>) {
    match msg {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => setpoint(m, cx),
        MavMessage::COMMAND_LONG(c) if for_us(c.target_system, c.target_component) => {
            let result = command(c, cx);
            cx.link.send(
                1,
                &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    ..COMMAND_ACK_DATA::default()
                }),
            );
        }
        MavMessage::SET_MODE(m) if matches!(m.target_system, 0 | 1) => {
            let _ = set_mode((m.custom_mode >> 16) & 0xFF, cx);
        }
        MavMessage::PARAM_REQUEST_LIST(m) if for_us(m.target_system, m.target_component) => {
            for i in 0..cx.params.0.len() {
                param_value(i, cx);
            }
        }
        MavMessage::PARAM_REQUEST_READ(m) if for_us(m.target_system, m.target_component) => {
            let id = m.param_id.to_str().unwrap_or("").trim_end_matches('\0');
            let index = if m.param_index >= 0 {
                Some(m.param_index as usize).filter(|i| *i < cx.params.0.len())
            } else {
                cx.params.0.iter().position(|(n, _)| *n == id)
            };
            if let Some(i) = index {
                param_value(i, cx);
            }
        }
        MavMessage::PARAM_SET(m) if for_us(m.target_system, m.target_component) => {
            let id = m.param_id.to_str().unwrap_or("").trim_end_matches('\0');
            if let Some(i) = cx.params.0.iter().position(|(n, _)| *n == id)
                && m.param_value.is_finite()
            {
                cx.params.0[i].1 = m.param_value;
                param_value(i, cx);
            }
        }
        _ => {}
    }
}

fn param_value(i: usize, cx: &mut Ctx<'_>) {
    let (name, value) = cx.params.0[i];
    cx.link.send(
        1,
        &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: cx.params.0.len() as u16,
            param_index: i as u16,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    cx.summary.param_values_sent += 1;
}

fn command(c: &COMMAND_LONG_DATA, cx: &mut Ctx<'_>) -> MavResult {
    match c.command {
        // Armed from the start; disarming in the air is refused, as PX4 does without a kill.
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if c.param1 == 1.0 => MavResult::MAV_RESULT_ACCEPTED,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => MavResult::MAV_RESULT_DENIED,
        MavCmd::MAV_CMD_DO_SET_MODE if c.param2.is_finite() && c.param2 >= 0.0 => {
            set_mode(c.param2 as u32, cx)
        }
        _ => MavResult::MAV_RESULT_UNSUPPORTED,
    }
}

fn set_mode(main_mode: u32, cx: &mut Ctx<'_>) -> MavResult {
    match main_mode {
        PX4_MAIN_OFFBOARD => {
            // PX4 enters offboard only while setpoints stream.
            let streaming = cx
                .sp
                .at
                .is_some_and(|at| at.elapsed() < Duration::from_millis(500));
            if streaming {
                *cx.mode = Mode::Offboard;
                MavResult::MAV_RESULT_ACCEPTED
            } else {
                MavResult::MAV_RESULT_DENIED
            }
        }
        PX4_MAIN_AUTO => {
            if *cx.mode == Mode::Offboard {
                *cx.mode = Mode::Hold(cx.s.p);
            }
            MavResult::MAV_RESULT_ACCEPTED
        }
        _ => MavResult::MAV_RESULT_UNSUPPORTED,
    }
}

fn setpoint(m: &SET_POSITION_TARGET_LOCAL_NED_DATA, cx: &mut Ctx<'_>) {
    use PositionTargetTypemask as T;
    let mask = m.type_mask;
    let has = |bits: PositionTargetTypemask| !mask.intersects(bits);
    let pos = has(T::POSITION_TARGET_TYPEMASK_X_IGNORE
        | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | T::POSITION_TARGET_TYPEMASK_Z_IGNORE);
    let vel = has(T::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE);
    let acc = has(T::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE);
    let values = [m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw];
    let refused = !for_us(m.target_system, m.target_component)
        || m.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED
        || mask.contains(T::POSITION_TARGET_TYPEMASK_FORCE_SET)
        || !(pos || vel || acc)
        || !values.iter().all(|x| x.is_finite());
    if refused {
        cx.summary.refused_setpoints += 1;
        return;
    }
    let f = cx.frames;
    *cx.sp = Setpoint {
        p: pos.then(|| f.position_to_leash([m.x, m.y, m.z].map(f64::from)).into()),
        v: vel.then(|| vector_to_leash([m.vx, m.vy, m.vz].map(f64::from)).into()),
        a: acc.then(|| vector_to_leash([m.afx, m.afy, m.afz].map(f64::from)).into()),
        yaw: (!mask.contains(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE)).then(|| -f64::from(m.yaw)),
        at: Some(Instant::now()),
    };
    if *cx.mode == Mode::Offboard {
        if pos {
            cx.summary.position_setpoints += 1;
        } else if vel {
            cx.summary.velocity_setpoints += 1;
        } else {
            cx.summary.accel_setpoints += 1;
        }
    }
}
