//! The wire contract: fixed-size `#[repr(C)]` payloads that cross iceoryx2 shared memory.
//!
//! Conventions for every message:
//! - Inertial frame, z up, the winch drum at the origin (metres).
//! - Stamps are nanoseconds since `CLOCK_MONOTONIC` of the host that all peers share.
//! - `contract_version` must equal [`CONTRACT_VERSION`]; a receiver rejects anything else.
//! - Enumerations travel as raw integers and are decoded with `status()` / `reason()` so that a
//!   corrupt or hostile byte pattern in shared memory can never produce an invalid Rust enum.

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

/// Version of this wire contract. Bump it on every change of layout or meaning.
pub const CONTRACT_VERSION: u32 = 2;

/// Largest number of constraint rows that can be reported in the bitmask (see [`constraint_bit`]).
pub const MAX_CONSTRAINT_BITS: u32 = 64;

/// Vehicle state as measured by the autopilot's estimator.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("leash::VehicleState::v3")
)]
pub struct VehicleState {
    /// Must equal [`CONTRACT_VERSION`].
    pub contract_version: u32,
    /// Validity bits, see [`state_flags`]; a field whose bit is clear is ignored.
    pub flags: u32,
    /// Sequence number assigned by the publisher, strictly increasing.
    pub seq: u64,
    /// Time of the measurement, ns since CLOCK_MONOTONIC.
    pub stamp_ns: u64,
    /// Position of the vehicle's centre of mass relative to the winch, m (x, y, z up).
    pub position_m: [f64; 3],
    /// Inertial velocity, m/s.
    pub velocity_mps: [f64; 3],
    /// Roll, pitch, yaw (ZYX Euler angles), rad.
    pub attitude_rad: [f64; 3],
    /// Euler-angle rates (roll, pitch, yaw rate), rad/s.
    pub body_rates_radps: [f64; 3],
    /// Tether length paid out by the winch, m.
    pub tether_length_m: f64,
    /// Measured tether tension at the vehicle, N (0 when slack).
    pub tether_tension_n: f64,
    /// The estimator's inertial acceleration p̈ (z up), m/s². Used only when
    /// [`state_flags::ACCEL_VALID`] is set in `flags` (PX4's `vehicle_local_position.a{x,y,z}`).
    pub accel_mps2: [f64; 3],
    /// The drum's payout speed `ℓ̇` (positive paying out), m/s, as the winch measures it. Used
    /// only when [`state_flags::TETHER_RATE_VALID`] is set; a winch Leash commands
    /// (`tether.commands-winch`) needs it.
    pub tether_rate_mps: f64,
}

/// Bits of [`VehicleState::flags`].
pub mod state_flags {
    /// `accel_mps2` carries a measured or estimated acceleration.
    pub const ACCEL_VALID: u32 = 1 << 0;
    /// `tether_rate_mps` carries the drum's measured payout speed.
    pub const TETHER_RATE_VALID: u32 = 1 << 1;
    /// Every bit this contract version defines; a receiver refuses others.
    pub const KNOWN: u32 = ACCEL_VALID | TETHER_RATE_VALID;
}

impl VehicleState {
    /// The measured acceleration, if the publisher marked it valid.
    pub fn measured_accel(&self) -> Option<[f64; 3]> {
        (self.flags & state_flags::ACCEL_VALID != 0).then_some(self.accel_mps2)
    }

    /// The drum's measured payout speed, m/s, if the publisher marked it valid.
    pub fn measured_tether_rate(&self) -> Option<f64> {
        (self.flags & state_flags::TETHER_RATE_VALID != 0).then_some(self.tether_rate_mps)
    }
}

impl Default for VehicleState {
    fn default() -> Self {
        Self {
            contract_version: CONTRACT_VERSION,
            flags: 0,
            seq: 0,
            stamp_ns: 0,
            position_m: [0.0, 0.0, 1.0],
            velocity_mps: [0.0; 3],
            attitude_rad: [0.0; 3],
            body_rates_radps: [0.0; 3],
            tether_length_m: 1.0,
            tether_tension_n: 0.0,
            accel_mps2: [0.0; 3],
            tether_rate_mps: 0.0,
        }
    }
}

/// The autopilot's nominal outer-loop command.
///
/// `accel_mps2` is the *thrust acceleration less gravity*: `u = U_f·R·e3/m − g·e3`. The drift
/// (tether tension, drag, disturbances) acts on top of it: `p̈ = u + f(x)`. Hover with a slack
/// tether and no wind is `u = 0`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("leash::NominalCommand::v2")
)]
pub struct NominalCommand {
    /// Must equal [`CONTRACT_VERSION`].
    pub contract_version: u32,
    /// Bits of [`nominal_flags`] (0 unless the publisher says otherwise).
    pub flags: u32,
    /// Sequence number assigned by the publisher, strictly increasing.
    pub seq: u64,
    /// Time the command was computed, ns since CLOCK_MONOTONIC.
    pub stamp_ns: u64,
    /// Commanded translational acceleration u_x, u_y, u_z (thrust less gravity), m/s².
    pub accel_mps2: [f64; 3],
    /// Yaw setpoint, rad.
    pub yaw_rad: f64,
    /// Winch torque command, N·m.
    pub winch_torque_nm: f64,
}

impl Default for NominalCommand {
    fn default() -> Self {
        Self {
            contract_version: CONTRACT_VERSION,
            flags: 0,
            seq: 0,
            stamp_ns: 0,
            accel_mps2: [0.0; 3],
            yaw_rad: 0.0,
            winch_torque_nm: 0.0,
        }
    }
}

/// What the filter did with a nominal command.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CommandStatus {
    /// The nominal command satisfied every constraint and is forwarded unchanged.
    Passthrough = 0,
    /// The command was changed to the closest one that satisfies every constraint.
    Modified = 1,
    /// No verified solution: the most-braking command within the limits, see [`FallbackReason`].
    Fallback = 2,
}

impl CommandStatus {
    /// Decodes a raw wire value.
    pub fn from_u8(raw: u8) -> Option<Self> {
        match raw {
            0 => Some(Self::Passthrough),
            1 => Some(Self::Modified),
            2 => Some(Self::Fallback),
            _ => None,
        }
    }

    /// Lower-case name used in CSV and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Passthrough => "passthrough",
            Self::Modified => "modified",
            Self::Fallback => "fallback",
        }
    }
}

/// Why a command is a fallback. `None` for passthrough and modified commands.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FallbackReason {
    /// Not a fallback.
    None = 0,
    /// A state field is NaN or infinite.
    NonFiniteState = 1,
    /// A state field is finite but outside the physical envelope (range, speed, rates, tension).
    StateOutOfEnvelope = 2,
    /// The reported tether length is negative.
    NegativeTetherLength = 3,
    /// A nominal-command field is NaN or infinite.
    NonFiniteNominal = 4,
    /// A nominal-command field is finite but outside its allowed range.
    NominalOutOfRange = 5,
    /// The freshest valid state is older than the configured maximum age (or from the future).
    StaleState = 6,
    /// The QP has no solution within the input limits.
    Infeasible = 7,
    /// The solver stopped without a verified solution (iteration or time limit, numerical error).
    SolverFailure = 8,
    /// No nominal command or no state arrived within the deadline.
    Watchdog = 9,
    /// The message carries another contract version.
    ContractMismatch = 10,
    /// The sequence number did not increase: a replayed or reordered sample.
    OutOfOrder = 11,
    /// The state is past a barrier's braking curve: no command can be proven safe, and the
    /// answer is the maximum-authority brake along that barrier's gradient.
    OutsideEnvelope = 12,
    /// Leash commands the winch (`tether.commands-winch`) but the state does not carry the
    /// drum's speed (`state_flags::TETHER_RATE_VALID`): the drum's rows cannot be built.
    DrumRateMissing = 13,
}

impl FallbackReason {
    /// All reasons, in wire order.
    ///
    /// cbindgen:ignore
    pub const ALL: [FallbackReason; 14] = [
        Self::None,
        Self::NonFiniteState,
        Self::StateOutOfEnvelope,
        Self::NegativeTetherLength,
        Self::NonFiniteNominal,
        Self::NominalOutOfRange,
        Self::StaleState,
        Self::Infeasible,
        Self::SolverFailure,
        Self::Watchdog,
        Self::ContractMismatch,
        Self::OutOfOrder,
        Self::OutsideEnvelope,
        Self::DrumRateMissing,
    ];

    /// Decodes a raw wire value.
    pub fn from_u8(raw: u8) -> Option<Self> {
        Self::ALL.get(raw as usize).copied()
    }

    /// Kebab-case name used in CSV and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::NonFiniteState => "non-finite-state",
            Self::StateOutOfEnvelope => "state-out-of-envelope",
            Self::NegativeTetherLength => "negative-tether-length",
            Self::NonFiniteNominal => "non-finite-nominal",
            Self::NominalOutOfRange => "nominal-out-of-range",
            Self::StaleState => "stale-state",
            Self::Infeasible => "infeasible",
            Self::SolverFailure => "solver-failure",
            Self::Watchdog => "watchdog",
            Self::ContractMismatch => "contract-mismatch",
            Self::OutOfOrder => "out-of-order",
            Self::OutsideEnvelope => "outside-envelope",
            Self::DrumRateMissing => "drum-rate-missing",
        }
    }
}

/// Bit positions of [`FilteredCommand::active_constraints`].
pub mod constraint_bit {
    /// Tether-sphere barrier row is active (binding).
    pub const TETHER: u64 = 1 << 0;
    /// Ground barrier row is active.
    pub const GROUND: u64 = 1 << 1;
    /// Minimum-thrust row is active.
    pub const MIN_THRUST: u64 = 1 << 2;
    /// Thrust-magnitude cone is active.
    pub const THRUST_CONE: u64 = 1 << 3;
    /// Tilt cone is active.
    pub const TILT_CONE: u64 = 1 << 4;
    /// Speed row (the envelope speed) is active.
    pub const SPEED: u64 = 1 << 5;
    /// The tether's tension row (`tether.working-load-n`).
    pub const TENSION: u64 = 1 << 6;
    /// First keep-out sphere; keep-out `i` is `KEEP_OUT_0 << i`, for i < 32.
    pub const KEEP_OUT_0: u64 = 1 << 8;
    /// The slack floor `T ≥ T_min` of a drum Leash commands (`tether.slack-floor-n`).
    pub const SLACK: u64 = 1 << 40;
    /// The drum's payout speed limit, either way (`tether.commands-winch`).
    pub const DRUM_SPEED: u64 = 1 << 41;
    /// The drum's torque limit, either way (`tether.commands-winch`).
    pub const DRUM_TORQUE: u64 = 1 << 42;
}

/// The safe command, one per nominal command (or per watchdog period while inputs are missing).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("leash::FilteredCommand::v2")
)]
pub struct FilteredCommand {
    /// Must equal [`CONTRACT_VERSION`].
    pub contract_version: u32,
    /// [`CommandStatus`] as u8.
    pub status: u8,
    /// [`FallbackReason`] as u8.
    pub reason: u8,
    /// Bits of [`command_flags`]: what the robust layer saw on this tick.
    pub flags: u16,
    /// Sequence number of this filtered command, per vehicle.
    pub seq: u64,
    /// Publication time, ns since CLOCK_MONOTONIC.
    pub stamp_ns: u64,
    /// `seq` of the state this command was computed from (0: none).
    pub state_seq: u64,
    /// `stamp_ns` of that state.
    pub state_stamp_ns: u64,
    /// `seq` of the nominal command this answers (0: watchdog, none).
    pub nominal_seq: u64,
    /// `stamp_ns` of that nominal command.
    pub nominal_stamp_ns: u64,
    /// Safe translational acceleration (thrust less gravity, as in [`NominalCommand`]), m/s².
    pub accel_mps2: [f64; 3],
    /// Yaw setpoint, rad.
    pub yaw_rad: f64,
    /// Winch torque, N·m.
    pub winch_torque_nm: f64,
    /// Bitmask of binding constraints at the solution, see [`constraint_bit`].
    pub active_constraints: u64,
    /// Tether barrier h = L_eff² − ‖p‖², m² (≥ 0 inside the sphere less margin).
    pub tether_barrier_m2: f64,
    /// Ground barrier h = z − z_min, m.
    pub ground_barrier_m: f64,
    /// Tether braking-curve barrier h_b = s(h) + ḣ, m²/s (≥ 0 inside the envelope).
    pub tether_curve_m2ps: f64,
    /// Wall time spent in the filter for this command, ns.
    pub solve_ns: u64,
    /// Interior-point iterations (0 for the exact fast path and fallbacks).
    pub iterations: u32,
    /// Reserved, zero.
    pub reserved2: u32,
    /// The disturbance observer's estimate of the unmodelled acceleration, m/s².
    pub disturbance_mps2: [f64; 3],
    /// Bound on the observer's error that this tick's rows were tightened by, m/s².
    pub observer_error_mps2: f64,
    /// Command period the filter measured (smoothed peak), s; 0 before two commands.
    pub command_period_s: f64,
}

/// Bits of [`NominalCommand::flags`].
pub mod nominal_flags {
    /// The publisher busy-polls for the answer to this command: the daemon need not notify
    /// its event (one syscall less per tick). A client that may sleep leaves it clear.
    pub const CLIENT_POLLS: u32 = 1 << 0;
}

/// Bits of [`FilteredCommand::flags`].
pub mod command_flags {
    /// The disturbance estimate exceeds what the declared bounds allow: the model is wrong or
    /// the world is harsher than declared. The command still enforces the barrier with the
    /// estimate as measured, or is the maximum brake.
    pub const BOUND_EXCEEDED: u16 = 1 << 0;
    /// The observer is still converging after a start or reset (its error bound is decaying).
    pub const OBSERVER_TRANSIENT: u16 = 1 << 1;
    /// The measured command period is longer than the configured one, or the state's measured
    /// age (command stamp less state stamp) than `barrier.state-delay-s`; the margin was widened.
    pub const PERIOD_WIDENED: u16 = 1 << 2;
    /// The answer is the maximum-authority brake along the barrier gradient.
    pub const MAX_BRAKE: u16 = 1 << 3;
    /// The speed row was dropped: with it, the rows had no common solution. The tether and
    /// ground rows still hold; the speed may pass the envelope's.
    pub const SPEED_RELAXED: u16 = 1 << 4;
    /// The tension row (`[tether] working-load-n`) took the disturbance estimate as measured,
    /// not its worst case within the declared bounds: robust, the rows had no common solution
    /// (its worst case and the ground's or the sphere's pull apart, as after a reset near the
    /// winch). The tether and ground rows still hold robustly; the tension row only for the
    /// estimated disturbance, and where even that left no common solution, loosened by the
    /// least amount that lets the others be met.
    pub const TENSION_RELAXED: u16 = 1 << 5;
    /// The rows had no common solution with the slack floor (`tether.slack-floor-n`), which was
    /// dropped for this tick: the tether may go slack. The others still hold.
    pub const SLACK_DROPPED: u16 = 1 << 6;
}

impl Default for FilteredCommand {
    fn default() -> Self {
        Self {
            contract_version: CONTRACT_VERSION,
            status: CommandStatus::Fallback as u8,
            reason: FallbackReason::Watchdog as u8,
            flags: 0,
            seq: 0,
            stamp_ns: 0,
            state_seq: 0,
            state_stamp_ns: 0,
            nominal_seq: 0,
            nominal_stamp_ns: 0,
            accel_mps2: [0.0; 3],
            yaw_rad: 0.0,
            winch_torque_nm: 0.0,
            active_constraints: 0,
            tether_barrier_m2: 0.0,
            ground_barrier_m: 0.0,
            tether_curve_m2ps: 0.0,
            solve_ns: 0,
            iterations: 0,
            reserved2: 0,
            disturbance_mps2: [0.0; 3],
            observer_error_mps2: 0.0,
            command_period_s: 0.0,
        }
    }
}

impl FilteredCommand {
    /// Decoded status; `None` if the wire byte is not a known status.
    pub fn status(&self) -> Option<CommandStatus> {
        CommandStatus::from_u8(self.status)
    }

    /// Decoded fallback reason; `None` if the wire byte is not a known reason.
    pub fn reason(&self) -> Option<FallbackReason> {
        FallbackReason::from_u8(self.reason)
    }

    /// True when the disturbance estimate was beyond the declared bounds on this tick.
    pub fn bound_exceeded(&self) -> bool {
        self.flags & command_flags::BOUND_EXCEEDED != 0
    }

    /// True when the command is a fallback (or carries an unknown status, which is treated alike).
    pub fn is_fallback(&self) -> bool {
        !matches!(
            self.status(),
            Some(CommandStatus::Passthrough | CommandStatus::Modified)
        )
    }
}

/// Daemon run state carried in [`Diagnostics::daemon_state`].
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DaemonState {
    /// Serving.
    Running = 0,
    /// Shutting down; no further filtered commands will follow.
    Stopping = 1,
}

/// Latency percentiles of one histogram, ns.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("leash::LatencySummary::v2")
)]
pub struct LatencySummary {
    /// Samples recorded since the daemon started.
    pub count: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest sample, ns.
    pub max_ns: u64,
}

/// How the daemon waits for one vehicle's commands ([`Diagnostics::wait_mode`]).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitInForce {
    /// Asleep on the command's event.
    Event = 0,
    /// Spinning shortly before each expected command, asleep otherwise.
    Hybrid = 1,
    /// Configured hybrid, in event mode for now: spins missed or lost their CPU.
    HybridDegraded = 2,
    /// Hybrid configured, but the commands are not periodic (yet): event waits.
    HybridLearning = 3,
    /// The whole loop busy-polls (`run --spin`).
    Spin = 4,
}

impl WaitInForce {
    /// The wire code back as a mode; `None` for an unknown code.
    pub fn from_u8(code: u8) -> Option<Self> {
        Some(match code {
            0 => Self::Event,
            1 => Self::Hybrid,
            2 => Self::HybridDegraded,
            3 => Self::HybridLearning,
            4 => Self::Spin,
            _ => return None,
        })
    }

    /// Its name in `stats`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Event => "event",
            Self::Hybrid => "hybrid",
            Self::HybridDegraded => "hybrid-degraded",
            Self::HybridLearning => "hybrid-learning",
            Self::Spin => "spin",
        }
    }
}

/// Periodic per-vehicle summary published by the daemon.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(ZeroCopySend),
    type_name("leash::Diagnostics::v4")
)]
pub struct Diagnostics {
    /// Must equal [`CONTRACT_VERSION`].
    pub contract_version: u32,
    /// [`DaemonState`] as u8.
    pub daemon_state: u8,
    /// [`WaitInForce`] as u8: how the daemon waits for this vehicle's commands now.
    pub wait_mode: u8,
    /// Reserved, zero.
    pub reserved: [u8; 2],
    /// Sequence number of this diagnostics sample.
    pub seq: u64,
    /// Publication time, ns since CLOCK_MONOTONIC.
    pub stamp_ns: u64,
    /// Daemon uptime, ns.
    pub uptime_ns: u64,
    /// Nominal commands filtered.
    pub ticks: u64,
    /// Commands forwarded unchanged.
    pub passthrough: u64,
    /// Commands modified by the QP.
    pub modified: u64,
    /// Fallback commands (all reasons, watchdog included).
    pub fallback: u64,
    /// Fallback commands per [`FallbackReason`] (index = wire code).
    pub fallback_by_reason: [u64; 16],
    /// Ticks whose latency exceeded the configured budget.
    pub deadline_misses: u64,
    /// Samples rejected at the transport (wrong version, out of order).
    pub rejected_samples: u64,
    /// Filter solve time.
    pub solve: LatencySummary,
    /// Receipt of the nominal command to publication of the filtered one.
    pub tick: LatencySummary,
    /// Nominal command stamp to publication.
    pub end_to_end: LatencySummary,
    /// Ticks whose disturbance estimate exceeded the declared bounds.
    pub bound_exceeded: u64,
    /// Ticks answered with the maximum-authority brake.
    pub max_brake: u64,
    /// The vehicle's command period as the filter measures it (smoothed peak), s.
    pub command_period_s: f64,
    /// The sampling and lag margin in force, m (widened when the period is longer than configured).
    pub margin_m: f64,
    /// The current disturbance estimate, m/s².
    pub disturbance_mps2: [f64; 3],
    /// The vehicle's command period as the hybrid wait learned it (0: not periodic), s.
    pub learned_period_s: f64,
    /// The arrival jitter it learned (mean absolute deviation from the period), s.
    pub arrival_jitter_s: f64,
    /// Hybrid spins that caught the command.
    pub spin_hits: u64,
    /// Hybrid spins that ended without it (answered on the event instead).
    pub spin_misses: u64,
    /// Hybrid spins during which the daemon's thread lost its CPU (CPU pressure).
    pub spin_preempted: u64,
    /// Times the hybrid wait fell back to event mode for a while (misses or CPU pressure).
    pub wait_degradations: u64,
    /// Time spent spinning for this vehicle, ns.
    pub spin_ns: u64,
    /// Answers whose speed row was dropped (`command_flags::SPEED_RELAXED`).
    pub speed_relaxed: u64,
    /// Answers whose tension row took the disturbance estimate as measured, or was made soft
    /// (`command_flags::TENSION_RELAXED`).
    pub tension_relaxed: u64,
}
