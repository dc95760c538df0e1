//! The bridge: an offboard application (or ground station) on one UDP port, the autopilot on
//! another. Every frame passes through unchanged both ways, except the application's
//! `SET_POSITION_TARGET_LOCAL_NED`, which becomes an acceleration, goes through the daemon, and
//! reaches the autopilot as the filtered acceleration setpoint.

use crate::convert::{
    Frames, OuterLoop, euler_to_leash, odometry_to_ned, vector_to_leash, vector_to_ned,
};
use crate::frame::{Frame, FrameError, encode, position_and_velocity_ignored, split};
use client_sdk::prelude::*;
use mavlink::MavHeader;
use mavlink::dialects::common::{
    MavFrame, MavMessage, MavSeverity, ODOMETRY_DATA, PositionTargetTypemask,
    SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// What the bridge sends when it cannot filter (daemon unavailable, no fresh state).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Failsafe {
    /// An acceleration against the last velocity (−k·v, clamped).
    Brake,
    /// A zero-velocity setpoint: the autopilot's own loop stops the vehicle.
    Hold,
}

/// Where the tether station's paid-out length and tension come from. Either way the bridge
/// reads them from any system or component on the autopilot's side.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TetherSource {
    /// Two `NAMED_VALUE_FLOAT`s: the paid-out length (m) and the tension (N).
    NamedValueFloat {
        /// Name of the length.
        length: String,
        /// Name of the tension.
        tension: String,
    },
    /// One `DEBUG_VECT` of this name: `x` the paid-out length (m), `y` the tension (N).
    DebugVect {
        /// The vector's name.
        name: String,
    },
}

/// The bridge's settings.
#[derive(Debug, Clone)]
pub struct BridgeConfig {
    /// Where the application sends to us.
    pub app_listen: SocketAddr,
    /// Where the autopilot sends its stream to us.
    pub autopilot_listen: SocketAddr,
    /// The vehicle the daemon serves.
    pub vehicle: String,
    /// The winch in the autopilot's local frame.
    pub frames: Frames,
    /// Where the tether length and tension come from.
    pub tether: TetherSource,
    /// Oldest tether length and tension the bridge filters with.
    pub max_tether_age: Duration,
    /// The autopilot's system and component ids: setpoints for others are dropped.
    pub target: (u8, u8),
    /// The outer loop for position and velocity setpoints.
    pub outer: OuterLoop,
    /// What to send when the filter cannot answer.
    pub failsafe: Failsafe,
    /// Oldest vehicle state the bridge filters with.
    pub max_state_age: Duration,
    /// Round-trip deadline of the daemon.
    pub deadline: Duration,
    /// Datagrams per second accepted from each side; the rest are dropped.
    pub max_rate_hz: u32,
}

/// What the bridge did, printed by the binary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Frames from the autopilot passed to the application.
    pub to_app: u64,
    /// Frames from the application passed to the autopilot unchanged.
    pub to_autopilot: u64,
    /// Setpoints filtered and sent as accelerations.
    pub filtered: u64,
    /// Setpoints answered with the failsafe.
    pub failsafe: u64,
    /// Datagrams refused as malformed.
    pub malformed: u64,
    /// Datagrams refused for a bad checksum or payload.
    pub bad_crc: u64,
    /// Setpoints for another system or component, or in an unsupported frame; state messages
    /// (`LOCAL_POSITION_NED`, `ODOMETRY`, `ATTITUDE`) from another system or component than
    /// the autopilot's, which are forwarded but not used.
    pub wrong_target: u64,
    /// Datagrams over the rate limit.
    pub flood: u64,
    /// State messages in a frame the bridge cannot use (`ODOMETRY` not in local NED).
    pub unusable_state: u64,
}

impl std::fmt::Display for Counters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "to_app={} to_autopilot={} filtered={} failsafe={} malformed={} bad_crc={} wrong_target={} flood={} unusable_state={}",
            self.to_app,
            self.to_autopilot,
            self.filtered,
            self.failsafe,
            self.malformed,
            self.bad_crc,
            self.wrong_target,
            self.flood,
            self.unusable_state
        )
    }
}

/// A position and velocity in the winch frame, with when it arrived (both clocks: the
/// `Instant` for the age, the monotonic stamp for the daemon).
#[derive(Debug, Clone, Copy)]
struct Fix {
    p: [f64; 3],
    v: [f64; 3],
    at: Instant,
    stamp_ns: u64,
}

#[derive(Debug, Default)]
struct Vehicle {
    fix: Option<Fix>,
    rpy: [f64; 3],
    rates: [f64; 3],
    length: Option<(f64, Instant)>,
    tension: Option<(f64, Instant)>,
}

/// Why the bridge could not filter a setpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NoAnswer {
    StaleState,
    StaleTether,
    Daemon,
}

impl NoAnswer {
    fn text(self) -> &'static str {
        match self {
            Self::StaleState => "leash: vehicle state stale, failsafe sent",
            Self::StaleTether => "leash: tether data stale, failsafe sent",
            Self::Daemon => "leash: filter unavailable, failsafe sent",
        }
    }
}

struct RateLimit {
    window: Instant,
    count: u32,
}

impl RateLimit {
    fn allow(&mut self, max: u32) -> bool {
        if self.window.elapsed() >= Duration::from_secs(1) {
            self.window = Instant::now();
            self.count = 0;
        }
        self.count += 1;
        self.count <= max
    }
}

/// A running bridge.
pub struct Bridge {
    cfg: BridgeConfig,
    app: UdpSocket,
    autopilot: UdpSocket,
    app_peer: Option<SocketAddr>,
    autopilot_peer: Option<SocketAddr>,
    client: Client,
    vehicle: Vehicle,
    counters: Counters,
    limits: [RateLimit; 2],
    last_statustext: Option<Instant>,
}

impl std::fmt::Debug for Bridge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bridge")
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl Bridge {
    /// Binds both sockets and opens the vehicle's client.
    pub fn new(cfg: BridgeConfig) -> anyhow::Result<Self> {
        let app = UdpSocket::bind(cfg.app_listen)?;
        let autopilot = UdpSocket::bind(cfg.autopilot_listen)?;
        for s in [&app, &autopilot] {
            s.set_nonblocking(true)?;
        }
        let client = Client::builder()
            .vehicle(&cfg.vehicle)
            .deadline(cfg.deadline)
            .create()?;
        let limit = || RateLimit {
            window: Instant::now(),
            count: 0,
        };
        Ok(Self {
            cfg,
            app,
            autopilot,
            app_peer: None,
            autopilot_peer: None,
            client,
            vehicle: Vehicle::default(),
            counters: Counters::default(),
            limits: [limit(), limit()],
            last_statustext: None,
        })
    }

    /// The counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Waits up to 2 ms for either side, then handles every datagram that has arrived on
    /// both, so a flood on one side is read (and counted) as fast as it comes.
    pub fn poll(&mut self) -> anyhow::Result<()> {
        use std::os::fd::AsRawFd;
        let mut fds = [&self.autopilot, &self.app].map(|s| libc::pollfd {
            fd: s.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        });
        // SAFETY: `fds` is a valid array of two pollfds for the duration of the call.
        let n = unsafe { libc::poll(fds.as_mut_ptr(), 2, 2) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(e.into());
            }
        }
        let mut buf = [0u8; 2048];
        loop {
            let mut any = false;
            if let Ok((n, from)) = self.autopilot.recv_from(&mut buf) {
                self.autopilot_peer = Some(from);
                self.on_autopilot(&buf[..n]);
                any = true;
            }
            if let Ok((n, from)) = self.app.recv_from(&mut buf) {
                self.app_peer = Some(from);
                self.on_app(&buf[..n]);
                any = true;
            }
            if !any {
                return Ok(());
            }
        }
    }

    /// The frames of a datagram from `side` (0 autopilot, 1 application), or `None` when it is
    /// over the rate limit or refused, each counted.
    fn admit<'d>(&mut self, side: usize, datagram: &'d [u8]) -> Option<Vec<Frame<'d>>> {
        if !self.limits[side].allow(self.cfg.max_rate_hz) {
            self.counters.flood += 1;
            return None;
        }
        match split(datagram) {
            Ok(frames) => Some(frames),
            Err(FrameError::Malformed) => {
                self.counters.malformed += 1;
                None
            }
            Err(FrameError::BadCrc | FrameError::BadPayload) => {
                self.counters.bad_crc += 1;
                None
            }
        }
    }

    fn on_autopilot(&mut self, datagram: &[u8]) {
        let Some(frames) = self.admit(0, datagram) else {
            return;
        };
        for f in &frames {
            let (sys, comp) = self.cfg.target;
            let from_autopilot =
                f.header.system_id == u32::from(sys) && f.header.component_id == comp;
            let state_message = matches!(
                f.message,
                Some(
                    MavMessage::LOCAL_POSITION_NED(_)
                        | MavMessage::ODOMETRY(_)
                        | MavMessage::ATTITUDE(_)
                )
            );
            if state_message && !from_autopilot {
                // Another vehicle's or component's estimate: forwarded, never flown with.
                self.counters.wrong_target += 1;
            }
            match &f.message {
                _ if state_message && !from_autopilot => {}
                Some(MavMessage::LOCAL_POSITION_NED(m)) => {
                    let p = [m.x, m.y, m.z].map(f64::from);
                    let v = [m.vx, m.vy, m.vz].map(f64::from);
                    self.fix(p, v);
                }
                Some(MavMessage::ODOMETRY(m)) => self.odometry(m),
                Some(MavMessage::ATTITUDE(m)) => {
                    self.vehicle.rpy = euler_to_leash([m.roll, m.pitch, m.yaw].map(f64::from));
                    self.vehicle.rates =
                        euler_to_leash([m.rollspeed, m.pitchspeed, m.yawspeed].map(f64::from));
                }
                Some(MavMessage::NAMED_VALUE_FLOAT(m)) => {
                    if let TetherSource::NamedValueFloat { length, tension } = &self.cfg.tether {
                        let name = m.name.to_str().unwrap_or("").trim_end_matches('\0');
                        let value = Some((f64::from(m.value), Instant::now()));
                        if name == length {
                            self.vehicle.length = value;
                        } else if name == tension {
                            self.vehicle.tension = value;
                        }
                    }
                }
                Some(MavMessage::DEBUG_VECT(m)) => {
                    if let TetherSource::DebugVect { name } = &self.cfg.tether
                        && m.name.to_str().unwrap_or("").trim_end_matches('\0') == name
                    {
                        let now = Instant::now();
                        self.vehicle.length = Some((f64::from(m.x), now));
                        self.vehicle.tension = Some((f64::from(m.y), now));
                    }
                }
                _ => {}
            }
            if let Some(app) = self.app_peer {
                let _ = self.app.send_to(f.bytes, app);
                self.counters.to_app += 1;
            }
        }
    }

    /// A position and velocity in the autopilot's NED frame, just received.
    fn fix(&mut self, p_ned: [f64; 3], v_ned: [f64; 3]) {
        if !p_ned.iter().chain(&v_ned).all(|x| x.is_finite()) {
            self.counters.unusable_state += 1;
            return;
        }
        self.vehicle.fix = Some(Fix {
            p: self.cfg.frames.position_to_leash(p_ned),
            v: vector_to_leash(v_ned),
            at: Instant::now(),
            stamp_ns: monotonic_ns(),
        });
    }

    fn odometry(&mut self, m: &ODOMETRY_DATA) {
        let Some(o) = odometry_to_ned(m) else {
            self.counters.unusable_state += 1;
            return;
        };
        self.fix(o.position, o.velocity);
        self.vehicle.rpy = euler_to_leash(o.euler);
        self.vehicle.rates = euler_to_leash(o.rates);
    }

    /// The state to filter with, or why there is none.
    fn state(&self) -> Result<VehicleState, NoAnswer> {
        let fix = self
            .vehicle
            .fix
            .filter(|f| f.at.elapsed() <= self.cfg.max_state_age)
            .ok_or(NoAnswer::StaleState)?;
        let fresh = |x: Option<(f64, Instant)>| {
            x.filter(|(_, at)| at.elapsed() <= self.cfg.max_tether_age)
                .map(|(v, _)| v)
        };
        let (Some(length), Some(tension)) =
            (fresh(self.vehicle.length), fresh(self.vehicle.tension))
        else {
            return Err(NoAnswer::StaleTether);
        };
        Ok(VehicleState {
            stamp_ns: fix.stamp_ns,
            position_m: fix.p,
            velocity_mps: fix.v,
            attitude_rad: self.vehicle.rpy,
            body_rates_radps: self.vehicle.rates,
            tether_length_m: length,
            tether_tension_n: tension,
            ..VehicleState::default()
        })
    }

    fn on_app(&mut self, datagram: &[u8]) {
        let Some(frames) = self.admit(1, datagram) else {
            return;
        };
        for f in &frames {
            if let Some(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)) = &f.message {
                self.setpoint(f.header, sp);
                continue;
            }
            if let Some(ap) = self.autopilot_peer {
                let _ = self.autopilot.send_to(f.bytes, ap);
                self.counters.to_autopilot += 1;
            }
        }
    }

    fn setpoint(&mut self, header: MavHeader, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let (sys, comp) = self.cfg.target;
        let frame_ok = matches!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        if sp.target_system != sys || sp.target_component != comp || !frame_ok {
            self.counters.wrong_target += 1;
            return;
        }
        let Some(ap) = self.autopilot_peer else {
            return;
        };
        let mask = sp.type_mask;
        let ignored = |bits: PositionTargetTypemask| mask.contains(bits);
        use PositionTargetTypemask as T;
        let pos = !ignored(
            T::POSITION_TARGET_TYPEMASK_X_IGNORE
                | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | T::POSITION_TARGET_TYPEMASK_Z_IGNORE,
        );
        let vel = !ignored(
            T::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
        );
        let acc = !ignored(
            T::POSITION_TARGET_TYPEMASK_AX_IGNORE
                | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
                | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE,
        ) && !mask.contains(T::POSITION_TARGET_TYPEMASK_FORCE_SET);
        let answer = self.state().and_then(|state| {
            let f = &self.cfg.frames;
            let p_sp = pos.then(|| f.position_to_leash([sp.x, sp.y, sp.z].map(f64::from)));
            let v_sp = vel.then(|| vector_to_leash([sp.vx, sp.vy, sp.vz].map(f64::from)));
            let a_sp = acc.then(|| vector_to_leash([sp.afx, sp.afy, sp.afz].map(f64::from)));
            let u = self
                .cfg
                .outer
                .accel((state.position_m, state.velocity_mps), p_sp, v_sp, a_sp);
            let nominal = NominalCommand {
                accel_mps2: u,
                yaw_rad: self.vehicle.rpy[2],
                ..NominalCommand::default()
            };
            self.client
                .filter(&state, &nominal, self.cfg.deadline)
                .ok()
                .filter(|cmd| cmd.accel_mps2.iter().all(|a| a.is_finite()))
                .ok_or(NoAnswer::Daemon)
        });
        let out = match answer {
            Ok(cmd) => {
                self.counters.filtered += 1;
                accel_setpoint(sp, vector_to_ned(cmd.accel_mps2))
            }
            Err(why) => {
                self.counters.failsafe += 1;
                self.statustext(header, why);
                let v = self.vehicle.fix.map_or([0.0; 3], |f| f.v);
                match self.cfg.failsafe {
                    Failsafe::Brake => {
                        let brake = self
                            .cfg
                            .outer
                            .accel(([0.0; 3], v), None, Some([0.0; 3]), None);
                        accel_setpoint(sp, vector_to_ned(brake))
                    }
                    Failsafe::Hold => hold_setpoint(sp),
                }
            }
        };
        let _ = self.autopilot.send_to(
            &encode(header, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(out)),
            ap,
        );
    }

    fn statustext(&mut self, header: MavHeader, why: NoAnswer) {
        if self
            .last_statustext
            .is_some_and(|t| t.elapsed() < Duration::from_secs(1))
        {
            return;
        }
        self.last_statustext = Some(Instant::now());
        if let Some(app) = self.app_peer {
            let text = STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_WARNING,
                text: why.text().into(),
            };
            let from = MavHeader {
                system_id: u32::from(self.cfg.target.0),
                component_id: 191, // MAV_COMP_ID_ONBOARD_COMPUTER
                sequence: header.sequence,
            };
            let _ = self
                .app
                .send_to(&encode(from, &MavMessage::STATUSTEXT(text)), app);
        }
    }
}

fn accel_setpoint(
    sp: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    a_ned: [f64; 3],
) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    use PositionTargetTypemask as T;
    let yaw = sp.type_mask
        & (T::POSITION_TARGET_TYPEMASK_YAW_IGNORE | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        type_mask: position_and_velocity_ignored() | yaw,
        afx: a_ned[0] as f32,
        afy: a_ned[1] as f32,
        afz: a_ned[2] as f32,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        ..*sp
    }
}

fn hold_setpoint(sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    use PositionTargetTypemask as T;
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        type_mask: T::POSITION_TARGET_TYPEMASK_X_IGNORE
            | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | T::POSITION_TARGET_TYPEMASK_Z_IGNORE
            | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        ..*sp
    }
}
