//! What `filter-daemon stats` reads and prints: a running daemon's diagnostics per vehicle, as
//! text, as JSON for scripts, or as a live view.

use anyhow::Context;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use leash_contract::{
    DaemonState, Diagnostics, FallbackReason, LatencySummary, ServiceNames, VehicleId, WaitInForce,
};
use leash_transport::transport::PubSub;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Latency percentiles of one histogram, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Samples in the histogram.
    pub count: u64,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl From<LatencySummary> for Percentiles {
    fn from(s: LatencySummary) -> Self {
        let us = |ns: u64| ns as f64 / 1000.0;
        Self {
            count: s.count,
            p50_us: us(s.p50_ns),
            p99_us: us(s.p99_ns),
            p999_us: us(s.p999_ns),
            max_us: us(s.max_ns),
        }
    }
}

/// One vehicle's diagnostics, in units a person reads (`--format json` prints a list of these).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleStats {
    /// The vehicle id.
    pub vehicle: String,
    /// `running` or `stopping`.
    pub state: String,
    /// Daemon uptime, s.
    pub uptime_s: f64,
    /// Ticks served (one per nominal command, plus watchdog fallbacks).
    pub ticks: u64,
    /// Commands passed through unchanged.
    pub passthrough: u64,
    /// Commands modified by the filter.
    pub modified: u64,
    /// Fallback commands.
    pub fallback: u64,
    /// Fallbacks by reason (only reasons that occurred).
    pub fallback_by_reason: BTreeMap<String, u64>,
    /// Ticks over the tick budget.
    pub deadline_misses: u64,
    /// Samples refused at the door (wrong version, out of order, ...).
    pub rejected_samples: u64,
    /// Ticks whose disturbance estimate was beyond the declared bounds.
    pub bound_exceeded: u64,
    /// Ticks answered with the maximum brake.
    pub max_brake: u64,
    /// Ticks whose speed row was dropped (the other rows had no common solution with it).
    pub speed_relaxed: u64,
    /// Ticks whose tension row took the disturbance estimate as measured, or was made soft
    /// (BARRIER.md, "The tether's tension").
    pub tension_relaxed: u64,
    /// The measured command period, ms.
    pub command_period_ms: f64,
    /// The margin the rows were tightened by, m.
    pub margin_m: f64,
    /// The disturbance estimate, m/s².
    pub disturbance_mps2: [f64; 3],
    /// `solve`, `tick` and `end_to_end` latency.
    pub latency: BTreeMap<String, Percentiles>,
    /// How the daemon waits for this vehicle now: `event`, `hybrid`, `hybrid-learning`,
    /// `hybrid-degraded` (spins missed or lost their CPU: event mode for a while) or `spin`.
    pub wait_mode: String,
    /// The command period the hybrid wait learned (0: not periodic), ms.
    pub learned_period_ms: f64,
    /// The arrival jitter it learned, µs.
    pub arrival_jitter_us: f64,
    /// Hybrid spins that caught the command.
    pub spin_hits: u64,
    /// Hybrid spins that did not (answered on the event).
    pub spin_misses: u64,
    /// Hybrid spins that lost their CPU.
    pub spin_preempted: u64,
    /// Times the hybrid wait fell back to event mode for a while.
    pub wait_degradations: u64,
    /// Share of a core spent spinning for this vehicle since start, %.
    pub spin_cpu_percent: f64,
}

impl VehicleStats {
    /// Reads a diagnostics sample of vehicle `id`.
    pub fn from_diagnostics(id: &VehicleId, d: &Diagnostics) -> Self {
        let state = if d.daemon_state == DaemonState::Stopping as u8 {
            "stopping"
        } else {
            "running"
        };
        let fallback_by_reason = FallbackReason::ALL
            .iter()
            .skip(1)
            .filter(|r| d.fallback_by_reason[**r as usize] > 0)
            .map(|r| (r.as_str().to_owned(), d.fallback_by_reason[*r as usize]))
            .collect();
        let latency = [
            ("solve", d.solve),
            ("tick", d.tick),
            ("end_to_end", d.end_to_end),
        ]
        .into_iter()
        .map(|(k, s)| (k.to_owned(), Percentiles::from(s)))
        .collect();
        Self {
            vehicle: id.to_string(),
            state: state.to_owned(),
            uptime_s: d.uptime_ns as f64 * 1e-9,
            ticks: d.ticks,
            passthrough: d.passthrough,
            modified: d.modified,
            fallback: d.fallback,
            fallback_by_reason,
            deadline_misses: d.deadline_misses,
            rejected_samples: d.rejected_samples,
            bound_exceeded: d.bound_exceeded,
            max_brake: d.max_brake,
            speed_relaxed: d.speed_relaxed,
            tension_relaxed: d.tension_relaxed,
            command_period_ms: d.command_period_s * 1e3,
            margin_m: d.margin_m,
            disturbance_mps2: d.disturbance_mps2,
            latency,
            wait_mode: WaitInForce::from_u8(d.wait_mode)
                .map_or("unknown", WaitInForce::as_str)
                .to_owned(),
            learned_period_ms: d.learned_period_s * 1e3,
            arrival_jitter_us: d.arrival_jitter_s * 1e6,
            spin_hits: d.spin_hits,
            spin_misses: d.spin_misses,
            spin_preempted: d.spin_preempted,
            wait_degradations: d.wait_degradations,
            spin_cpu_percent: if d.uptime_ns > 0 {
                100.0 * d.spin_ns as f64 / d.uptime_ns as f64
            } else {
                0.0
            },
        }
    }

    /// The text block `filter-daemon stats` prints for one vehicle.
    pub fn to_text(&self) -> String {
        let mut s = format!(
            "vehicle {}: {}, up {:.1} s\n  ticks {}  passthrough {}  modified {}  fallback {}  deadline misses {}  rejected {}\n",
            self.vehicle,
            self.state,
            self.uptime_s,
            self.ticks,
            self.passthrough,
            self.modified,
            self.fallback,
            self.deadline_misses,
            self.rejected_samples
        );
        for (reason, n) in &self.fallback_by_reason {
            s += &format!("    fallback {reason:<24} {n}\n");
        }
        let [dx, dy, dz] = self.disturbance_mps2;
        s += &format!(
            "  beyond declared bounds {}  maximum brake {}  speed row dropped {}  tension row relaxed {}  command period {:.2} ms  margin {:.3} m\n",
            self.bound_exceeded,
            self.max_brake,
            self.speed_relaxed,
            self.tension_relaxed,
            self.command_period_ms,
            self.margin_m
        );
        s += &format!("  disturbance estimate  ({dx:+.3}, {dy:+.3}, {dz:+.3}) m/s²\n");
        s += &format!(
            "  wait {}  learned period {:.3} ms  jitter {:.1} µs  spins hit {} missed {} preempted {}  degraded {}×  spin CPU {:.2} %\n",
            self.wait_mode,
            self.learned_period_ms,
            self.arrival_jitter_us,
            self.spin_hits,
            self.spin_misses,
            self.spin_preempted,
            self.wait_degradations,
            self.spin_cpu_percent
        );
        s += "  latency (µs)   count      p50      p99    p99.9      max\n";
        for name in ["solve", "tick", "end_to_end"] {
            if let Some(p) = self.latency.get(name) {
                s += &format!(
                    "  {name:<12} {:>7} {:>8.2} {:>8.2} {:>8.2} {:>8.2}\n",
                    p.count, p.p50_us, p.p99_us, p.p999_us, p.max_us
                );
            }
        }
        s
    }
}

/// The vehicles some daemon (or client) has created services for on this host: every
/// `leash/<vehicle>/diagnostics` service, sorted.
pub fn discover_vehicles(node: &Node<ipc::Service>) -> Vec<VehicleId> {
    let mut found = Vec::new();
    let _ = ipc::Service::list(node.config(), |details| {
        let name = details.static_details.name().as_str();
        if let Some(vehicle) = name
            .strip_prefix("leash/")
            .and_then(|rest| rest.strip_suffix("/diagnostics"))
            && let Ok(id) = VehicleId::new(vehicle)
        {
            found.push(id);
        }
        CallbackProgression::Continue
    });
    found.sort_by(|a, b| a.as_str().cmp(b.as_str()));
    found.dedup();
    found
}

/// A subscriber to one vehicle's diagnostics.
#[derive(Debug)]
pub struct DiagnosticsReader {
    /// The vehicle.
    pub vehicle: VehicleId,
    _service: PubSub<Diagnostics>,
    subscriber: Subscriber<ipc::Service, Diagnostics, ()>,
}

impl DiagnosticsReader {
    /// Opens the diagnostics of `vehicle`; fails when no daemon has created them.
    pub fn open(node: &Node<ipc::Service>, vehicle: &VehicleId) -> anyhow::Result<Self> {
        let names = ServiceNames::for_vehicle(vehicle);
        let name = ServiceName::new(&names.diagnostics).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let service = node
            .service_builder(&name)
            .publish_subscribe::<Diagnostics>()
            .open()
            .map_err(|e| anyhow::anyhow!("no daemon serves vehicle {vehicle} ({e:?})"))?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        Ok(Self {
            vehicle: vehicle.clone(),
            _service: service,
            subscriber,
        })
    }

    /// The newest sample received since the last call, if any.
    pub fn latest(&self) -> anyhow::Result<Option<Diagnostics>> {
        let mut last = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
        {
            last = Some(*sample);
        }
        Ok(last)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
/// How `stats` prints.
pub enum StatsFormat {
    /// For people.
    Text,
    /// For scripts.
    Json,
}

/// `filter-daemon stats`: the diagnostics of `vehicles` (every vehicle served on this host
/// when empty), once, or refreshed every period (`watch`: the period and how many times),
/// waiting up to `timeout` for each vehicle's first sample.
pub fn view(
    vehicles: &[String],
    format: StatsFormat,
    watch: Option<(Duration, Option<u64>)>,
    timeout: Duration,
) -> anyhow::Result<()> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let discovered = vehicles.is_empty();
    let ids = if discovered {
        let found = discover_vehicles(&node);
        if found.is_empty() {
            anyhow::bail!("no vehicle is served on this host (no leash/*/diagnostics service)");
        }
        found
    } else {
        vehicles
            .iter()
            .map(|v| VehicleId::new(v).with_context(|| format!("--vehicle {v:?}")))
            .collect::<anyhow::Result<_>>()?
    };
    let mut readers = Vec::with_capacity(ids.len());
    for id in &ids {
        match DiagnosticsReader::open(&node, id) {
            Ok(r) => readers.push(r),
            // Discovered, then gone before it could be opened: its daemon has just stopped.
            Err(e) if discovered => eprintln!("filter-daemon: vehicle {id} left out: {e:#}"),
            Err(e) => return Err(e),
        }
    }
    if readers.is_empty() {
        anyhow::bail!("no vehicle is served on this host any more");
    }
    // The first sample of every vehicle, within the timeout (diagnostics keep one in history).
    let start = Instant::now();
    let mut latest: Vec<Option<leash_contract::Diagnostics>> = vec![None; readers.len()];
    while latest.iter().any(Option::is_none) {
        for (slot, r) in latest.iter_mut().zip(&readers) {
            if let Some(d) = r.latest()? {
                *slot = Some(d);
            }
        }
        if latest.iter().any(Option::is_none) && start.elapsed() >= timeout {
            let silent: Vec<&str> = latest
                .iter()
                .zip(&readers)
                .filter(|(d, _)| d.is_none())
                .map(|(_, r)| r.vehicle.as_str())
                .collect();
            // A vehicle asked for by name must answer. One found by discovery may be a
            // daemon that is stopping or has died, leaving its service behind: say so and
            // report the others, unless none answered.
            if !discovered || silent.len() == readers.len() {
                anyhow::bail!(
                    "no diagnostics from vehicle {} within {timeout:?}",
                    silent.join(", ")
                );
            }
            eprintln!(
                "filter-daemon: no diagnostics from vehicle {} within {timeout:?}; left out",
                silent.join(", ")
            );
            let kept: Vec<bool> = latest.iter().map(Option::is_some).collect();
            let mut keep = kept.iter();
            readers.retain(|_| *keep.next().unwrap_or(&false));
            latest.retain(Option::is_some);
        }
        if node.wait(Duration::from_millis(20)).is_err() {
            return Ok(());
        }
    }
    let report = |latest: &[Option<leash_contract::Diagnostics>]| -> Vec<VehicleStats> {
        latest
            .iter()
            .zip(&readers)
            .filter_map(|(d, r)| {
                d.as_ref()
                    .map(|d| VehicleStats::from_diagnostics(&r.vehicle, d))
            })
            .collect()
    };
    let Some((period, count)) = watch else {
        let stats = report(&latest);
        match format {
            StatsFormat::Json => println!("{}", serde_json::to_string_pretty(&stats)?),
            StatsFormat::Text => stats.iter().for_each(|s| print!("{}", s.to_text())),
        }
        return Ok(());
    };
    // --watch: rates between the two newest samples of each vehicle.
    let mut previous: BTreeMap<String, VehicleStats> = BTreeMap::new();
    let mut rates: BTreeMap<String, f64> = BTreeMap::new();
    let terminal = std::io::stdout().is_terminal();
    let mut refreshes = 0u64;
    loop {
        for (slot, r) in latest.iter_mut().zip(&readers) {
            if let Some(d) = r.latest()? {
                *slot = Some(d);
            }
        }
        let stats = report(&latest);
        for s in &stats {
            if let Some(p) = previous.get(&s.vehicle)
                && s.uptime_s > p.uptime_s
            {
                let rate = (s.ticks.saturating_sub(p.ticks)) as f64 / (s.uptime_s - p.uptime_s);
                rates.insert(s.vehicle.clone(), rate);
            }
            if previous
                .get(&s.vehicle)
                .is_none_or(|p| p.uptime_s != s.uptime_s)
            {
                previous.insert(s.vehicle.clone(), s.clone());
            }
        }
        match format {
            StatsFormat::Json => println!("{}", serde_json::to_string(&stats)?),
            StatsFormat::Text => {
                if terminal {
                    print!("\x1b[2J\x1b[H"); // clear the screen, as `top` does
                }
                println!(
                    "{:<16} {:<8} {:>8} {:>8} {:>9} {:>9} {:>8} {:>6} {:>6} {:>8} {:>8} {:>8} {:>8}",
                    "vehicle",
                    "state",
                    "up s",
                    "ticks/s",
                    "passthru",
                    "modified",
                    "fallback",
                    "misses",
                    "rej",
                    "e2e p50",
                    "p99",
                    "p99.9",
                    "max µs"
                );
                for s in &stats {
                    let e2e = s.latency.get("end_to_end");
                    let p = |f: fn(&Percentiles) -> f64| e2e.map_or(0.0, f);
                    println!(
                        "{:<16} {:<8} {:>8.1} {:>8.1} {:>9} {:>9} {:>8} {:>6} {:>6} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
                        s.vehicle,
                        s.state,
                        s.uptime_s,
                        rates.get(&s.vehicle).copied().unwrap_or(0.0),
                        s.passthrough,
                        s.modified,
                        s.fallback,
                        s.deadline_misses,
                        s.rejected_samples,
                        p(|p| p.p50_us),
                        p(|p| p.p99_us),
                        p(|p| p.p999_us),
                        p(|p| p.max_us),
                    );
                }
                if !terminal {
                    println!();
                }
            }
        }
        refreshes += 1;
        if count.is_some_and(|n| refreshes >= n) || node.wait(period).is_err() {
            return Ok(());
        }
    }
}
