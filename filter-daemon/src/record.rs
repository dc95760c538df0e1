//! `filter-daemon record`: live state, nominal and filtered traffic of one vehicle, written in
//! the tick schema of [`crate::replay`] so that `filter-daemon replay` can run it again.
//!
//! The recorder is one more subscriber on each of the vehicle's services (they admit
//! `MAX_SUBSCRIBERS`, with safe overflow): the daemon's serving thread never waits for it, and a
//! recorder that falls behind loses its own oldest samples, never the daemon's.

use crate::replay::{tick_columns, tick_fields};
use iceoryx2::prelude::*;
use leash_contract::{FallbackReason, FilteredCommand, NominalCommand, VehicleId, VehicleState};
use leash_transport::transport::VehicleServices;
use std::collections::VecDeque;
use std::io::Write;
use std::time::{Duration, Instant};

/// How a recording ended and what it holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordSummary {
    /// Rows written: filtered commands matched with the state and nominal they answer.
    pub rows: u64,
    /// Filtered commands whose state or nominal command the recorder never saw (it fell
    /// behind and its buffer overflowed, or it started between the two): not written.
    pub unmatched: u64,
    /// Watchdog fallbacks (the daemon's own, answering no nominal command): not written.
    pub watchdog: u64,
}

/// When to stop recording.
#[derive(Debug, Clone, Copy, Default)]
pub struct RecordLimits {
    /// Stop after this many rows.
    pub rows: Option<u64>,
    /// Stop after this long.
    pub duration: Option<Duration>,
}

/// Samples kept for matching: more than a subscriber's buffer, far more than one tick needs.
const KEEP: usize = 256;
/// Polls a filtered command may wait for its inputs before it counts as unmatched.
const PATIENCE: u32 = 50;
/// Poll period: the state buffer holds 4 samples, so this keeps up with 1 kHz and more.
const POLL: Duration = Duration::from_micros(200);

fn remember<T>(ring: &mut VecDeque<T>, item: T) {
    if ring.len() == KEEP {
        ring.pop_front();
    }
    ring.push_back(item);
}

/// Records `vehicle` into `output` until a limit is reached or SIGINT/SIGTERM arrives.
pub fn record<W: Write>(
    vehicle: &VehicleId,
    output: W,
    limits: RecordLimits,
) -> anyhow::Result<RecordSummary> {
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let services = VehicleServices::open_or_create(&node, vehicle)?;
    let sub = |e: &dyn std::fmt::Debug| anyhow::anyhow!("subscriber: {e:?}");
    let states = services
        .state
        .subscriber_builder()
        .create()
        .map_err(|e| sub(&e))?;
    let nominals = services
        .nominal
        .subscriber_builder()
        .create()
        .map_err(|e| sub(&e))?;
    let filtered = services
        .filtered
        .subscriber_builder()
        .create()
        .map_err(|e| sub(&e))?;
    let mut writer = csv::Writer::from_writer(output);
    writer.write_record(tick_columns())?;
    let mut seen_states: VecDeque<VehicleState> = VecDeque::with_capacity(KEEP);
    let mut seen_nominals: VecDeque<NominalCommand> = VecDeque::with_capacity(KEEP);
    let mut pending: VecDeque<(FilteredCommand, u32)> = VecDeque::new();
    let mut summary = RecordSummary::default();
    let started = Instant::now();
    let mut last_flush = Instant::now();
    let recv = |e: &dyn std::fmt::Debug| anyhow::anyhow!("receive: {e:?}");
    loop {
        // Inputs first, so that an answer read in this pass finds what it answers.
        while let Some(s) = states.receive().map_err(|e| recv(&e))? {
            remember(&mut seen_states, *s);
        }
        while let Some(n) = nominals.receive().map_err(|e| recv(&e))? {
            remember(&mut seen_nominals, *n);
        }
        while let Some(f) = filtered.receive().map_err(|e| recv(&e))? {
            if f.reason() == Some(FallbackReason::Watchdog) {
                summary.watchdog += 1;
            } else {
                pending.push_back((*f, 0));
            }
        }
        while let Some((cmd, waited)) = pending.front_mut() {
            let state = seen_states.iter().rev().find(|s| s.seq == cmd.state_seq);
            let nominal = seen_nominals
                .iter()
                .rev()
                .find(|n| n.seq == cmd.nominal_seq);
            match (state, nominal) {
                (Some(s), Some(n)) => {
                    writer.write_record(tick_fields(s, n, cmd))?;
                    summary.rows += 1;
                    pending.pop_front();
                }
                _ if *waited >= PATIENCE => {
                    summary.unmatched += 1;
                    pending.pop_front();
                }
                _ => {
                    *waited += 1;
                    break;
                }
            }
            if limits.rows.is_some_and(|n| summary.rows >= n) {
                break;
            }
        }
        if limits.rows.is_some_and(|n| summary.rows >= n)
            || limits.duration.is_some_and(|d| started.elapsed() >= d)
        {
            break;
        }
        if last_flush.elapsed() >= Duration::from_secs(1) {
            writer.flush()?;
            last_flush = Instant::now();
        }
        if node.wait(POLL).is_err() {
            break; // SIGINT or SIGTERM: finish the file.
        }
    }
    writer.flush()?;
    Ok(summary)
}
