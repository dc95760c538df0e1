//! The bridge: an offboard application (or ground station) on one UDP port, the autopilot on
//! another. What the autopilot sends passes to the application unchanged. What the
//! application sends is denied by default ([`crate::policy`]):
//! - its `SET_POSITION_TARGET_LOCAL_NED` becomes an acceleration (the mask read as the
//!   autopilot reads it, through the outer loop), goes through the daemon, and reaches the
//!   autopilot as the filtered acceleration setpoint;
//! - commands and mode changes pass when their content is safe, reads and status pass, and
//!   everything else is refused, with a reason, unless `--allow` names it.
//!
//! The bridge asks the autopilot for the state streams it needs, sends its own `HEARTBEAT` as
//! an onboard controller, and follows the autopilot's mode from its `HEARTBEAT`: the guarantee
//! holds in ArduPilot's GUIDED and PX4's OFFBOARD, and the bridge says so when it does not.

use crate::convert::{
    Frames, MaskRule, OuterLoop, Setpoint, SetpointParts, Tracker, euler_to_leash, local_ned,
    odometry_to_ned, vector_to_leash, vector_to_ned,
};
use crate::frame::{
    Frame, FrameError, Signer, encode, position_and_acceleration_ignored,
    position_and_velocity_ignored, split, velocity_and_acceleration_ignored,
};
use crate::peer::{Peer, Pin, Who};
use crate::policy::{self, Allow, Check, Class};
use client_sdk::prelude::*;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, MISSION_ACK_DATA, MavAutopilot, MavCmd,
    MavEstimatorType, MavFrame, MavMessage, MavMissionResult, MavModeFlag, MavResult, MavSeverity,
    MavState, MavType, ODOMETRY_DATA, PositionTargetTypemask, SET_POSITION_TARGET_GLOBAL_INT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};
use mavlink::{MavHeader, Message};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// What the bridge sends when it cannot filter (daemon unavailable, no fresh state, a
/// fallback answer): a setpoint the autopilot closes its own loop on, never an acceleration
/// computed from a velocity that may be stale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Failsafe {
    /// How long the bridge holds before it falls silent, so that the autopilot's own failsafe
    /// (`GUID_TIMEOUT`, `COM_OF_LOSS_T`) takes over.
    pub hold_for: Duration,
}

/// MAVLink component id the bridge speaks as (`MAV_COMP_ID_ONBOARD_COMPUTER`).
pub const BRIDGE_COMPONENT: u8 = 191;
/// How fast the hold returns a vehicle that is past a barrier, m/s.
const RETURN_SPEED_MPS: f64 = 0.5;
/// ArduCopter's GUIDED custom mode.
const ARDUCOPTER_GUIDED: u32 = 4;
/// PX4's OFFBOARD main mode (custom mode bits 16..24).
const PX4_OFFBOARD: u32 = 6;
/// The state streams the bridge relies on: `ATTITUDE`, `LOCAL_POSITION_NED`, `ODOMETRY`.
const STATE_STREAMS: [u32; 3] = [30, 32, 331];
/// After an origin change or an estimator reset the bridge holds at least this long, and until
/// `SETTLE_STATES` states have come in the new frame.
const SETTLE: Duration = Duration::from_millis(500);
const SETTLE_STATES: u32 = 3;
/// A state stamp that jumps back by more than this is the autopilot restarting, not a sample
/// out of order.
const RESTART_US: u64 = 5_000_000;
/// Refusal kinds whose last telling the bridge keeps (more than the table's rows).
const REFUSALS_KEPT: usize = 1024;
/// Datagrams the bridge reads from each side before it flies the latest setpoint.
const DRAIN_MAX: usize = 256;

/// Where the tether station's paid-out length and tension come from. Either way the bridge
/// reads them only from the tether station (`--tether-station`).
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
    /// The winch in the autopilot's local frame (`--winch-ned`); with `winch_global`, where
    /// it is until the origin is known.
    pub frames: Frames,
    /// The winch as latitude, longitude (degrees) and altitude above mean sea level (m),
    /// placed in the local frame through the autopilot's `GPS_GLOBAL_ORIGIN`.
    pub winch_global: Option<[f64; 3]>,
    /// Where the tether length and tension come from.
    pub tether: TetherSource,
    /// Oldest tether length and tension the bridge filters with.
    pub max_tether_age: Duration,
    /// The autopilot: the vehicle state comes only from it, setpoints go only to it.
    pub autopilot: Peer,
    /// The tether station: the paid-out length and tension come only from it.
    pub station: Peer,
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
    /// Setpoints and commands per second accepted from the application.
    pub max_setpoint_hz: u32,
    pub max_command_hz: u32,
    /// Rate the bridge asks the autopilot to stream its state at, Hz.
    pub telemetry_hz: f64,
    /// What passes on top of the table (`--allow`).
    pub allow: Allow,
    /// Highest takeoff an application may ask for, m above home.
    pub max_takeoff_m: f64,
    /// The radius the daemon keeps the vehicle within (L_eff), when its configuration is
    /// known (`--daemon-config`): a takeoff's top must be inside it.
    pub sphere_m: Option<f64>,
    /// The link's MAVLink 2 signing key: the application's frames must be signed with it,
    /// the autopilot's signed ones are checked, and what the bridge sends is signed.
    pub signing_key: Option<[u8; 32]>,
}

impl BridgeConfig {
    /// The autopilot's system and component ids (component 1 if `--autopilot` names none).
    pub fn target(&self) -> (u8, u8) {
        (self.autopilot.system, self.autopilot.component.unwrap_or(1))
    }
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
    /// Setpoints answered with the failsafe because the daemon's answer was a fallback.
    pub fallback_hold: u64,
    /// Setpoints not answered at all: the failsafe has held longer than its limit.
    pub silent: u64,
    /// Application messages refused (FORCE setpoints, requests that slow the state streams).
    pub refused: u64,
    /// Setpoints filtered while the autopilot was in a mode the guarantee does not cover.
    pub unguarded_mode: u64,
    /// Stream requests sent to the autopilot.
    pub stream_requests: u64,
    /// Frames with the autopilot's or the tether station's ids from another address, and tether
    /// values from anyone but the station: dropped or not used.
    pub spoofed: u64,
    /// State samples not newer than the last one (`time_boot_ms`, `time_usec`): refused.
    pub out_of_order: u64,
    /// Origin changes and estimator resets, each held through.
    pub frame_changes: u64,
    /// Setpoints superseded by a newer one before the daemon was asked.
    pub coalesced: u64,
    /// Application frames without a signature on a signed link: refused.
    pub unsigned: u64,
    /// Frames whose signature is wrong, replayed, or made with a key the bridge was not given:
    /// dropped.
    pub bad_signature: u64,
}

impl std::fmt::Display for Counters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "to_app={} to_autopilot={} filtered={} failsafe={} malformed={} bad_crc={} wrong_target={} flood={} unusable_state={} fallback_hold={} silent={} refused={} unguarded_mode={} stream_requests={} spoofed={} out_of_order={} frame_changes={} coalesced={} unsigned={} bad_signature={}",
            self.to_app,
            self.to_autopilot,
            self.filtered,
            self.failsafe,
            self.malformed,
            self.bad_crc,
            self.wrong_target,
            self.flood,
            self.unusable_state,
            self.fallback_hold,
            self.silent,
            self.refused,
            self.unguarded_mode,
            self.stream_requests,
            self.spoofed,
            self.out_of_order,
            self.frame_changes,
            self.coalesced,
            self.unsigned,
            self.bad_signature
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
    /// The last state stamps, µs: `LOCAL_POSITION_NED`'s and `ODOMETRY`'s.
    last_local_us: Option<u64>,
    last_odometry_us: Option<u64>,
    /// `ODOMETRY`'s `reset_counter`, last seen.
    reset_counter: Option<u8>,
}

/// Whether a state stamped `t_us` is newer than the `last` of its kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Order {
    Newer,
    /// Not newer: refused.
    Old,
    /// Far back: the autopilot restarted.
    Restart,
}

fn order(last: &mut Option<u64>, t_us: u64) -> Order {
    let verdict = match *last {
        Some(l) if t_us + RESTART_US < l => Order::Restart,
        Some(l) if t_us <= l => return Order::Old,
        _ => Order::Newer,
    };
    *last = Some(t_us);
    verdict
}

/// An origin change or an estimator reset the bridge is holding through.
#[derive(Debug, Clone, Copy)]
struct Settle {
    since: Instant,
    states: u32,
    why: &'static str,
}

/// Why the bridge could not filter a setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
enum NoAnswer {
    StaleState,
    StaleTether,
    /// The winch's place in the local frame is unknown or changing.
    Frame(&'static str),
    Daemon,
    /// The daemon fell back; the velocity to hold (Leash's frame): zero, or a slow return
    /// past a barrier.
    Fallback([f64; 3]),
}

impl NoAnswer {
    fn text(self) -> &'static str {
        match self {
            Self::StaleState => "leash: vehicle state stale, failsafe sent",
            Self::StaleTether => "leash: tether data stale, failsafe sent",
            Self::Frame(why) => why,
            Self::Daemon => "leash: filter unavailable, failsafe sent",
            Self::Fallback(_) => "leash: filter fell back, holding",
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

/// What the bridge knows of the autopilot from its `HEARTBEAT`.
#[derive(Debug, Default)]
struct AutopilotLink {
    kind: Option<MavAutopilot>,
    custom_mode: u32,
    /// The mode last warned about, so each unguarded mode is told once.
    warned_mode: Option<u32>,
    /// `LOCAL_POSITION_NED` or `ODOMETRY` frames in the current one-second window, and the
    /// count of the last full window.
    states_in_window: u32,
    states_last_window: u32,
    window: Option<Instant>,
    last_request: Option<Instant>,
    /// Home's altitude above mean sea level, m, from `GLOBAL_POSITION_INT` (`alt` less
    /// `relative_alt`): what PX4's takeoff altitude is read against.
    home_amsl_m: Option<f64>,
    /// The vehicle's height above home, m, from the same message.
    relative_alt_m: Option<f64>,
    /// The local frame's origin from `GPS_GLOBAL_ORIGIN`: latitude and longitude (degrees),
    /// altitude above mean sea level (m). What global setpoints are read against.
    origin: Option<[f64; 3]>,
    last_origin_request: Option<Instant>,
    /// The winch as a point on the ground (latitude, longitude, altitude above mean sea
    /// level): given (`--winch-global`), or `--winch-ned` read about the first origin heard.
    winch_global: Option<[f64; 3]>,
}

impl AutopilotLink {
    /// How this autopilot reads a type mask.
    fn mask_rule(&self) -> MaskRule {
        match self.kind {
            Some(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA) => MaskRule::ArduPilot,
            _ => MaskRule::PerAxis,
        }
    }

    /// Whether the autopilot flies the bridge's setpoints in its current mode, as far as the
    /// heartbeat says: GUIDED for ArduPilot, OFFBOARD for PX4. `None` when the autopilot is
    /// neither or has not said.
    fn guarded(&self) -> Option<bool> {
        match self.kind? {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => {
                Some(self.custom_mode == ARDUCOPTER_GUIDED)
            }
            MavAutopilot::MAV_AUTOPILOT_PX4 => {
                Some((self.custom_mode >> 16) & 0xFF == PX4_OFFBOARD)
            }
            _ => None,
        }
    }
}

/// A running bridge.
pub struct Bridge {
    cfg: BridgeConfig,
    app: UdpSocket,
    autopilot: UdpSocket,
    app_peer: Option<SocketAddr>,
    autopilot_peer: Option<SocketAddr>,
    autopilot_pin: Pin,
    station_pin: Pin,
    /// The winch in the local frame; `None` until the origin places a global winch.
    frames: Option<Frames>,
    settle: Option<Settle>,
    /// The application's latest setpoint, flown once both sockets are drained.
    pending: Option<(MavHeader, SET_POSITION_TARGET_LOCAL_NED_DATA)>,
    signer: Option<Signer>,
    /// Why the bridge cannot go on (the autopilot signs, and no key was given).
    fatal: Option<String>,
    client: Client,
    vehicle: Vehicle,
    link: AutopilotLink,
    tracker: Tracker,
    last_setpoint: Option<Instant>,
    /// The axes on which the filter changed the last nominal command: their integrals wait.
    limited: [bool; 3],
    /// Since when the bridge has answered with the failsafe without a break.
    failing_since: Option<Instant>,
    last_heartbeat: Option<Instant>,
    counters: Counters,
    /// Per side (autopilot, application), then the application's setpoints and commands.
    limits: [RateLimit; 4],
    last_statustext: Option<Instant>,
    /// When each refusal was last told, by its text (a kind of message or command and its
    /// reason), so that every kind is told; cleared past `REFUSALS_KEPT` kinds.
    refusals_told: std::collections::HashMap<String, Instant>,
    /// A go-to the bridge flies for the application (`DO_REPOSITION`): a position setpoint it
    /// filters at each new state until the application sends its own, or the mode changes.
    goto: Option<(MavHeader, SET_POSITION_TARGET_LOCAL_NED_DATA)>,
}

/// Which rate limit a `STATUSTEXT` is under.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Told {
    Always,
    Failsafe,
    Refusal,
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
        anyhow::ensure!(
            cfg.telemetry_hz.is_finite() && (1.0..=1000.0).contains(&cfg.telemetry_hz),
            "telemetry rate {} Hz: must be 1 to 1000",
            cfg.telemetry_hz
        );
        let app = UdpSocket::bind(cfg.app_listen)?;
        let autopilot = UdpSocket::bind(cfg.autopilot_listen)?;
        for s in [&app, &autopilot] {
            s.set_nonblocking(true)?;
        }
        let link = AutopilotLink {
            winch_global: cfg.winch_global,
            ..AutopilotLink::default()
        };
        let client = Client::builder()
            .vehicle(&cfg.vehicle)
            .deadline(cfg.deadline)
            .create()?;
        let limit = || RateLimit {
            window: Instant::now(),
            count: 0,
        };
        let (autopilot_pin, station_pin) = (Pin::new(cfg.autopilot), Pin::new(cfg.station));
        let frames = cfg.winch_global.is_none().then_some(cfg.frames);
        let signer = cfg.signing_key.map(|k| Signer::new(k, 0));
        Ok(Self {
            cfg,
            app,
            autopilot,
            app_peer: None,
            autopilot_peer: autopilot_pin.address,
            autopilot_pin,
            station_pin,
            frames,
            settle: None,
            pending: None,
            signer,
            fatal: None,
            client,
            vehicle: Vehicle::default(),
            link,
            tracker: Tracker::default(),
            last_setpoint: None,
            limited: [false; 3],
            failing_since: None,
            last_heartbeat: None,
            counters: Counters::default(),
            limits: [limit(), limit(), limit(), limit()],
            last_statustext: None,
            refusals_told: std::collections::HashMap::new(),
            goto: None,
        })
    }

    /// The counters so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Waits up to 2 ms for either side, then handles every datagram that has arrived on
    /// both (up to `DRAIN_MAX` from each), so a flood on one side is read (and counted) as fast
    /// as it comes. Then it flies the latest setpoint: one daemon call however many setpoints
    /// came, made once the state socket is drained. Then the bridge's own heartbeat and stream
    /// requests, when due.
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
        for _ in 0..DRAIN_MAX {
            let mut any = false;
            if let Ok((n, from)) = self.autopilot.recv_from(&mut buf) {
                self.on_autopilot(&buf[..n], from);
                any = true;
            }
            if let Ok((n, from)) = self.app.recv_from(&mut buf) {
                self.app_peer = Some(from);
                self.on_app(&buf[..n]);
                any = true;
            }
            if !any {
                break;
            }
        }
        if let Some(why) = self.fatal.take() {
            anyhow::bail!(why);
        }
        if let Some((header, sp)) = self.pending.take() {
            self.setpoint(header, &sp);
        }
        self.housekeeping();
        Ok(())
    }

    /// The bridge's own heartbeat (1 Hz, both sides) and, while the state stream is missing or
    /// slower than asked, the stream requests (every 2 s).
    fn housekeeping(&mut self) {
        let now = Instant::now();
        let header = self.own_header();
        if self
            .last_heartbeat
            .is_none_or(|t| now - t >= Duration::from_secs(1))
        {
            self.last_heartbeat = Some(now);
            let hb = self.wire(
                header,
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }),
            );
            for (sock, peer) in [
                (&self.autopilot, self.autopilot_peer),
                (&self.app, self.app_peer),
            ] {
                if let Some(peer) = peer {
                    let _ = sock.send_to(&hb, peer);
                }
            }
        }
        let link = &mut self.link;
        if let Some(start) = link.window
            && now - start >= Duration::from_secs(1)
        {
            link.states_last_window = link.states_in_window;
            link.states_in_window = 0;
            link.window = Some(now);
        }
        let (Some(peer), Some(_)) = (self.autopilot_peer, link.kind) else {
            return;
        };
        let (sys, comp) = self.cfg.target();
        let mut asks = Vec::new();
        // The local frame's origin, for global setpoints: asked for until it comes.
        if link.origin.is_none()
            && link
                .last_origin_request
                .is_none_or(|t| now - t >= Duration::from_secs(2))
        {
            link.last_origin_request = Some(now);
            asks.push(COMMAND_LONG_DATA {
                param1: 49.0, // GPS_GLOBAL_ORIGIN
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                target_system: sys,
                target_component: comp,
                ..COMMAND_LONG_DATA::default()
            });
        }
        let slow = f64::from(link.states_last_window) < 0.8 * self.cfg.telemetry_hz;
        if slow
            && link
                .last_request
                .is_none_or(|t| now - t >= Duration::from_secs(2))
        {
            link.last_request = Some(now);
            let interval_us = 1e6 / self.cfg.telemetry_hz;
            for id in [32.0, 30.0] {
                asks.push(COMMAND_LONG_DATA {
                    param1: id,
                    param2: interval_us as f32,
                    command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    target_system: sys,
                    target_component: comp,
                    ..COMMAND_LONG_DATA::default()
                });
            }
        }
        for ask in asks {
            let frame = self.wire(header, &MavMessage::COMMAND_LONG(ask));
            let _ = self.autopilot.send_to(&frame, peer);
            self.counters.stream_requests += 1;
        }
    }

    /// A frame the bridge sends: signed when the link is.
    fn wire(&self, header: MavHeader, message: &MavMessage) -> Vec<u8> {
        match &self.signer {
            Some(s) => s.encode(header, message),
            None => encode(header, message),
        }
    }

    fn own_header(&self) -> MavHeader {
        MavHeader {
            system_id: u32::from(self.cfg.target().0),
            component_id: BRIDGE_COMPONENT,
            sequence: 0,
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

    fn on_autopilot(&mut self, datagram: &[u8], from: SocketAddr) {
        let Some(frames) = self.admit(0, datagram) else {
            return;
        };
        let mut fresh = false;
        for f in &frames {
            // MAVLink system ids are one byte; the header carries them wider.
            let (sys, comp) = (f.header.system_id as u8, f.header.component_id);
            let autopilot = self.autopilot_pin.judge(sys, comp, from);
            let station = self.station_pin.judge(sys, comp, from);
            if autopilot == Who::Spoof || station == Who::Spoof {
                // The autopilot's or the station's ids from another address: dropped.
                self.counters.spoofed += 1;
                continue;
            }
            let from_autopilot = autopilot == Who::Itself;
            let from_station = station == Who::Itself;
            if f.signed {
                match &self.signer {
                    Some(s) if !s.verify(f) => {
                        self.counters.bad_signature += 1;
                        continue;
                    }
                    Some(_) => {}
                    None if from_autopilot => {
                        // The autopilot would reject every unsigned setpoint the bridge sends.
                        self.fatal = Some(format!(
                            "the autopilot ({}) signs its MAVLink 2 frames and no \
                             --signing-key-file was given: it would reject the bridge's \
                             unsigned setpoints; give the link's signing key",
                            self.cfg.autopilot
                        ));
                        return;
                    }
                    None => {
                        self.counters.bad_signature += 1;
                        continue;
                    }
                }
            }
            if from_autopilot && self.autopilot_peer.replace(from) != Some(from) {
                // Setpoints go where the autopilot itself speaks from, not to whoever else
                // (a tether station, a camera) shares its side.
                self.last_heartbeat = None; // introduce the bridge at once
            }
            let tether_value = match (&f.message, &self.cfg.tether) {
                (
                    Some(MavMessage::NAMED_VALUE_FLOAT(m)),
                    TetherSource::NamedValueFloat { length, tension },
                ) => {
                    let name = m.name.to_str().unwrap_or("").trim_end_matches('\0');
                    name == length || name == tension
                }
                (Some(MavMessage::DEBUG_VECT(m)), TetherSource::DebugVect { name }) => {
                    m.name.to_str().unwrap_or("").trim_end_matches('\0') == name
                }
                _ => false,
            };
            if tether_value && !from_station {
                // Forwarded, as any other telemetry, but never filtered with.
                self.counters.spoofed += 1;
            }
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
                _ if tether_value && !from_station => {}
                Some(MavMessage::HEARTBEAT(hb)) if from_autopilot => self.heartbeat(hb),
                Some(MavMessage::LOCAL_POSITION_NED(m)) => {
                    let t_us = u64::from(m.time_boot_ms) * 1000;
                    if self.stamped(t_us, false) {
                        let p = [m.x, m.y, m.z].map(f64::from);
                        let v = [m.vx, m.vy, m.vz].map(f64::from);
                        fresh |= self.fix(p, v);
                    }
                }
                Some(MavMessage::ODOMETRY(m)) => fresh |= self.odometry(m),
                Some(MavMessage::GPS_GLOBAL_ORIGIN(m)) if from_autopilot => {
                    self.origin([
                        f64::from(m.latitude) * 1e-7,
                        f64::from(m.longitude) * 1e-7,
                        f64::from(m.altitude) * 1e-3,
                    ]);
                }
                Some(MavMessage::GLOBAL_POSITION_INT(m)) if from_autopilot => {
                    self.link.home_amsl_m = Some(f64::from(m.alt - m.relative_alt) * 1e-3);
                    self.link.relative_alt_m = Some(f64::from(m.relative_alt) * 1e-3);
                }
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
        if fresh {
            self.fly_goto();
        }
    }

    /// Whether a state stamped `t_us` (of `ODOMETRY`, else of `LOCAL_POSITION_NED`) is newer
    /// than the last of its kind; one far older is the autopilot restarting, held through
    /// like an estimator reset.
    fn stamped(&mut self, t_us: u64, odometry: bool) -> bool {
        let last = if odometry {
            &mut self.vehicle.last_odometry_us
        } else {
            &mut self.vehicle.last_local_us
        };
        match order(last, t_us) {
            Order::Newer => true,
            Order::Old => {
                self.counters.out_of_order += 1;
                false
            }
            Order::Restart => {
                self.hold_through("leash: autopilot restarted, holding");
                true
            }
        }
    }

    /// Holds the vehicle through an origin change or an estimator reset, and says so.
    fn hold_through(&mut self, why: &'static str) {
        self.counters.frame_changes += 1;
        self.settle = Some(Settle {
            since: Instant::now(),
            states: 0,
            why,
        });
        self.tell(
            self.own_header(),
            MavSeverity::MAV_SEVERITY_WARNING,
            why,
            Told::Always,
        );
    }

    /// The autopilot's `GPS_GLOBAL_ORIGIN`. The first places a global winch in the local frame,
    /// or ties a local one to the ground; a different one moves the local frame under the
    /// winch, whose place is read again about it, and the vehicle is held meanwhile.
    fn origin(&mut self, origin: [f64; 3]) {
        let link = &mut self.link;
        let old = link.origin.replace(origin);
        let winch = *link
            .winch_global
            .get_or_insert_with(|| global_of(origin, self.cfg.frames.winch_ned));
        let moved = old.is_some_and(|o| {
            let d = ned_of(o, origin);
            d.iter().any(|x| x.abs() > 0.01)
        });
        if old.is_none() || moved {
            self.frames = Some(Frames {
                winch_ned: ned_of(origin, winch),
            });
            self.vehicle.fix = None; // placed about the frame before
        }
        if moved {
            self.hold_through("leash: local origin changed, holding");
        }
    }

    /// One step of the go-to: its position setpoint, filtered like the application's. It ends
    /// when the autopilot leaves the modes the filter covers.
    fn fly_goto(&mut self) {
        let Some((header, sp)) = self.goto.clone() else {
            return;
        };
        if self.link.guarded() != Some(true) {
            self.goto = None;
            self.tell(
                header,
                MavSeverity::MAV_SEVERITY_INFO,
                "leash: reposition ended: mode changed",
                Told::Always,
            );
            return;
        }
        self.queue(header, sp);
    }

    /// A go-to (`DO_REPOSITION`, or a guided `MISSION_ITEM` with `current` 2): the point
    /// (latitude and longitude in degrees, the altitude in `frame`) becomes a position setpoint
    /// the bridge flies through the filter, in GUIDED or OFFBOARD only. Answered as `reply`
    /// asks: a `COMMAND_ACK` or a `MISSION_ACK`, and a `STATUSTEXT` when refused.
    fn reposition(
        &mut self,
        header: MavHeader,
        [lat, lon]: [f64; 2],
        alt: f32,
        frame: MavFrame,
        reply: GoTo,
    ) {
        use PositionTargetTypemask as T;
        if self.link.guarded() != Some(true) {
            self.refuse_goto(header, reply, "not GUIDED/OFFBOARD");
            return;
        }
        if !(lat.is_finite() && lon.is_finite() && alt.is_finite()) {
            self.refuse_goto(header, reply, "give the point");
            return;
        }
        let (sys, comp) = self.cfg.target();
        let global = SET_POSITION_TARGET_GLOBAL_INT_DATA {
            target_system: sys,
            target_component: comp,
            coordinate_frame: frame,
            type_mask: velocity_and_acceleration_ignored()
                | T::POSITION_TARGET_TYPEMASK_YAW_IGNORE
                | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            lat_int: (lat * 1e7).round() as i32,
            lon_int: (lon * 1e7).round() as i32,
            alt,
            ..SET_POSITION_TARGET_GLOBAL_INT_DATA::default()
        };
        match global_to_local(&global, self.link.origin, self.link.home_amsl_m) {
            Ok(local) => {
                self.goto = Some((header, local));
                self.answer_goto(header, reply, true);
            }
            Err(why) => self.refuse_goto(header, reply, why),
        }
    }

    /// A go-to's answer: accepted or denied, as its kind expects.
    fn answer_goto(&mut self, header: MavHeader, reply: GoTo, accepted: bool) {
        let Some(app) = self.app_peer else {
            return;
        };
        let ack = match reply {
            GoTo::Reposition => MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_DO_REPOSITION,
                result: if accepted {
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                },
                ..ack_to(header)
            }),
            GoTo::MissionItem => MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: header.system_id as u8,
                target_component: header.component_id,
                mavtype: if accepted {
                    MavMissionResult::MAV_MISSION_ACCEPTED
                } else {
                    MavMissionResult::MAV_MISSION_DENIED
                },
                ..MISSION_ACK_DATA::default()
            }),
        };
        let _ = self.app.send_to(&self.wire(self.own_header(), &ack), app);
    }

    fn refuse_goto(&mut self, header: MavHeader, reply: GoTo, why: &str) {
        self.answer_goto(header, reply, false);
        let what = match reply {
            GoTo::Reposition => "REPOSITION",
            GoTo::MissionItem => "go-to",
        };
        self.refuse(header, None, &format!("leash: {what} refused: {why}"));
    }

    fn heartbeat(&mut self, hb: &HEARTBEAT_DATA) {
        let link = &mut self.link;
        if link.kind.is_none() {
            link.window = Some(Instant::now());
        }
        link.kind = Some(hb.autopilot);
        link.custom_mode = hb.custom_mode;
        if link.guarded() == Some(true) {
            link.warned_mode = None;
        }
    }

    /// A position and velocity in the autopilot's NED frame, just received; whether it was
    /// usable.
    fn fix(&mut self, p_ned: [f64; 3], v_ned: [f64; 3]) -> bool {
        if !p_ned.iter().chain(&v_ned).all(|x| x.is_finite()) {
            self.counters.unusable_state += 1;
            return false;
        }
        self.link.states_in_window += 1;
        if let Some(s) = &mut self.settle {
            s.states += 1;
            if s.states >= SETTLE_STATES && s.since.elapsed() >= SETTLE {
                self.settle = None;
                self.tell(
                    self.own_header(),
                    MavSeverity::MAV_SEVERITY_INFO,
                    "leash: frame known again, filtering",
                    Told::Always,
                );
            }
        }
        // Before a global winch is placed the position is kept in the local frame (the hold
        // needs only the velocity); `state` refuses it.
        let frames = self.frames.unwrap_or_default();
        self.vehicle.fix = Some(Fix {
            p: frames.position_to_leash(p_ned),
            v: vector_to_leash(v_ned),
            at: Instant::now(),
            stamp_ns: monotonic_ns(),
        });
        true
    }

    /// An `ODOMETRY`: in local NED, from an estimator that bounds its error (not the naive
    /// type), not failed (`quality` −1), newer than the last; a changed `reset_counter` is an
    /// estimator reset, held through.
    fn odometry(&mut self, m: &ODOMETRY_DATA) -> bool {
        let usable =
            m.estimator_type != MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE && m.quality >= 0;
        let Some(o) = odometry_to_ned(m).filter(|_| usable) else {
            self.counters.unusable_state += 1;
            return false;
        };
        if !self.stamped(m.time_usec, true) {
            return false;
        }
        if self
            .vehicle
            .reset_counter
            .replace(m.reset_counter)
            .is_some_and(|c| c != m.reset_counter)
        {
            self.hold_through("leash: estimator reset, holding");
        }
        self.vehicle.rpy = euler_to_leash(o.euler);
        self.vehicle.rates = euler_to_leash(o.rates);
        self.fix(o.position, o.velocity)
    }

    /// The state to filter with, or why there is none.
    fn state(&self) -> Result<VehicleState, NoAnswer> {
        if self.frames.is_none() {
            return Err(NoAnswer::Frame(
                "leash: winch not placed: no GPS_GLOBAL_ORIGIN yet",
            ));
        }
        if let Some(s) = self.settle {
            return Err(NoAnswer::Frame(s.why));
        }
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

    /// Deny by default (`policy`): each frame is filtered, checked, passed or refused.
    /// (`SET_MODE` is deprecated, and still what many applications send.)
    #[allow(deprecated)]
    fn on_app(&mut self, datagram: &[u8]) {
        let Some(frames) = self.admit(1, datagram) else {
            return;
        };
        for f in &frames {
            // On a signed link every frame of the application is signed with its key.
            match (&self.signer, f.signed) {
                (Some(_), false) => {
                    self.counters.unsigned += 1;
                    self.refuse(
                        f.header,
                        None,
                        "leash: unsigned frame refused: the link is signed",
                    );
                    continue;
                }
                (Some(s), true) if !s.verify(f) => {
                    self.counters.bad_signature += 1;
                    continue;
                }
                (None, true) => {
                    self.counters.bad_signature += 1;
                    self.refuse(
                        f.header,
                        None,
                        "leash: signed frame refused: the bridge has no signing key",
                    );
                    continue;
                }
                _ => {}
            }
            let Some(message) = &f.message else {
                // Outside the common dialect: only what `--allow` names by id.
                let id = f.message_id.to_string();
                if self.cfg.allow.allows(&id) {
                    self.forward(f.bytes);
                } else {
                    self.refuse(
                        f.header,
                        None,
                        &format!("leash: message {id} refused: unknown"),
                    );
                }
                continue;
            };
            let name = message.message_name();
            // Each kind under its own rate: setpoints, commands, the rest (the side's limit).
            let kind = match message {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)
                | MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_) => {
                    Some((2, self.cfg.max_setpoint_hz))
                }
                MavMessage::COMMAND_LONG(_)
                | MavMessage::COMMAND_INT(_)
                | MavMessage::SET_MODE(_) => Some((3, self.cfg.max_command_hz)),
                _ => None,
            };
            if let Some((i, max)) = kind
                && !self.limits[i].allow(max)
            {
                self.counters.flood += 1;
                continue;
            }
            match message {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                    self.goto = None; // the application flies its own again
                    self.queue(f.header, sp.clone());
                }
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_REPOSITION => {
                    // In COMMAND_LONG the point is in degrees, the altitude above mean sea level.
                    let point = [c.param5, c.param6].map(f64::from);
                    let frame = MavFrame::MAV_FRAME_GLOBAL;
                    self.reposition(f.header, point, c.param7, frame, GoTo::Reposition);
                }
                MavMessage::COMMAND_INT(c) if c.command == MavCmd::MAV_CMD_DO_REPOSITION => {
                    let point = [c.x, c.y].map(|v| f64::from(v) * 1e-7);
                    self.reposition(f.header, point, c.z, c.frame, GoTo::Reposition);
                }
                // A ground station's "fly to here" in ArduPilot's GUIDED: a waypoint with
                // `current` 2, which is not stored in the mission.
                MavMessage::MISSION_ITEM_INT(m)
                    if m.current == 2 && m.command == MavCmd::MAV_CMD_NAV_WAYPOINT =>
                {
                    let point = [m.x, m.y].map(|v| f64::from(v) * 1e-7);
                    self.reposition(f.header, point, m.z, m.frame, GoTo::MissionItem);
                }
                MavMessage::MISSION_ITEM(m)
                    if m.current == 2 && m.command == MavCmd::MAV_CMD_NAV_WAYPOINT =>
                {
                    let point = [m.x, m.y].map(f64::from);
                    self.reposition(f.header, point, m.z, m.frame, GoTo::MissionItem);
                }
                MavMessage::SET_POSITION_TARGET_GLOBAL_INT(sp) => {
                    self.goto = None;
                    match global_to_local(sp, self.link.origin, self.link.home_amsl_m) {
                        Ok(local) => self.queue(f.header, local),
                        Err(why) => {
                            let text = format!("leash: global setpoint refused: {why}");
                            self.refuse(f.header, None, &text);
                        }
                    }
                }
                MavMessage::COMMAND_LONG(c) => {
                    let given = |x: f32| x.is_finite() && x != 0.0;
                    let args = CommandArgs {
                        p: [c.param1, c.param2, c.param3],
                        alt: c.param7,
                        point: given(c.param5) || given(c.param6),
                    };
                    self.command(f, c.command, args);
                }
                MavMessage::COMMAND_INT(c) => {
                    // `z` is the altitude; only a relative frame reads as a height above home.
                    let z = if matches!(
                        c.frame,
                        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                    ) {
                        c.z
                    } else {
                        f32::NAN
                    };
                    let given = |x: i32| x != 0 && x != i32::MAX;
                    let args = CommandArgs {
                        p: [c.param1, c.param2, c.param3],
                        alt: z,
                        point: given(c.x) || given(c.y),
                    };
                    self.command(f, c.command, args);
                }
                MavMessage::SET_MODE(m) => match policy::mode(self.link.kind, m.custom_mode) {
                    Ok(_) => self.forward(f.bytes),
                    Err(why) if !self.cfg.allow.allows(name) => {
                        self.refuse(f.header, None, &format!("leash: SET_MODE refused: {why}"));
                    }
                    Err(_) => self.forward(f.bytes),
                },
                _ => {
                    let rule = policy::message(name);
                    if rule.class == Class::Passes || self.cfg.allow.allows(name) {
                        self.forward(f.bytes);
                    } else {
                        self.refuse(
                            f.header,
                            None,
                            &format!("leash: {name} refused: {}", rule.why),
                        );
                    }
                }
            }
        }
    }

    /// A command from the application.
    fn command(&mut self, f: &Frame<'_>, cmd: MavCmd, params: CommandArgs) {
        let (rule, check) = policy::command(cmd);
        let name = format!("{cmd:?}");
        let verdict = match (rule.class, check) {
            (Class::Passes, _) => Ok(()),
            (Class::Checked, Some(check)) => self.check_command(check, params),
            _ => Err(rule.why),
        };
        match verdict {
            Ok(()) => self.forward(f.bytes),
            Err(_) if self.cfg.allow.allows(&name) => self.forward(f.bytes),
            Err(why) => {
                let short = name.trim_start_matches("MAV_CMD_");
                self.refuse(
                    f.header,
                    Some(cmd),
                    &format!("leash: {short} refused: {why}"),
                );
            }
        }
    }

    fn check_command(&self, check: Check, args: CommandArgs) -> Result<(), &'static str> {
        let ([p1, p2, p3], alt) = (args.p, args.alt);
        match check {
            // Land or hold where it is: PX4 flies to a given point first.
            Check::Here if args.point => Err("at a point unfiltered"),
            Check::Here => Ok(()),
            Check::Mode => policy::mode(
                self.link.kind,
                policy::do_set_mode_custom(self.link.kind, p2, p3),
            )
            .map(|_| ()),
            // Arm (1), or disarm (0) unless forced (21196): a forced disarm in the air is a
            // fall, and flight termination says so plainly.
            Check::Arming if p1 == 1.0 || (p1 == 0.0 && p2 != 21196.0) => Ok(()),
            Check::Arming => Err("forced disarm"),
            Check::Pause if p1 == 0.0 => Ok(()),
            Check::Pause => Err("continue unfiltered"),
            Check::Interval if STATE_STREAMS.contains(&(p1 as u32)) => {
                Err("state streams are the bridge's")
            }
            Check::Interval => Ok(()),
            Check::Takeoff => {
                // ArduPilot reads the altitude above home; PX4 above mean sea level.
                let above_home = match self.link.kind {
                    Some(MavAutopilot::MAV_AUTOPILOT_PX4) => {
                        let home = self.link.home_amsl_m.ok_or("home altitude unknown")?;
                        f64::from(alt) - home
                    }
                    _ => f64::from(alt),
                };
                if !above_home.is_finite() {
                    return Err("give the altitude");
                }
                if above_home > self.cfg.max_takeoff_m {
                    return Err("above --max-takeoff-m");
                }
                let Some(l_eff) = self.cfg.sphere_m else {
                    return Ok(());
                };
                // Straight up from where the vehicle is to that height above home: inside the
                // sphere the daemon keeps, which ArduPilot's or PX4's own takeoff flies to
                // unfiltered.
                let fix = self
                    .vehicle
                    .fix
                    .filter(|f| f.at.elapsed() <= self.cfg.max_state_age)
                    .ok_or("no fresh state")?;
                let p = fix.p;
                let up = above_home - self.link.relative_alt_m.unwrap_or(0.0);
                let top = (p[0] * p[0] + p[1] * p[1] + (p[2] + up).powi(2)).sqrt();
                if top > l_eff {
                    Err("above the tether's sphere")
                } else {
                    Ok(())
                }
            }
        }
    }

    fn forward(&mut self, bytes: &[u8]) {
        if let Some(ap) = self.autopilot_peer {
            let _ = self.autopilot.send_to(bytes, ap);
            self.counters.to_autopilot += 1;
        }
    }

    /// Tells the application that its message was refused: a `COMMAND_ACK` `DENIED` for a
    /// command, and a `STATUSTEXT` with the reason.
    fn refuse(&mut self, header: MavHeader, command: Option<MavCmd>, why: &str) {
        self.counters.refused += 1;
        let Some(app) = self.app_peer else {
            return;
        };
        let from = self.own_header();
        if let Some(command) = command {
            let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command,
                result: MavResult::MAV_RESULT_DENIED,
                ..ack_to(header)
            });
            let _ = self.app.send_to(&self.wire(from, &ack), app);
        }
        self.tell(
            header,
            MavSeverity::MAV_SEVERITY_WARNING,
            why,
            Told::Refusal,
        );
    }

    /// A setpoint to fly once both sockets are drained (it supersedes one not yet flown), if it
    /// is for the autopilot, in a local frame and not FORCE; else refused, with the reason.
    fn queue(&mut self, header: MavHeader, sp: SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let (sys, comp) = self.cfg.target();
        let why = if sp.target_system != sys || sp.target_component != comp {
            self.counters.wrong_target += 1;
            "leash: setpoint refused: not the autopilot's id"
        } else if local_ned(sp.coordinate_frame, 0.0, [0.0; 3], [[0.0; 3]; 3]).is_none() {
            self.counters.wrong_target += 1;
            "leash: setpoint refused: not a local frame"
        } else if sp
            .type_mask
            .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET)
        {
            // Both autopilots refuse a FORCE setpoint; so does the bridge, and it says so.
            "leash: FORCE setpoints refused"
        } else {
            if self.pending.replace((header, sp)).is_some() {
                self.counters.coalesced += 1;
            }
            return;
        };
        self.refuse(header, None, why);
    }

    #[allow(deprecated)] // MAV_FRAME_BODY_OFFSET_NED: still what ArduCopter reads
    fn setpoint(&mut self, header: MavHeader, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        // The four local frames, read into local NED at the vehicle's heading and position.
        let here = self.vehicle.fix.as_ref().map_or([f64::NAN; 3], |fix| {
            self.frames.unwrap_or_default().position_to_ned(fix.p)
        });
        let Some([p_ned, v_ned, a_ned]) = local_ned(
            sp.coordinate_frame,
            -self.vehicle.rpy[2],
            here,
            [
                [sp.x, sp.y, sp.z].map(f64::from),
                [sp.vx, sp.vy, sp.vz].map(f64::from),
                [sp.afx, sp.afy, sp.afz].map(f64::from),
            ],
        ) else {
            return; // `queue` admits local frames only
        };
        let Some(ap) = self.autopilot_peer else {
            return;
        };
        if self.link.guarded() != Some(true) {
            self.counters.unguarded_mode += 1;
            if self.link.warned_mode != Some(self.link.custom_mode) {
                self.link.warned_mode = Some(self.link.custom_mode);
                self.tell(
                    header,
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "leash: not GUIDED/OFFBOARD, tether guarantee off",
                    Told::Always,
                );
            }
        }
        let now = Instant::now();
        let dt = self
            .last_setpoint
            .map(|t| (now - t).as_secs_f64())
            .filter(|&dt| dt < 0.5);
        self.last_setpoint = Some(now);
        // ArduCopter reads the yaw of both body frames (BODY_NED, BODY_OFFSET_NED) as relative
        // to the heading (GCS_Mavlink.cpp, `yaw_relative`); the setpoint the bridge sends is in
        // local NED, so it carries the absolute one.
        let mut sp = sp.clone();
        if matches!(
            sp.coordinate_frame,
            MavFrame::MAV_FRAME_BODY_NED | MavFrame::MAV_FRAME_BODY_OFFSET_NED
        ) {
            sp.yaw = (f64::from(sp.yaw) - self.vehicle.rpy[2]) as f32;
        }
        let sp = &sp;
        let parts = SetpointParts::from_mask(sp.type_mask.bits(), self.link.mask_rule());
        let f = self.frames.unwrap_or_default();
        let wanted = Setpoint {
            // NED and Leash's NWU share their axes' order: north, east (west), down (up).
            parts,
            p: f.position_to_leash(p_ned),
            v: vector_to_leash(v_ned),
            a: vector_to_leash(a_ned),
        };
        let answer = self.state().and_then(|state| {
            let u = self.tracker.accel(
                &self.cfg.outer,
                (state.position_m, state.velocity_mps),
                &wanted,
                dt,
                self.limited,
            );
            let nominal = NominalCommand {
                accel_mps2: u,
                yaw_rad: self.vehicle.rpy[2],
                ..NominalCommand::default()
            };
            let cmd = self
                .client
                .filter(&state, &nominal, self.cfg.deadline)
                .ok()
                .filter(|cmd| cmd.accel_mps2.iter().all(|a| a.is_finite()))
                .ok_or(NoAnswer::Daemon)?;
            // A fallback's acceleration is the brake of an instantaneous plant. Through an
            // autopilot's jerk limit (5 m/s³ in ArduCopter's GUIDED) a maximum brake of 11 m/s²
            // takes two seconds to arrive and overshoots, and its climb is outward too: in SITL
            // it swung the vehicle 4.5 m past the tether. The autopilot's own stop at zero
            // velocity is closed on the truth of its own loop: hold instead, for every reason.
            if cmd.is_fallback() {
                // Past a barrier (at rest beyond L_eff, say), a zero-velocity hold would keep
                // the vehicle there: ask for a slow return along the barriers' gradients.
                let mut back = [0.0; 3];
                if cmd.reason() == Some(FallbackReason::OutsideEnvelope) {
                    let p = state.position_m;
                    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                    if cmd.tether_barrier_m2 < 0.0 && r > 1e-6 {
                        back = p.map(|x| -x / r);
                    }
                    if cmd.ground_barrier_m < 0.0 {
                        back[2] += 1.0;
                    }
                    let n = (back[0] * back[0] + back[1] * back[1] + back[2] * back[2]).sqrt();
                    if n > 1e-9 {
                        back = back.map(|x| RETURN_SPEED_MPS * x / n);
                    }
                }
                return Err(NoAnswer::Fallback(back));
            }
            self.limited = [0, 1, 2].map(|i| (cmd.accel_mps2[i] - u[i]).abs() > 0.05);
            Ok(cmd)
        });
        let out = match answer {
            Ok(cmd) => {
                self.counters.filtered += 1;
                self.failing_since = None;
                accel_setpoint(sp, vector_to_ned(cmd.accel_mps2))
            }
            Err(why) => {
                self.tracker.reset();
                let since = *self.failing_since.get_or_insert(now);
                if now - since > self.cfg.failsafe.hold_for {
                    // Silent: the autopilot's own failsafe takes over.
                    self.counters.silent += 1;
                    return;
                }
                let mut v = [0.0; 3];
                if let NoAnswer::Fallback(back) = why {
                    self.counters.fallback_hold += 1;
                    v = back;
                }
                let hold = if self.link.mask_rule() == MaskRule::ArduPilot {
                    // ArduCopter with GUIDED_OPTIONS bits 4 and 5 (what a filtered acceleration
                    // interface needs) zeroes its velocity error every cycle, so a velocity
                    // setpoint is only shaped, not closed: from the target it had integrated
                    // from the accelerations, a zero-velocity "hold" swung a SITL vehicle from
                    // rest at 9.9 m to 13.9 m. So the bridge closes the hold itself, on a fresh
                    // estimate only: `a = kv·(v_hold − v)`. Without a fresh one it falls silent
                    // at once and GUID_TIMEOUT stops the vehicle; it never holds an
                    // acceleration computed from a stale velocity.
                    let Some(fix) = self
                        .vehicle
                        .fix
                        .filter(|f| f.at.elapsed() <= self.cfg.max_state_age)
                    else {
                        self.counters.silent += 1;
                        return;
                    };
                    let kv = self.cfg.outer.kv;
                    let mut a = [0, 1, 2].map(|i| kv * (v[i] - fix.v[i]));
                    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
                    if n > self.cfg.outer.max_accel {
                        a = a.map(|x| x * self.cfg.outer.max_accel / n);
                    }
                    accel_setpoint(sp, vector_to_ned(a))
                } else {
                    hold_setpoint(sp, vector_to_ned(v), -self.vehicle.rpy[2])
                };
                self.counters.failsafe += 1;
                self.tell(
                    header,
                    MavSeverity::MAV_SEVERITY_WARNING,
                    why.text(),
                    Told::Failsafe,
                );
                hold
            }
        };
        let _ = self.autopilot.send_to(
            &self.wire(header, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(out)),
            ap,
        );
    }

    /// A `STATUSTEXT` to the application: the failsafe at most once a second, each refusal
    /// (by its text) at most once a second, the mode warning whenever it is due.
    fn tell(&mut self, header: MavHeader, severity: MavSeverity, text: &str, kind: Told) {
        let recent = |t: &Instant| t.elapsed() < Duration::from_secs(1);
        match kind {
            Told::Always => {}
            Told::Failsafe => {
                if self.last_statustext.as_ref().is_some_and(recent) {
                    return;
                }
                self.last_statustext = Some(Instant::now());
            }
            Told::Refusal => {
                if self.refusals_told.get(text).is_some_and(recent) {
                    return;
                }
                if self.refusals_told.len() >= REFUSALS_KEPT {
                    self.refusals_told.clear(); // unknown ids from a flood, say
                }
                self.refusals_told.insert(text.to_owned(), Instant::now());
            }
        }
        if let Some(app) = self.app_peer {
            let text = STATUSTEXT_DATA {
                severity,
                text: text.into(),
                ..STATUSTEXT_DATA::default()
            };
            let from = MavHeader {
                sequence: header.sequence,
                ..self.own_header()
            };
            let _ = self
                .app
                .send_to(&self.wire(from, &MavMessage::STATUSTEXT(text)), app);
        }
    }
}

/// A `COMMAND_ACK` addressed to the sender of `header`.
fn ack_to(header: MavHeader) -> COMMAND_ACK_DATA {
    COMMAND_ACK_DATA {
        target_system: header.system_id as u8,
        target_component: header.component_id,
        ..COMMAND_ACK_DATA::default()
    }
}

/// Which kind of go-to the application sent, for its answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum GoTo {
    Reposition,
    MissionItem,
}

/// What a command carries that its check reads.
#[derive(Debug, Clone, Copy)]
struct CommandArgs {
    /// `param1` to `param3`.
    p: [f32; 3],
    /// The altitude: `param7`, or a relative `COMMAND_INT`'s `z` (else NaN).
    alt: f32,
    /// Whether a latitude or longitude is given (`param5`/`param6`, or `x`/`y`).
    point: bool,
}

/// Earth's mean radius, m (the flat-earth reading of a global setpoint near the origin).
const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// A point (latitude, longitude in degrees, altitude above mean sea level in m) in the local
/// NED frame about `origin`: flat earth, which within a tether's reach of the origin is off by
/// millimetres.
fn ned_of(origin: [f64; 3], point: [f64; 3]) -> [f64; 3] {
    let [lat0, lon0, alt0] = origin;
    [
        (point[0] - lat0).to_radians() * EARTH_RADIUS_M,
        (point[1] - lon0).to_radians() * EARTH_RADIUS_M * lat0.to_radians().cos(),
        alt0 - point[2],
    ]
}

/// The inverse of [`ned_of`].
fn global_of(origin: [f64; 3], ned: [f64; 3]) -> [f64; 3] {
    let [lat0, lon0, alt0] = origin;
    [
        lat0 + (ned[0] / EARTH_RADIUS_M).to_degrees(),
        lon0 + (ned[1] / (EARTH_RADIUS_M * lat0.to_radians().cos())).to_degrees(),
        alt0 - ned[2],
    ]
}

/// A global setpoint as the local one it names, about the local frame's `origin` (latitude,
/// longitude in degrees, altitude above mean sea level): flat earth, which within a tether's
/// reach of the origin is off by millimetres. The altitude is above mean sea level in the
/// `GLOBAL` frames and above home (`home_amsl`) in the `RELATIVE_ALT` ones; a terrain frame is
/// refused. Velocity and acceleration are NED already.
#[allow(deprecated)] // MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: still what applications send
fn global_to_local(
    sp: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
    origin: Option<[f64; 3]>,
    home_amsl: Option<f64>,
) -> Result<SET_POSITION_TARGET_LOCAL_NED_DATA, &'static str> {
    use MavFrame::*;
    let [lat0, lon0, alt0] = origin.ok_or("no global origin yet")?;
    let amsl = match sp.coordinate_frame {
        MAV_FRAME_GLOBAL | MAV_FRAME_GLOBAL_INT => f64::from(sp.alt),
        MAV_FRAME_GLOBAL_RELATIVE_ALT | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => {
            f64::from(sp.alt) + home_amsl.ok_or("home altitude unknown")?
        }
        _ => return Err("frame not filtered"),
    };
    let (lat, lon) = (f64::from(sp.lat_int) * 1e-7, f64::from(sp.lon_int) * 1e-7);
    let [north, east, down] = ned_of([lat0, lon0, alt0], [lat, lon, amsl]);
    Ok(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: sp.time_boot_ms,
        target_system: sp.target_system,
        target_component: sp.target_component,
        coordinate_frame: MAV_FRAME_LOCAL_NED,
        type_mask: sp.type_mask,
        x: north as f32,
        y: east as f32,
        z: down as f32,
        vx: sp.vx,
        vy: sp.vy,
        vz: sp.vz,
        afx: sp.afx,
        afy: sp.afy,
        afz: sp.afz,
        yaw: sp.yaw,
        yaw_rate: sp.yaw_rate,
    })
}

fn accel_setpoint(
    sp: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    a_ned: [f64; 3],
) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    use PositionTargetTypemask as T;
    let yaw = sp.type_mask
        & (T::POSITION_TARGET_TYPEMASK_YAW_IGNORE | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        // The acceleration is in local NED whatever frame the application used.
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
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

/// A velocity (`v_ned`: zero, or a slow return) at the current yaw (`yaw_ned`, rad), which both
/// autopilots close their own loops on.
fn hold_setpoint(
    sp: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    v_ned: [f64; 3],
    yaw_ned: f64,
) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    use PositionTargetTypemask as T;
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        type_mask: position_and_acceleration_ignored()
            | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: v_ned[0] as f32,
        vy: v_ned[1] as f32,
        vz: v_ned[2] as f32,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: yaw_ned as f32,
        yaw_rate: 0.0,
        ..*sp
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(deprecated)]
    fn a_global_setpoint_is_the_local_one_it_names() {
        // 13 m north and 5 m east of an origin at 47.4° N, 10 m above it.
        let origin = [47.4, 8.5, 400.0];
        let north = 13.0 / EARTH_RADIUS_M;
        let east = 5.0 / (EARTH_RADIUS_M * 47.4f64.to_radians().cos());
        let sp = SET_POSITION_TARGET_GLOBAL_INT_DATA {
            lat_int: ((47.4 + north.to_degrees()) * 1e7).round() as i32,
            lon_int: ((8.5 + east.to_degrees()) * 1e7).round() as i32,
            alt: 410.0,
            vx: 1.0,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_INT,
            ..SET_POSITION_TARGET_GLOBAL_INT_DATA::default()
        };
        let local = global_to_local(&sp, Some(origin), None).unwrap();
        assert_eq!(local.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        // degE7 is 1.1 cm of latitude.
        assert!(
            (local.x - 13.0).abs() < 0.02 && (local.y - 5.0).abs() < 0.02,
            "{local:?}"
        );
        assert!(
            (local.z + 10.0).abs() < 1e-3 && local.vx == 1.0,
            "{local:?}"
        );
        // Above home: home 2 m above the origin, 8 m above home is 10 m above the origin.
        let relative = SET_POSITION_TARGET_GLOBAL_INT_DATA {
            alt: 8.0,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            ..sp.clone()
        };
        let local = global_to_local(&relative, Some(origin), Some(402.0)).unwrap();
        assert!((local.z + 10.0).abs() < 1e-3, "{local:?}");
        assert_eq!(
            global_to_local(&relative, Some(origin), None).unwrap_err(),
            "home altitude unknown"
        );
        assert_eq!(
            global_to_local(&sp, None, None).unwrap_err(),
            "no global origin yet"
        );
        let terrain = SET_POSITION_TARGET_GLOBAL_INT_DATA {
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
            ..sp
        };
        assert!(global_to_local(&terrain, Some(origin), Some(402.0)).is_err());
    }
}
