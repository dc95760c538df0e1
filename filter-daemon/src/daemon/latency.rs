//! Latency histograms (ns): the solve time, the tick latency (receipt of the nominal command to
//! publication) and the end-to-end age (the nominal command's stamp to publication). Recording is
//! allocation-free: the histograms have fixed bounds and never resize.

use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
use leash_contract::LatencySummary;
use std::io::Write;
use std::time::Duration;

/// Largest recordable latency: 60 s in ns; larger samples are clamped.
const MAX_NS: u64 = 60_000_000_000;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("static histogram bounds are valid")
}

/// Summary of one histogram for the wire.
pub fn summarize(h: &Histogram<u64>) -> LatencySummary {
    LatencySummary {
        count: h.len(),
        p50_ns: h.value_at_quantile(0.5),
        p99_ns: h.value_at_quantile(0.99),
        p999_ns: h.value_at_quantile(0.999),
        max_ns: h.max(),
    }
}

/// The three histograms since start, and the same three for the current log interval.
#[derive(Debug)]
pub struct LatencyStats {
    /// Solve time since start.
    pub solve: Histogram<u64>,
    /// Tick latency since start.
    pub tick: Histogram<u64>,
    /// End-to-end age since start.
    pub end_to_end: Histogram<u64>,
    interval: [Histogram<u64>; 3],
    budget_ns: u64,
    /// Ticks over the budget.
    pub deadline_misses: u64,
}

impl LatencyStats {
    /// Empty histograms; `budget_ns` is the tick budget.
    pub fn new(budget_ns: u64) -> Self {
        Self {
            solve: histogram(),
            tick: histogram(),
            end_to_end: histogram(),
            interval: [histogram(), histogram(), histogram()],
            budget_ns,
            deadline_misses: 0,
        }
    }

    /// Records one tick. No allocation.
    pub fn record(&mut self, solve_ns: u64, tick_ns: u64, end_to_end_ns: u64) {
        for (h, v) in [
            (&mut self.solve, solve_ns),
            (&mut self.tick, tick_ns),
            (&mut self.end_to_end, end_to_end_ns),
        ] {
            h.saturating_record(v.clamp(1, MAX_NS));
        }
        for (h, v) in self
            .interval
            .iter_mut()
            .zip([solve_ns, tick_ns, end_to_end_ns])
        {
            h.saturating_record(v.clamp(1, MAX_NS));
        }
        if tick_ns > self.budget_ns {
            self.deadline_misses += 1;
        }
    }

    /// Writes the interval histograms (tags `solve`, `tick`, `e2e`) to an HdrHistogram interval
    /// log and starts a new interval. Not on the hot path.
    pub fn write_interval<W: Write>(
        &mut self,
        out: &mut W,
        vehicle: &str,
        start: Duration,
        length: Duration,
    ) -> Result<(), String> {
        let mut serializer = V2DeflateSerializer::new();
        let mut log = IntervalLogWriterBuilder::new()
            .begin_log_with(out, &mut serializer)
            .map_err(|e| e.to_string())?;
        for (h, name) in self.interval.iter().zip(["solve", "tick", "e2e"]) {
            let tag = format!("{vehicle}.{name}");
            log.write_histogram(h, start, length, Tag::new(&tag))
                .map_err(|e| e.to_string())?;
        }
        for h in &mut self.interval {
            h.reset();
        }
        Ok(())
    }

    /// Writes the interval-log header (a comment and the start time).
    pub fn write_header<W: Write>(out: &mut W) -> Result<(), String> {
        let mut serializer = V2DeflateSerializer::new();
        IntervalLogWriterBuilder::new()
            .add_comment("Leash filter-daemon latency, ns; tags <vehicle>.solve|tick|e2e")
            .with_start_time(std::time::SystemTime::now())
            .begin_log_with(out, &mut serializer)
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

    #[test]
    fn misses_count_against_the_budget_and_the_log_parses() {
        let mut s = LatencyStats::new(1000);
        s.record(100, 999, 2000);
        s.record(100, 1001, 2000);
        s.record(100, u64::MAX, u64::MAX);
        assert_eq!(s.deadline_misses, 2);
        assert_eq!(s.tick.len(), 3);
        let mut buf = Vec::new();
        LatencyStats::write_header(&mut buf).unwrap();
        s.write_interval(
            &mut buf,
            "uav1",
            Duration::from_secs(1),
            Duration::from_secs(5),
        )
        .unwrap();
        let tags: Vec<String> = IntervalLogIterator::new(&buf)
            .filter_map(|e| match e {
                Ok(LogEntry::Interval(h)) => h.tag().map(|t| t.as_str().to_owned()),
                _ => None,
            })
            .collect();
        assert_eq!(tags, ["uav1.solve", "uav1.tick", "uav1.e2e"]);
    }
}
