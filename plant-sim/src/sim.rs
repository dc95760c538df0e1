//! The closed loop: plant, autopilot, and the filter in one of its modes.

use crate::controller::{ControllerGains, actuate, nominal_accel, winch_force};
use crate::plant::PlantState;
use crate::scenario::{Gusts, ReferenceGen, Scenario, WinchController};
use client_sdk::prelude::*;
use hdrhistogram::Histogram;
use leash_filter::SafetyFilter;
use nalgebra::Vector3;
use serde::Serialize;
use std::time::{Duration, Instant};

/// How the loop reaches the filter.
#[allow(missing_debug_implementations)] // SafetyFilter and Client are large; nothing to print.
pub enum FilterLink {
    /// The library, called directly.
    InProcess(Box<SafetyFilter>),
    /// A running `filter-daemon`, one round trip per physics tick.
    Daemon {
        /// The client.
        client: Box<Client>,
        /// Pace the loop at the physics step in wall-clock time.
        realtime: bool,
    },
    /// No filter: the nominal command is flown as is (the input limits still saturate).
    Off,
}

impl FilterLink {
    /// Name in the summary.
    pub fn mode_name(&self) -> &'static str {
        match self {
            Self::InProcess(_) => "in-process",
            Self::Daemon {
                realtime: false, ..
            } => "lockstep",
            Self::Daemon { realtime: true, .. } => "realtime",
            Self::Off => "off",
        }
    }
}

/// Stamps of lockstep and in-process runs: simulated time after this epoch, ns (the daemon runs
/// with `clock = "stamps"` for them).
pub const SIM_EPOCH_NS: u64 = 1_000_000_000_000;

/// One telemetry row.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sample {
    /// Time, s.
    pub t_s: f64,
    /// Position, m.
    pub p: [f64; 3],
    /// Reference position, m.
    pub r: [f64; 3],
    /// Velocity, m/s.
    pub v: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub euler: [f64; 3],
    /// Tether length, m.
    pub tether_length_m: f64,
    /// True tension, N.
    pub tension_n: f64,
    /// The drum's payout speed, m/s (negative: reeling in).
    pub payout_mps: f64,
    /// Nominal u, m/s².
    pub u_nom: [f64; 3],
    /// Filtered u, m/s².
    pub u_safe: [f64; 3],
    /// h = L_max² − ‖p‖², m².
    pub tether_barrier_m2: f64,
    /// Status code.
    pub status: u8,
    /// Reason code.
    pub reason: u8,
    /// Filter latency (solve, or round trip through the daemon), µs.
    pub latency_us: f64,
    /// The filter's disturbance estimate, m/s².
    pub disturbance_mps2: [f64; 3],
    /// The observer's error bound the rows were tightened by, m/s².
    pub observer_error_mps2: f64,
    /// `FilteredCommand::flags`.
    pub flags: u16,
    /// The filter's braking-curve barrier h_b of the state it saw, m²/s (< 0: out of envelope).
    pub tether_curve_m2ps: f64,
}

/// Latency percentiles, µs.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct LatencyUs {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// The outcome of one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Scenario name.
    pub name: String,
    /// Filter mode.
    pub mode: String,
    /// How the client waited for the daemon's answers (`hybrid`, `event`, `spin`; `–` without
    /// a daemon). The demo's daemon runs its default, hybrid, wait.
    pub wait: String,
    /// Tether reach, m.
    pub l_max_m: f64,
    /// Largest ‖p‖, m.
    pub max_radius_m: f64,
    /// Smallest h = L_max² − ‖p‖², m².
    pub min_tether_barrier: f64,
    /// Ticks with ‖p‖ > L_max.
    pub violation_ticks: u64,
    /// Lowest altitude, m.
    pub min_altitude_m: f64,
    /// Ticks with z < 0 (below the ground).
    pub ground_violation_ticks: u64,
    /// L_max less the mean ‖p‖ over the last 10 % of the run, m: the tether left unused at
    /// rest when the target is outside.
    pub unused_tether_m: f64,
    /// Control ticks whose disturbance estimate exceeded the declared bounds.
    pub bound_exceeded_ticks: u64,
    /// Control ticks answered with the maximum-authority brake.
    pub max_brake_ticks: u64,
    /// Control ticks whose tension row took the disturbance estimate as measured, or was made
    /// soft (`TENSION_RELAXED`: robust, the rows had no common solution).
    pub tension_relaxed_ticks: u64,
    /// ‖p − r‖ at the end, m.
    pub final_tracking_error_m: f64,
    /// Largest ‖p − r‖ over the last 20 % of the run, m (settled error).
    pub settled_tracking_error_m: f64,
    /// Control ticks the filter modified.
    pub modified_ticks: u64,
    /// Fallback control ticks.
    pub fallback_ticks: u64,
    /// Physics ticks.
    pub ticks: u64,
    /// Control ticks.
    pub control_ticks: u64,
    /// Largest excess of a filtered command over the thrust or tilt limit, m/s² (≤ 0: within).
    pub max_limit_excess_mps2: f64,
    /// Chatter: RMS of the change of the filtered command between ticks over the last half of
    /// the run, divided by the step, m/s³.
    pub chatter_mps3: f64,
    /// Filter latency.
    pub latency_us: LatencyUs,
    /// Ticks whose filtered command held a non-finite number.
    pub nonfinite_commands: u64,
    /// Ticks whose filter round trip took longer than the physics step (late in real time).
    pub late_ticks: u64,
    /// The tether's working load the plant declares, N.
    pub working_load_n: Option<f64>,
    /// The drum's speed limit the plant declares, m/s.
    pub drum_speed_limit_mps: Option<f64>,
    /// Largest true tether tension, N.
    pub max_tension_n: f64,
    /// Ticks whose true tension exceeded the tether's working load (0 when none is declared).
    pub tension_over_ticks: u64,
    /// Largest payout speed of the drum, either way, m/s.
    pub max_payout_speed_mps: f64,
    /// Ticks whose payout speed exceeded the drum's speed limit by more than its governor's
    /// droop ([`PAYOUT_TOLERANCE`]; 0 when no limit is declared).
    pub payout_over_ticks: u64,
    /// The slack floor asked for, N (`winch.slack-floor-n`).
    pub slack_floor_n: Option<f64>,
    /// When the true tension first reached the floor, s (none: never).
    pub taut_at_s: Option<f64>,
    /// Ticks from then on whose true tension was under the floor.
    pub slack_ticks: u64,
    /// The lowest true tension from then on, N.
    pub min_taut_tension_n: Option<f64>,
}

/// A payout speed counts as over the drum's limit above this fraction of it: the governor
/// holds the drum within 3 % of its limit while its torque suffices.
pub const PAYOUT_TOLERANCE: f64 = 1.05;

/// What the autopilot's estimator reports: the true state `delay` ago, with bounded noise.
#[derive(Debug)]
struct SensorModel {
    history: std::collections::VecDeque<(PlantState, f64)>,
    delay_steps: usize,
    rng: leash_filter::envelope::Rng,
    sensors: crate::scenario::Sensors,
}

impl SensorModel {
    fn new(scenario: &Scenario) -> Self {
        let delay_steps = (scenario.sensors.delay_s / scenario.dt_s).round() as usize;
        Self {
            history: std::collections::VecDeque::with_capacity(delay_steps + 2),
            delay_steps,
            rng: leash_filter::envelope::Rng::new(scenario.sensors.seed ^ 0x5E05),
            sensors: scenario.sensors.clone(),
        }
    }

    /// Records the true state of this physics step.
    fn record(&mut self, s: &PlantState, tension_n: f64) {
        self.history.push_back((*s, tension_n));
        while self.history.len() > self.delay_steps + 1 {
            self.history.pop_front();
        }
    }

    /// The measured state and tension.
    fn measure(&mut self) -> (PlantState, f64) {
        let (mut s, t) = *self.history.front().expect("recorded before measured");
        let sn = &self.sensors;
        s.p += self.rng.in_ball(sn.position_noise_m);
        s.v += self.rng.in_ball(sn.velocity_noise_mps);
        let t = t + self.rng.range(-1.0, 1.0) * sn.tension_noise_n;
        (s, t)
    }
}

/// One control tick as the filter saw and answered it, with the simulator's ground truth: a
/// row of the telemetry CSV, in `filter_daemon::replay`'s tick schema plus [`TRUTH_COLUMNS`].
#[derive(Debug, Clone, Copy)]
pub struct TickSample {
    /// The state given to the filter (sensed: noise, delay and bias included).
    pub state: VehicleState,
    /// The nominal command given to the filter.
    pub nominal: NominalCommand,
    /// The answer.
    pub command: FilteredCommand,
    /// Simulated time, s.
    pub t_s: f64,
    /// True position, m.
    pub p: [f64; 3],
    /// Reference position, m.
    pub r: [f64; 3],
    /// True tension, N.
    pub tension_n: f64,
    /// Filter latency (solve, or round trip through the daemon), µs.
    pub latency_us: f64,
}

/// The simulator's columns after the tick schema's.
pub const TRUTH_COLUMNS: [&str; 9] = [
    "t_s",
    "true_px_m",
    "true_py_m",
    "true_pz_m",
    "ref_x_m",
    "ref_y_m",
    "ref_z_m",
    "true_tension_n",
    "latency_us",
];

/// Control ticks between telemetry rows for about 100 rows per second of simulated time.
pub fn default_tick_every(scenario: &Scenario) -> usize {
    let period = scenario.control_steps() as f64 * scenario.dt_s;
    ((0.01 / period).round() as usize).max(1)
}

/// Runs `scenario` through `link`. Returns the summary and the plot samples (every `decimate`
/// physics steps).
pub fn run(
    scenario: &Scenario,
    link: &mut FilterLink,
    decimate: usize,
) -> anyhow::Result<(RunSummary, Vec<Sample>)> {
    run_recorded(scenario, link, decimate, 0).map(|(summary, samples, _)| (summary, samples))
}

/// [`run`], also keeping every `tick_every`-th control tick (0: none) as a [`TickSample`];
/// with 1, the ticks replay through `filter-daemon replay` to the same answers.
pub fn run_recorded(
    scenario: &Scenario,
    link: &mut FilterLink,
    decimate: usize,
    tick_every: usize,
) -> anyhow::Result<(RunSummary, Vec<Sample>, Vec<TickSample>)> {
    let dt = scenario.dt_s;
    let plant = scenario.true_plant();
    let gains = ControllerGains::default();
    let control_steps = scenario.control_steps();
    let period_s = dt * control_steps as f64;
    let mut sensors = SensorModel::new(scenario);
    // The filter the autopilot brakes with when the daemon is gone, and whose cones judge
    // the commands flown.
    let limit_check = SafetyFilter::new(scenario.filter_config())?;
    let cones = (!matches!(link, FilterLink::Off)).then(|| *limit_check.cones());
    let mut reference = ReferenceGen::new(&scenario.reference);
    let gusts = Gusts::new(&scenario.disturbance);
    let mut s = initial_state(scenario, &gains);
    let l_max = scenario.l_max();
    let steps = (scenario.duration_s / dt).round() as u64;
    let mut tally = Tally::new(scenario, link, steps)?;
    let mut samples = Vec::with_capacity((steps as usize / decimate.max(1)) + 1);
    let mut ticks = Vec::new();
    let wall_start = Instant::now();
    let mut held: Option<(FilteredCommand, Vector3<f64>, u64)> = None;
    let mut winch = WinchController::new(&scenario.winch);
    let realtime = matches!(link, FilterLink::Daemon { realtime: true, .. });
    for k in 0..steps {
        let t = k as f64 * dt;
        let refs = reference.at(t);
        sensors.record(&s, plant.tension_n(&s));
        if k % control_steps == 0 || held.is_none() {
            // Real-time mode: one control tick per control period of wall-clock time.
            if realtime {
                let due = wall_start + Duration::from_secs_f64(t);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
            }
            let control_k = k / control_steps;
            let stamp_ns = if realtime {
                monotonic_ns()
            } else {
                SIM_EPOCH_NS + (t * 1e9).round() as u64
            };
            let (state, nominal, u_nom) = autopilot_tick(
                scenario,
                &gains,
                &mut sensors,
                &mut winch,
                &refs,
                control_k,
                stamp_ns,
            );
            let (cmd, latency_ns) = ask(link, &limit_check, &state, &nominal)?;
            tally.command(&cmd, latency_ns, period_s, cones.as_ref(), k >= steps / 2);
            if tick_every > 0 && control_k.is_multiple_of(tick_every as u64) {
                ticks.push(TickSample {
                    state,
                    nominal,
                    command: cmd,
                    t_s: t,
                    p: s.p.into(),
                    r: refs.0.into(),
                    tension_n: plant.tension_n(&s),
                    latency_us: latency_ns as f64 / 1000.0,
                });
            }
            held = Some((cmd, u_nom, latency_ns));
        }
        let (cmd, u_nom, latency_ns) = held.expect("a command is held from the first tick");
        let model = &scenario.vehicle;
        let u_safe = Vector3::from(cmd.accel_mps2);
        let input = actuate(
            &gains,
            model,
            &s,
            &u_safe,
            cmd.yaw_rad,
            cmd.winch_torque_nm / model.winch_radius_m,
        );
        s = plant.step(&s, &input, &gusts.at(t), dt);
        let h = tally.state(&s, plant.tension_n(&s), &refs.0, l_max, k, steps);
        if decimate > 0 && k % decimate as u64 == 0 {
            samples.push(Sample {
                t_s: t + dt,
                p: s.p.into(),
                r: refs.0.into(),
                v: s.v.into(),
                euler: s.euler.into(),
                tether_length_m: s.tether_length_m,
                tension_n: plant.tension_n(&s),
                payout_mps: s.tether_rate_mps,
                u_nom: u_nom.into(),
                u_safe: u_safe.into(),
                tether_barrier_m2: h,
                status: cmd.status,
                reason: cmd.reason,
                latency_us: latency_ns as f64 / 1000.0,
                disturbance_mps2: cmd.disturbance_mps2,
                observer_error_mps2: cmd.observer_error_mps2,
                flags: cmd.flags,
                tether_curve_m2ps: cmd.tether_curve_m2ps,
            });
        }
        if !s.p.iter().all(|x| x.is_finite()) {
            anyhow::bail!("{}: the plant diverged at t = {t:.3} s", scenario.name);
        }
    }
    Ok((tally.finish(l_max, cones.is_none()), samples, ticks))
}

/// The plant at the scenario's start, its tether paid out to the winch's slack (or the
/// scenario's).
fn initial_state(scenario: &Scenario, gains: &ControllerGains) -> PlantState {
    let init = &scenario.initial;
    let p0 = Vector3::from(init.position_m);
    PlantState {
        p: p0,
        v: Vector3::from(init.velocity_mps),
        euler: Vector3::new(0.0, 0.0, init.yaw_rad),
        tether_length_m: p0.norm()
            + scenario
                .winch
                .initial_slack_m
                .unwrap_or(gains.winch_slack_m),
        ..PlantState::default()
    }
}

/// One tick of the autopilot: what its sensors measure (with the tension sensor's bias), and
/// its nominal command toward the reference. Returns the state and the command it sends, and
/// its nominal acceleration.
fn autopilot_tick(
    scenario: &Scenario,
    gains: &ControllerGains,
    sensors: &mut SensorModel,
    winch: &mut WinchController,
    refs: &(Vector3<f64>, Vector3<f64>, Vector3<f64>),
    control_k: u64,
    stamp_ns: u64,
) -> (VehicleState, NominalCommand, Vector3<f64>) {
    let model = &scenario.vehicle;
    let (meas, tension) = sensors.measure();
    let measured_tension = (tension + scenario.disturbance.tension_bias_n).max(0.0);
    let u_nom = nominal_accel(gains, model, &meas, measured_tension, refs);
    let law = winch.law(
        control_k as f64 * scenario.dt_s * scenario.control_steps() as f64,
        meas.tether_length_m,
    );
    let w_nom = winch_force(gains, model, &meas, measured_tension, law);
    let state = VehicleState {
        seq: control_k + 1,
        stamp_ns,
        position_m: meas.p.into(),
        velocity_mps: meas.v.into(),
        attitude_rad: meas.euler.into(),
        body_rates_radps: meas.euler_rate.into(),
        tether_length_m: meas.tether_length_m,
        tether_tension_n: measured_tension,
        // The drum's encoder: its payout speed, as a winch station reports it.
        flags: state_flags::TETHER_RATE_VALID,
        tether_rate_mps: meas.tether_rate_mps,
        ..VehicleState::default()
    };
    let nominal = NominalCommand {
        seq: control_k + 1,
        stamp_ns,
        accel_mps2: u_nom.into(),
        yaw_rad: scenario.initial.yaw_rad,
        winch_torque_nm: w_nom * model.winch_radius_m,
        ..NominalCommand::default()
    };
    (state, nominal, u_nom)
}

/// The filter's answer to one tick through `link`, and how long it took, ns (in process: the
/// solve alone).
fn ask(
    link: &mut FilterLink,
    limit_check: &SafetyFilter,
    state: &VehicleState,
    nominal: &NominalCommand,
) -> anyhow::Result<(FilteredCommand, u64)> {
    let started = Instant::now();
    let cmd = match link {
        FilterLink::InProcess(f) => f.filter(state, nominal),
        FilterLink::Daemon { client, .. } => {
            let deadline = client.deadline();
            match client.filter(state, nominal, deadline) {
                Ok(c) => c,
                // The autopilot fails safe on its own: brake with the guaranteed authority.
                Err(ClientError::DaemonUnavailable { .. }) => {
                    limit_check.fallback(state, nominal, FallbackReason::Watchdog)
                }
                Err(e) => return Err(e.into()),
            }
        }
        FilterLink::Off => FilteredCommand {
            status: CommandStatus::Passthrough as u8,
            reason: FallbackReason::None as u8,
            accel_mps2: nominal.accel_mps2,
            yaw_rad: nominal.yaw_rad,
            winch_torque_nm: nominal.winch_torque_nm,
            ..FilteredCommand::default()
        },
    };
    let latency_ns = match link {
        FilterLink::InProcess(_) => cmd.solve_ns,
        _ => started.elapsed().as_nanos() as u64,
    };
    Ok((cmd, latency_ns))
}

/// What a run measures as it flies, folded into its summary at the end.
struct Tally {
    summary: RunSummary,
    /// The physics step, s.
    dt_s: f64,
    hist: Histogram<u64>,
    chatter: (f64, u64),
    last_u: Option<Vector3<f64>>,
    rest: (f64, u64),
}

impl Tally {
    fn new(scenario: &Scenario, link: &FilterLink, steps: u64) -> anyhow::Result<Self> {
        let summary = RunSummary {
            name: scenario.name.clone(),
            mode: link.mode_name().to_owned(),
            wait: match link {
                FilterLink::Daemon { client, .. } => match client.wait_mode() {
                    WaitMode::Event => "event",
                    WaitMode::Hybrid(_) => "hybrid",
                    WaitMode::Spin => "spin",
                },
                _ => "–",
            }
            .to_owned(),
            l_max_m: scenario.l_max(),
            max_radius_m: 0.0,
            min_tether_barrier: f64::INFINITY,
            violation_ticks: 0,
            min_altitude_m: f64::INFINITY,
            ground_violation_ticks: 0,
            unused_tether_m: 0.0,
            bound_exceeded_ticks: 0,
            max_brake_ticks: 0,
            tension_relaxed_ticks: 0,
            control_ticks: 0,
            final_tracking_error_m: 0.0,
            settled_tracking_error_m: 0.0,
            modified_ticks: 0,
            fallback_ticks: 0,
            ticks: steps,
            max_limit_excess_mps2: f64::NEG_INFINITY,
            chatter_mps3: 0.0,
            latency_us: LatencyUs::default(),
            nonfinite_commands: 0,
            late_ticks: 0,
            working_load_n: scenario.vehicle.tether_working_load_n,
            drum_speed_limit_mps: scenario.vehicle.drum_speed_limit_mps,
            max_tension_n: 0.0,
            tension_over_ticks: 0,
            max_payout_speed_mps: 0.0,
            payout_over_ticks: 0,
            slack_floor_n: scenario.winch.slack_floor_n,
            taut_at_s: None,
            slack_ticks: 0,
            min_taut_tension_n: None,
        };
        Ok(Self {
            summary,
            dt_s: scenario.dt_s,
            hist: Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?,
            chatter: (0.0, 0),
            last_u: None,
            rest: (0.0, 0),
        })
    }

    /// One answer of the filter, `latency_ns` after it was asked, in a control period of
    /// `period_s`; judged against the input `cones` (none with the filter off); its change
    /// from the last counted as chatter when `settled`.
    fn command(
        &mut self,
        cmd: &FilteredCommand,
        latency_ns: u64,
        period_s: f64,
        cones: Option<&leash_filter::qp::InputCones>,
        settled: bool,
    ) {
        let summary = &mut self.summary;
        self.hist.saturating_record(latency_ns.max(1));
        summary.late_ticks += u64::from(latency_ns as f64 > period_s * 1e9);
        summary.control_ticks += 1;
        let finite = cmd
            .accel_mps2
            .iter()
            .chain([&cmd.yaw_rad, &cmd.winch_torque_nm])
            .all(|x| x.is_finite());
        summary.nonfinite_commands += u64::from(!finite);
        match cmd.status() {
            Some(CommandStatus::Modified) => summary.modified_ticks += 1,
            Some(CommandStatus::Passthrough) => {}
            _ => summary.fallback_ticks += 1,
        }
        summary.bound_exceeded_ticks += u64::from(cmd.bound_exceeded());
        summary.max_brake_ticks += u64::from(cmd.flags & client_sdk::command_flags::MAX_BRAKE != 0);
        summary.tension_relaxed_ticks +=
            u64::from(cmd.flags & client_sdk::command_flags::TENSION_RELAXED != 0);
        let u_safe = Vector3::from(cmd.accel_mps2);
        if let Some(cones) = cones {
            let excess = cones
                .thrust_residual(&u_safe)
                .max(cones.tilt_residual(&u_safe));
            summary.max_limit_excess_mps2 = summary.max_limit_excess_mps2.max(excess);
        }
        if let Some(prev) = self.last_u.filter(|_| settled) {
            self.chatter.0 += ((u_safe - prev) / period_s).norm_squared();
            self.chatter.1 += 1;
        }
        self.last_u = Some(u_safe);
    }

    /// The plant's state after step `k` of `steps`, its true tension `tension_n`, against
    /// the reference position `r`: returns the tether barrier `L_max² − ‖p‖²`.
    fn state(
        &mut self,
        s: &PlantState,
        tension_n: f64,
        r: &Vector3<f64>,
        l_max: f64,
        k: u64,
        steps: u64,
    ) -> f64 {
        let summary = &mut self.summary;
        if let Some(floor) = summary.slack_floor_n {
            if summary.taut_at_s.is_none() && tension_n >= floor {
                summary.taut_at_s = Some(k as f64 * self.dt_s);
            }
            if summary.taut_at_s.is_some() {
                summary.slack_ticks += u64::from(tension_n < floor);
                let low = summary.min_taut_tension_n.get_or_insert(tension_n);
                *low = low.min(tension_n);
            }
        }
        summary.max_tension_n = summary.max_tension_n.max(tension_n);
        summary.tension_over_ticks +=
            u64::from(summary.working_load_n.is_some_and(|w| tension_n > w));
        let payout = s.tether_rate_mps.abs();
        summary.max_payout_speed_mps = summary.max_payout_speed_mps.max(payout);
        summary.payout_over_ticks += u64::from(
            summary
                .drum_speed_limit_mps
                .is_some_and(|v| payout > v * PAYOUT_TOLERANCE),
        );
        let radius = s.p.norm();
        let h = l_max * l_max - radius * radius;
        summary.max_radius_m = summary.max_radius_m.max(radius);
        summary.min_tether_barrier = summary.min_tether_barrier.min(h);
        summary.violation_ticks += u64::from(radius > l_max);
        summary.min_altitude_m = summary.min_altitude_m.min(s.p.z);
        summary.ground_violation_ticks += u64::from(s.p.z < 0.0);
        if k >= steps * 9 / 10 {
            self.rest.0 += radius;
            self.rest.1 += 1;
        }
        let err = (s.p - r).norm();
        summary.final_tracking_error_m = err;
        if k >= steps * 4 / 5 {
            summary.settled_tracking_error_m = summary.settled_tracking_error_m.max(err);
        }
        h
    }

    /// The summary: where the vehicle rested, the chatter, the latency percentiles.
    fn finish(self, l_max: f64, filter_off: bool) -> RunSummary {
        let mut summary = self.summary;
        summary.unused_tether_m = l_max - self.rest.0 / self.rest.1.max(1) as f64;
        summary.chatter_mps3 = if self.chatter.1 > 0 {
            (self.chatter.0 / self.chatter.1 as f64).sqrt()
        } else {
            0.0
        };
        if filter_off {
            summary.max_limit_excess_mps2 = 0.0;
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        summary.latency_us = LatencyUs {
            p50: us(self.hist.value_at_quantile(0.5)),
            p99: us(self.hist.value_at_quantile(0.99)),
            max: us(self.hist.max()),
        };
        summary
    }
}
