//! What `filter-daemon stats` reads and prints: a running daemon's diagnostics per vehicle, as
//! text, as JSON for scripts, or as a live view.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use leash_contract::{
    DaemonState, Diagnostics, FallbackReason, LatencySummary, ServiceNames, VehicleId, WaitInForce,
};
use leash_transport::transport::PubSub;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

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
            "  beyond declared bounds {}  maximum brake {}  command period {:.2} ms  margin {:.3} m\n",
            self.bound_exceeded, self.max_brake, self.command_period_ms, self.margin_m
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
