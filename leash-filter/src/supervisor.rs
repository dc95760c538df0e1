//! The filter's decisions for one vehicle, tick by tick: which state is fresh enough to fly
//! against, when the observer's memory is stale, which fallback answers a tick that cannot be
//! filtered, and what was applied. A service around it (the daemon, an autopilot module)
//! classifies samples at its transport, calls [`Supervisor::offer_state`] or
//! [`Supervisor::refuse_state`] for each state, and [`Supervisor::tick`] once per command or
//! silence; it does I/O, scheduling and counting, and nothing here needs it to.
//!
//! ```
//! use leash_filter::prelude::*;
//! use leash_filter::supervisor::{Arrival, StateAge, Supervisor};
//!
//! let filter = SafetyFilter::new(FilterConfig::default()).unwrap();
//! let mut sup = Supervisor::new(filter, StateAge::default());
//! let state = VehicleState { stamp_ns: 1_000_000_000, ..Default::default() };
//! sup.offer_state(state, false);
//! let nominal = NominalCommand::default();
//! // Fresh: filtered.
//! let cmd = sup.tick(Arrival::Command { nominal: &nominal, refused: None }, 1_005_000_000);
//! assert!(!cmd.is_fallback());
//! // A second later the state is stale: a flagged fallback that names why.
//! let cmd = sup.tick(Arrival::Command { nominal: &nominal, refused: None }, 2_005_000_000);
//! assert_eq!(cmd.reason(), Some(FallbackReason::StaleState));
//! // No command by the deadline: the watchdog's brake.
//! let cmd = sup.tick(Arrival::Silence, 2_010_000_000);
//! assert_eq!(cmd.reason(), Some(FallbackReason::Watchdog));
//! ```

use crate::SafetyFilter;
use crate::dual::solve_dual;
use crate::exact::solve_exact;
use leash_contract::{FallbackReason, FilteredCommand, NominalCommand, VehicleState};

/// How old, or how far ahead of the clock, a state may be when a command comes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateAge {
    /// The configured limit, ns. The supervisor lets a state be one and a half of the state
    /// stream's measured period old when that is longer (a state may be a whole period old
    /// when the command computed after it comes), but never older than the observer's gap
    /// limit. The filter measures the age it then flies with and widens its margin for it.
    pub max_age_ns: f64,
    /// How far a state's stamp may be ahead of the clock, ns.
    pub max_future_skew_ns: f64,
}

impl Default for StateAge {
    /// 20 ms of age, 5 ms of skew: the daemon's defaults.
    fn default() -> Self {
        Self {
            max_age_ns: 20e6,
            max_future_skew_ns: 5e6,
        }
    }
}

/// What arrived for one tick.
#[derive(Debug, Clone, Copy)]
pub enum Arrival<'a> {
    /// A nominal command, and why the transport refused it or the newest state, if it did
    /// (a wrong contract version, out of order).
    Command {
        /// The autopilot's command.
        nominal: &'a NominalCommand,
        /// Why this command must not be filtered, if the transport refused it.
        refused: Option<FallbackReason>,
    },
    /// Nothing by the deadline: the watchdog's tick.
    Silence,
}

/// One vehicle's filter and the decisions around it. No allocation per call.
#[derive(Debug)]
pub struct Supervisor {
    filter: SafetyFilter,
    age: StateAge,
    last_state: Option<VehicleState>,
    /// Why the newest state sample was refused, until an acceptable one arrives.
    state_refused: Option<FallbackReason>,
    /// The state stream's period from successive stamps, as a peak that rises at once and
    /// decays by 1 % per state, ns (0 until two states came).
    state_period_peak_ns: f64,
    /// The last command answered, for [`Supervisor::warm`].
    last_nominal: Option<NominalCommand>,
}

impl Supervisor {
    /// Wraps a filter.
    pub fn new(filter: SafetyFilter, age: StateAge) -> Self {
        Self {
            filter,
            age,
            last_state: None,
            state_refused: None,
            state_period_peak_ns: 0.0,
            last_nominal: None,
        }
    }

    /// An accepted state sample. `restarted`: it comes from a new publisher, so what the
    /// observer learned and the stream's period are stale.
    pub fn offer_state(&mut self, state: VehicleState, restarted: bool) {
        self.state_refused = None;
        if restarted {
            self.filter.reset_observer();
            self.state_period_peak_ns = 0.0;
        } else if let Some(last) = self.last_state
            // The time since the old publisher's last state is no period of the new stream.
            && state.stamp_ns > last.stamp_ns
        {
            let dt = (state.stamp_ns - last.stamp_ns) as f64;
            // Gaps the observer treats as a restart are not a period.
            if dt <= self.filter.config().robust.observer_max_gap_s * 1e9 {
                self.state_period_peak_ns = dt.max(self.state_period_peak_ns * 0.99 + dt * 0.01);
            }
        }
        self.last_state = Some(state);
    }

    /// The newest state sample was refused at the transport: the next command is answered
    /// with a fallback naming why, not against an older state, until an acceptable one comes.
    pub fn refuse_state(&mut self, reason: FallbackReason) {
        self.state_refused = Some(reason);
    }

    /// The command for this tick, with its status and reason: filtered against a fresh
    /// state, else the fallback that fits what is known. Whatever is returned is recorded as
    /// applied at `now_ns`.
    pub fn tick(&mut self, arrival: Arrival<'_>, now_ns: u64) -> FilteredCommand {
        let fresh = self.fresh_state(now_ns);
        let last = self.last_state;
        // The watchdog's tick answers a zero command; the last real one is kept for `warm`.
        let silent = NominalCommand {
            seq: 0,
            stamp_ns: 0,
            ..NominalCommand::default()
        };
        let (nominal, refused) = match arrival {
            Arrival::Command { nominal, refused } => {
                self.last_nominal = Some(*nominal);
                (nominal, refused.or(self.state_refused))
            }
            Arrival::Silence => (&silent, Some(FallbackReason::Watchdog)),
        };
        // Without a usable state the fallback brakes against the last state's velocity
        // carried forward: a hold (u = −f − d̂) would keep the vehicle moving at it.
        let cmd = match (refused, fresh) {
            (None, Some(s)) => return self.filter.filter(&s, nominal),
            (Some(reason), Some(s)) => self.filter.fallback(&s, nominal, reason),
            (reason, None) => self.filter.fallback_stale(
                last.as_ref(),
                nominal,
                reason.unwrap_or(FallbackReason::StaleState),
                now_ns,
            ),
        };
        self.filter.note_applied(&cmd, now_ns);
        cmd
    }

    /// Builds the last tick's rows and solves them on the exact and dual paths, reading the
    /// filter's data and changing nothing (no observer update, no allocation), so that the code
    /// and data of a tick are in cache when the expected command comes. A scheduler calls it as
    /// its wait for the next command ends: after 10 ms asleep the daemon's tick took 22 µs at
    /// the median against 6 µs at 1 kHz, cold caches on a shared host.
    pub fn warm(&self) {
        if let (Some(s), Some(n)) = (self.last_state, self.last_nominal) {
            let p = self.filter.problem(&s, &n);
            let (w, c) = (self.filter.weights(), self.filter.cones());
            std::hint::black_box(solve_exact(&p, &w, c));
            std::hint::black_box(solve_dual(&p, &w, c));
        }
    }

    /// The oldest a state may be when a command comes, ns (see [`StateAge::max_age_ns`]).
    pub fn max_state_age_ns(&self) -> f64 {
        let gap = self.filter.config().robust.observer_max_gap_s * 1e9;
        self.age
            .max_age_ns
            .max((1.5 * self.state_period_peak_ns).min(gap))
    }

    /// The freshest state if it is inside the age window at `now_ns`.
    pub fn fresh_state(&self, now_ns: u64) -> Option<VehicleState> {
        let s = self.last_state?;
        let age_ns = now_ns as i128 - s.stamp_ns as i128;
        let max_age = self.max_state_age_ns() as i128;
        let max_skew = self.age.max_future_skew_ns as i128;
        (age_ns <= max_age && -age_ns <= max_skew).then_some(s)
    }

    /// The newest accepted state, fresh or not.
    pub fn last_state(&self) -> Option<&VehicleState> {
        self.last_state.as_ref()
    }

    /// The filter.
    pub fn filter(&self) -> &SafetyFilter {
        &self.filter
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FilterConfig;
    use leash_contract::CommandStatus;

    const MS: u64 = 1_000_000;
    const T0: u64 = 10_000 * MS;

    fn supervisor() -> Supervisor {
        Supervisor::new(
            SafetyFilter::new(FilterConfig::default()).unwrap(),
            StateAge::default(),
        )
    }

    fn state_at(stamp_ns: u64, seq: u64) -> VehicleState {
        VehicleState {
            stamp_ns,
            seq,
            position_m: [2.0, 0.0, 3.0],
            ..VehicleState::default()
        }
    }

    fn command(
        sup: &mut Supervisor,
        now_ns: u64,
        refused: Option<FallbackReason>,
    ) -> FilteredCommand {
        let nominal = NominalCommand {
            accel_mps2: [0.5, 0.0, 0.0],
            ..NominalCommand::default()
        };
        sup.tick(
            Arrival::Command {
                nominal: &nominal,
                refused,
            },
            now_ns,
        )
    }

    #[test]
    fn a_fresh_state_is_filtered_and_a_stale_or_future_one_is_not() {
        let mut sup = supervisor();
        // No state at all yet.
        assert_eq!(
            command(&mut sup, T0, None).reason(),
            Some(FallbackReason::StaleState)
        );
        sup.offer_state(state_at(T0, 1), false);
        let cmd = command(&mut sup, T0 + 5 * MS, None);
        assert_eq!(cmd.status(), Some(CommandStatus::Passthrough));
        // Past the 20 ms age.
        let cmd = command(&mut sup, T0 + 25 * MS, None);
        assert_eq!(cmd.reason(), Some(FallbackReason::StaleState));
        // A stamp more than 5 ms ahead of the clock is not flown either.
        let mut sup = supervisor();
        sup.offer_state(state_at(T0 + 6 * MS, 1), false);
        assert_eq!(
            command(&mut sup, T0, None).reason(),
            Some(FallbackReason::StaleState)
        );
        assert!(!command(&mut sup, T0 + 2 * MS, None).is_fallback());
    }

    #[test]
    fn a_refused_state_answers_the_next_command_with_its_reason_until_a_good_one_comes() {
        let mut sup = supervisor();
        sup.offer_state(state_at(T0, 1), false);
        sup.refuse_state(FallbackReason::OutOfOrder);
        let cmd = command(&mut sup, T0 + MS, None);
        assert_eq!(cmd.reason(), Some(FallbackReason::OutOfOrder));
        assert!(cmd.accel_mps2.iter().all(|a| a.is_finite()));
        sup.offer_state(state_at(T0 + 2 * MS, 2), false);
        assert!(!command(&mut sup, T0 + 3 * MS, None).is_fallback());
        // A command the transport refused is a fallback naming the command's reason.
        let cmd = command(
            &mut sup,
            T0 + 4 * MS,
            Some(FallbackReason::ContractMismatch),
        );
        assert_eq!(cmd.reason(), Some(FallbackReason::ContractMismatch));
    }

    #[test]
    fn silence_is_the_watchdogs_brake_with_or_without_a_fresh_state() {
        let mut sup = supervisor();
        assert_eq!(
            sup.tick(Arrival::Silence, T0).reason(),
            Some(FallbackReason::Watchdog)
        );
        sup.offer_state(state_at(T0, 1), false);
        let cmd = sup.tick(Arrival::Silence, T0 + MS);
        assert_eq!(cmd.reason(), Some(FallbackReason::Watchdog));
        assert!(cmd.is_fallback());
    }

    #[test]
    fn the_age_window_follows_a_slower_state_stream_up_to_the_observers_gap() {
        let mut sup = supervisor();
        assert_eq!(sup.max_state_age_ns(), 20e6);
        for i in 0..10 {
            sup.offer_state(state_at(T0 + i * 50 * MS, i + 1), false);
        }
        assert!(
            (sup.max_state_age_ns() - 75e6).abs() < 1.0,
            "{}",
            sup.max_state_age_ns()
        );
        // A state 60 ms old at 20 Hz is flown; at the configured 20 ms it would not be.
        let last = T0 + 9 * 50 * MS;
        assert!(!command(&mut sup, last + 60 * MS, None).is_fallback());
        // A gap past the observer's limit is a restart, not a period.
        let gap = (sup.filter().config().robust.observer_max_gap_s * 1e9) as u64;
        sup.offer_state(state_at(last + 2 * gap, 11), false);
        assert!((sup.max_state_age_ns() - 75e6).abs() < 1.0);
        // A new publisher forgets the period.
        sup.offer_state(state_at(last + 2 * gap + 50 * MS, 1), true);
        assert_eq!(sup.max_state_age_ns(), 20e6);
    }

    #[test]
    fn a_restarted_state_stream_resets_the_observer() {
        let mut sup = supervisor();
        // Accelerating at 2 m/s² while zero is commanded: a disturbance the observer learns.
        for i in 0..100u64 {
            let mut s = state_at(T0 + i * 10 * MS, i + 1);
            s.velocity_mps = [0.02 * i as f64, 0.0, 0.0];
            sup.offer_state(s, false);
            let nominal = NominalCommand::default();
            sup.tick(
                Arrival::Command {
                    nominal: &nominal,
                    refused: None,
                },
                s.stamp_ns,
            );
        }
        let resets = sup.filter().observer().resets();
        assert!(sup.filter().observer().estimate().norm() > 0.5);
        sup.offer_state(state_at(T0 + 1_010 * MS, 1), true);
        assert_eq!(sup.filter().observer().resets(), resets + 1);
        assert_eq!(sup.filter().observer().estimate().norm(), 0.0);
    }
}
