//! The hybrid wait: learn each vehicle's command period and arrival jitter, and spin for its
//! command only in a short window around the moment it is expected, inside a CPU budget per
//! tick; sleep on the event otherwise. Pure bookkeeping here (no I/O, no allocation); the
//! service loop in `runner.rs` asks [`Hybrid::window`] when to spin and reports each spin
//! through [`Hybrid::spun`].

use super::config::{WaitMode, WaitParams};
use leash_contract::WaitInForce;
use leash_transport::spin::SpinVerdicts;

/// Smoothing of the period and jitter estimates: each new interval moves them by 1/8.
const GAIN: f64 = 1.0 / 8.0;
/// Intervals needed before the period is trusted.
const MIN_SAMPLES: u32 = 8;
/// Intervals outside this range are not a control loop's tick (a pause, a burst): relearn.
const MIN_INTERVAL_NS: f64 = 20_000.0;
const MAX_INTERVAL_NS: f64 = 200_000_000.0;
/// A spin that lost its CPU to another thread for longer than this was under CPU pressure.
pub const PREEMPTION_GAP_NS: u64 = 50_000;
/// A command read this long after it was published found the daemon off its CPU: asleep on
/// the event past its wake-up, or runnable but not running. Twenty times an idle machine's
/// wake-up latency here (DESIGN.md), so that only real pressure counts.
pub const LATE_RECEIPT_NS: u64 = 1_000_000;

/// A learned command cadence: period and jitter from the arrival times.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Cadence {
    last_ns: u64,
    period_ns: f64,
    jitter_ns: f64,
    samples: u32,
}

impl Cadence {
    /// Records a command that arrived (was published) at `at_ns`.
    pub fn observe(&mut self, at_ns: u64) {
        if self.last_ns != 0 && at_ns > self.last_ns {
            let d = (at_ns - self.last_ns) as f64;
            if !(MIN_INTERVAL_NS..=MAX_INTERVAL_NS).contains(&d) {
                self.samples = 0;
            } else if self.samples == 0 {
                self.period_ns = d;
                self.jitter_ns = 0.0;
                self.samples = 1;
            } else {
                let dev = (d - self.period_ns).abs();
                self.period_ns += GAIN * (d - self.period_ns);
                self.jitter_ns += GAIN * (dev - self.jitter_ns);
                self.samples = self.samples.saturating_add(1);
            }
        }
        self.last_ns = at_ns;
    }

    /// The period, once it is trusted (enough samples, jitter under a quarter of it), ns.
    pub fn period_ns(&self) -> Option<f64> {
        (self.samples >= MIN_SAMPLES && self.jitter_ns < 0.25 * self.period_ns)
            .then_some(self.period_ns)
    }

    /// The learned jitter, ns.
    pub fn jitter_ns(&self) -> f64 {
        self.jitter_ns
    }

    /// When the next command is expected, ns.
    pub fn expected_ns(&self) -> Option<u64> {
        self.period_ns()
            .map(|p| self.last_ns.saturating_add(p as u64))
    }
}

/// What became of one spin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpinOutcome {
    /// The command arrived while spinning.
    Hit,
    /// The window ended without it.
    Miss,
}

/// Counters of the hybrid wait, for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WaitCounters {
    /// See [`leash_contract::Diagnostics::spin_hits`].
    pub hits: u64,
    /// See [`leash_contract::Diagnostics::spin_misses`].
    pub misses: u64,
    /// See [`leash_contract::Diagnostics::spin_preempted`].
    pub preempted: u64,
    /// See [`leash_contract::Diagnostics::wait_degradations`].
    pub degradations: u64,
    /// See [`leash_contract::Diagnostics::spin_ns`].
    pub spin_ns: u64,
}

/// One vehicle's hybrid wait.
#[derive(Debug, Clone)]
pub struct Hybrid {
    params: WaitParams,
    cadence: Cadence,
    /// The expected time whose window was spun already.
    spun_for_ns: u64,
    /// The last spins' verdicts: when they degrade the vehicle to event mode, and for how long
    /// (`leash_transport::spin`, shared with the client's own hybrid wait).
    verdicts: SpinVerdicts,
    /// The last receipts' verdicts, judged like spins: a late one counts as a spin that lost
    /// its CPU. A starved daemon wakes on the event after its windows have passed, so it
    /// rarely spins at all, and only its receipts show the pressure.
    receipts: SpinVerdicts,
    degraded_until_ns: u64,
    /// The counters.
    pub counters: WaitCounters,
}

/// A spin window: spin from `start_ns` until the command or `end_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Start spinning here.
    pub start_ns: u64,
    /// Give up here.
    pub end_ns: u64,
    /// The expected arrival the window is for.
    pub expected_ns: u64,
}

impl Hybrid {
    /// A hybrid wait with these parameters (an event-mode vehicle never gets a window).
    pub fn new(params: WaitParams) -> Self {
        Self {
            params,
            cadence: Cadence::default(),
            spun_for_ns: 0,
            verdicts: SpinVerdicts::default(),
            receipts: SpinVerdicts::default(),
            degraded_until_ns: 0,
            counters: WaitCounters::default(),
        }
    }

    /// The parameters in force.
    pub fn params(&self) -> &WaitParams {
        &self.params
    }

    /// The cadence learned so far.
    pub fn cadence(&self) -> &Cadence {
        &self.cadence
    }

    /// Records a command published at `at_ns`.
    pub fn observe(&mut self, at_ns: u64) {
        self.cadence.observe(at_ns);
    }

    /// The window to spin in for the next expected command, if the vehicle is hybrid, its
    /// cadence is known, it is not degraded at `now_ns`, and that window was not spun yet. Its
    /// half-width is the larger of `spin-lead-us` and four jitters, capped so that the whole
    /// window stays within `spin-budget` of the period.
    pub fn window(&self, now_ns: u64) -> Option<Window> {
        if self.params.mode != WaitMode::Hybrid || now_ns < self.degraded_until_ns {
            return None;
        }
        let period = self.cadence.period_ns()?;
        let expected_ns = self.cadence.expected_ns()?;
        if expected_ns == self.spun_for_ns {
            return None;
        }
        let cap = 0.5 * self.params.spin_budget * period;
        let half = (self.params.spin_lead_us * 1e3)
            .max(4.0 * self.cadence.jitter_ns())
            .min(cap) as u64;
        Some(Window {
            start_ns: expected_ns.saturating_sub(half),
            end_ns: expected_ns.saturating_add(half),
            expected_ns,
        })
    }

    /// Reports a spin for `window` that lasted `spun_ns`; degrades to event mode when too many
    /// of the recent spins missed or lost the CPU.
    pub fn spun(
        &mut self,
        window: &Window,
        outcome: SpinOutcome,
        preempted: bool,
        spun_ns: u64,
        now_ns: u64,
    ) {
        self.spun_for_ns = window.expected_ns;
        self.counters.spin_ns += spun_ns;
        let miss = outcome == SpinOutcome::Miss;
        match outcome {
            SpinOutcome::Hit => self.counters.hits += 1,
            SpinOutcome::Miss => self.counters.misses += 1,
        }
        self.counters.preempted += u64::from(preempted);
        if let Some(hold_ns) = self.verdicts.record(miss, preempted) {
            self.degraded_until_ns = now_ns + hold_ns;
            self.counters.degradations += 1;
        }
    }

    /// Reports a command read `late_ns` after its publication, at `now_ns` (not called when
    /// its stamp is on another clock). While the vehicle spins, too many late receipts among
    /// the recent ones degrade it to event mode, as preempted spins do: spinning on a CPU the
    /// daemon does not get only takes it from the threads that do.
    pub fn received(&mut self, late_ns: u64, now_ns: u64) {
        if self.in_force(now_ns) != WaitInForce::Hybrid {
            return;
        }
        if let Some(hold_ns) = self.receipts.record(false, late_ns > LATE_RECEIPT_NS) {
            self.degraded_until_ns = now_ns + hold_ns;
            self.counters.degradations += 1;
        }
    }

    /// How this vehicle is waited for at `now_ns`.
    pub fn in_force(&self, now_ns: u64) -> WaitInForce {
        match self.params.mode {
            WaitMode::Event => WaitInForce::Event,
            WaitMode::Hybrid if now_ns < self.degraded_until_ns => WaitInForce::HybridDegraded,
            WaitMode::Hybrid if self.cadence.period_ns().is_none() => WaitInForce::HybridLearning,
            WaitMode::Hybrid => WaitInForce::Hybrid,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HISTORY: u32 = SpinVerdicts::HISTORY;
    const DEGRADED_NS: u64 = SpinVerdicts::HOLD_OFF_NS;
    const MAX_BACKOFF_SHIFT: u32 = SpinVerdicts::MAX_BACKOFF_SHIFT;

    fn hybrid() -> Hybrid {
        Hybrid::new(WaitParams::default())
    }

    fn feed(h: &mut Hybrid, start: u64, period: u64, jitter: &[i64], n: usize) -> u64 {
        let mut t = start;
        for i in 0..n {
            t += period;
            h.observe((t as i64 + jitter[i % jitter.len()]) as u64);
        }
        t
    }

    #[test]
    fn a_steady_1_khz_loop_gets_a_window_within_budget_around_the_next_tick() {
        let mut h = hybrid();
        assert_eq!(h.window(0), None, "nothing learned yet");
        assert_eq!(h.in_force(0), WaitInForce::HybridLearning);
        let last = feed(&mut h, 1_000_000_000, 1_000_000, &[0, 3_000, -3_000], 40);
        let p = h.cadence().period_ns().unwrap();
        assert!((p - 1e6).abs() < 10_000.0, "period {p}");
        let w = h.window(last).unwrap();
        assert!(w.start_ns < w.expected_ns && w.expected_ns < w.end_ns);
        // 5 % of 1 ms at most.
        assert!(w.end_ns - w.start_ns <= 50_000, "{w:?}");
        assert!((w.expected_ns as i64 - (last + 1_000_000) as i64).abs() < 10_000);
        assert_eq!(h.in_force(last), WaitInForce::Hybrid);
        // Once spun, the same window is not offered again.
        h.spun(&w, SpinOutcome::Hit, false, 20_000, w.expected_ns);
        assert_eq!(h.window(w.expected_ns), None);
        assert_eq!(h.counters.hits, 1);
    }

    #[test]
    fn a_slow_loop_gets_a_wider_window_from_its_jitter_and_a_noisy_one_none() {
        let mut h = hybrid();
        let last = feed(
            &mut h,
            1_000_000_000,
            10_000_000,
            &[0, 100_000, -100_000],
            40,
        );
        let w = h.window(last).unwrap();
        let half = (w.end_ns - w.start_ns) / 2;
        assert!(
            half > 200_000 && half <= 251_000,
            "4 jitters, capped at 2.5 %: {half}"
        );
        // Jitter as large as the period: not a cadence.
        let mut noisy = hybrid();
        feed(
            &mut noisy,
            1_000_000_000,
            1_000_000,
            &[0, 900_000, 100_000],
            60,
        );
        assert_eq!(noisy.cadence().period_ns(), None);
        assert_eq!(noisy.window(2_000_000_000), None);
    }

    #[test]
    fn a_pause_relearns_and_event_mode_never_spins() {
        let mut h = hybrid();
        let last = feed(&mut h, 1_000_000_000, 1_000_000, &[0], 20);
        h.observe(last + 1_000_000_000); // one second without commands
        assert_eq!(h.cadence().period_ns(), None);
        let mut e = Hybrid::new(WaitParams {
            mode: WaitMode::Event,
            ..WaitParams::default()
        });
        let last = feed(&mut e, 1_000_000_000, 1_000_000, &[0], 20);
        assert_eq!(e.window(last), None);
        assert_eq!(e.in_force(last), WaitInForce::Event);
    }

    #[test]
    fn preempted_or_missed_spins_degrade_to_event_mode_for_a_while() {
        let mut h = hybrid();
        let mut t = feed(&mut h, 1_000_000_000, 1_000_000, &[0], 20);
        for i in 0..HISTORY {
            let w = h.window(t).unwrap();
            h.spun(&w, SpinOutcome::Hit, i % 4 == 0, 10_000, w.end_ns);
            t += 1_000_000;
            h.observe(t);
        }
        assert_eq!(h.counters.degradations, 1, "4 of 16 preempted");
        assert_eq!(h.in_force(t), WaitInForce::HybridDegraded);
        assert_eq!(h.window(t), None);
        // It tries again after the hold-off, once it has relearned the cadence (the pause
        // was too long to be a tick).
        let later = t + DEGRADED_NS + 1;
        let mut t2 = later;
        for _ in 0..(MIN_SAMPLES + 2) {
            t2 += 1_000_000;
            h.observe(t2);
        }
        assert!(h.window(t2).is_some());
        // Misses alone degrade too.
        let mut m = hybrid();
        let mut t = feed(&mut m, 1_000_000_000, 1_000_000, &[0], 20);
        for _ in 0..HISTORY {
            let w = m.window(t).unwrap();
            m.spun(&w, SpinOutcome::Miss, false, 50_000, w.end_ns);
            t += 1_000_000;
            m.observe(t);
        }
        assert_eq!(m.counters.degradations, 1);
        assert_eq!(m.counters.misses, u64::from(HISTORY));
    }

    #[test]
    fn late_receipts_degrade_a_spinning_vehicle_and_on_time_ones_do_not() {
        // Receipts `late` after publication, one per 1 ms tick from `t`; the time after.
        fn receive(h: &mut Hybrid, mut t: u64, late: impl Fn(u32) -> u64) -> u64 {
            for i in 0..HISTORY {
                h.received(late(i), t);
                t += 1_000_000;
                h.observe(t);
            }
            t
        }
        let mut h = hybrid();
        let t = feed(&mut h, 1_000_000_000, 1_000_000, &[0], 20);
        let t = receive(&mut h, t, |i| {
            if i % 4 == 0 { LATE_RECEIPT_NS } else { 200_000 }
        });
        assert_eq!(h.counters.degradations, 0, "at the threshold is not late");
        assert_eq!(h.in_force(t), WaitInForce::Hybrid);
        let t = receive(&mut h, t, |i| if i % 4 == 0 { 5_000_000 } else { 200_000 });
        assert_eq!(h.counters.degradations, 1, "4 of 16 late by 5 ms");
        assert_eq!(h.in_force(t), WaitInForce::HybridDegraded);
        assert_eq!(h.window(t), None);
        // Judged only while spinning: not degraded again during the hold-off, and never in
        // event mode.
        receive(&mut h, t, |_| 5_000_000);
        assert_eq!(h.counters.degradations, 1);
        let mut e = Hybrid::new(WaitParams {
            mode: WaitMode::Event,
            ..WaitParams::default()
        });
        let t = feed(&mut e, 1_000_000_000, 1_000_000, &[0], 20);
        receive(&mut e, t, |_| 5_000_000);
        assert_eq!(e.counters.degradations, 0);
    }

    /// Spins `HISTORY` times from `t` with `outcome`, or until it degrades; returns the time
    /// after.
    fn spin_history(h: &mut Hybrid, mut t: u64, outcome: SpinOutcome) -> u64 {
        for _ in 0..HISTORY {
            let Some(w) = h.window(t) else { break };
            h.spun(&w, outcome, false, 50_000, w.end_ns);
            t += 1_000_000;
            h.observe(t);
        }
        t
    }

    /// Relearns the cadence after the hold-off ends; returns the time after.
    fn relearn(h: &mut Hybrid) -> u64 {
        let mut t = h.degraded_until_ns;
        for _ in 0..(MIN_SAMPLES + 2) {
            t += 1_000_000;
            h.observe(t);
        }
        t
    }

    #[test]
    fn degradations_in_a_row_back_off_and_a_good_history_resets_it() {
        let mut h = hybrid();
        let t = feed(&mut h, 1_000_000_000, 1_000_000, &[0], 20);
        let t = spin_history(&mut h, t, SpinOutcome::Miss);
        assert_eq!(h.counters.degradations, 1);
        // Held 2 s, then 4 s, then 8 s while spinning keeps failing.
        let mut held = Vec::new();
        let mut t = t;
        for _ in 0..2 {
            held.push(h.degraded_until_ns - t);
            let t2 = relearn(&mut h);
            assert!(h.window(t2).is_some());
            t = spin_history(&mut h, t2, SpinOutcome::Miss);
        }
        held.push(h.degraded_until_ns - t);
        assert_eq!(h.counters.degradations, 3);
        // (Held from the last spin's end, a window's half-width after `t`.)
        let near = |a: u64, b: u64| a.abs_diff(b) < 1_000_000;
        assert!(
            near(held[0], DEGRADED_NS)
                && near(held[1], 2 * DEGRADED_NS)
                && near(held[2], 4 * DEGRADED_NS),
            "{held:?}"
        );
        // A full history of hits clears the strikes: the next failure holds 2 s again.
        let t2 = relearn(&mut h);
        let t = spin_history(&mut h, t2, SpinOutcome::Hit);
        assert_eq!(h.counters.degradations, 3);
        let t = spin_history(&mut h, t, SpinOutcome::Miss);
        assert_eq!(h.counters.degradations, 4);
        assert!(near(h.degraded_until_ns - t, DEGRADED_NS));
        // The back-off is capped.
        for _ in 0..10 {
            let t2 = relearn(&mut h);
            spin_history(&mut h, t2, SpinOutcome::Miss);
        }
        assert!(near(
            h.degraded_until_ns - h.cadence().last_ns,
            DEGRADED_NS << MAX_BACKOFF_SHIFT
        ));
    }
}
