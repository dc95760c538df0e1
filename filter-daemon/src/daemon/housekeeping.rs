//! Work that must not run on the serving thread: dead-node cleanup (a file-system scan of about a
//! millisecond) and tracking the publishers and subscribers that come and go (listing them
//! costs about as much). A background thread at normal priority does both.

use iceoryx2::prelude::*;
use leash_contract::VehicleId;
use leash_transport::transport::{PubSub, VehicleServices};

use std::collections::BTreeSet;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Port ids on one topic.
#[derive(Debug, Default, PartialEq, Eq)]
struct PeerSet {
    publishers: BTreeSet<u128>,
    subscribers: BTreeSet<u128>,
}

fn port_ids<T: std::fmt::Debug + ZeroCopySend>(svc: &PubSub<T>) -> PeerSet {
    let mut set = PeerSet::default();
    svc.dynamic_config().list_publishers(|p| {
        set.publishers.insert(p.publisher_id.value());
        CallbackProgression::Continue
    });
    svc.dynamic_config().list_subscribers(|p| {
        set.subscribers.insert(p.subscriber_id.value());
        CallbackProgression::Continue
    });
    set
}

/// Logs the ports that came and went on a vehicle's input topics.
struct PeerTracker {
    services: VehicleServices,
    peers: [PeerSet; 2],
}

impl PeerTracker {
    /// Logs the changes; true if any port came or went.
    fn track(&mut self) -> bool {
        let mut changed = false;
        let now = [
            port_ids(&self.services.state),
            port_ids(&self.services.nominal),
        ];
        let names = [&self.services.names.state, &self.services.names.nominal];
        let vehicle = &self.services.vehicle;
        for ((slot, current), topic) in self.peers.iter_mut().zip(now).zip(names) {
            for (kind, before, after) in [
                ("publisher", &slot.publishers, &current.publishers),
                ("subscriber", &slot.subscribers, &current.subscribers),
            ] {
                for id in after.difference(before) {
                    tracing::info!(vehicle = %vehicle, topic = %topic, port = id, "{kind} came");
                    changed = true;
                }
                for id in before.difference(after) {
                    tracing::info!(vehicle = %vehicle, topic = %topic, port = id, "{kind} left");
                    changed = true;
                }
            }
            *slot = current;
        }
        changed
    }
}

/// The background thread.
#[derive(Debug)]
pub struct Housekeeper {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<()>,
}

impl Housekeeper {
    /// Starts the thread; it runs every `period` until [`Housekeeper::stop`].
    pub fn spawn(vehicles: Vec<VehicleId>, period: Duration) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("housekeeper".into())
            .spawn(move || run(vehicles, period, &flag))
            .expect("spawning a thread at start-up");
        Self { stop, thread }
    }

    /// Stops and joins the thread.
    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}

fn run(vehicles: Vec<VehicleId>, period: Duration, stop: &AtomicBool) {
    // Threads inherit SCHED_FIFO from an --rt daemon; this one must not compete with serving.
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on the calling thread with a valid sched_param.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    let Ok(node) = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
    else {
        tracing::error!("housekeeper could not create its node: crashed peers are not reclaimed");
        return;
    };
    let mut trackers: Vec<PeerTracker> = vehicles
        .iter()
        .filter_map(|v| match VehicleServices::open_or_create(&node, v) {
            Ok(services) => Some(PeerTracker { services, peers: Default::default() }),
            Err(e) => {
                tracing::error!(vehicle = %v, error = %e, "housekeeper cannot open the services; peers are not logged");
                None
            }
        })
        .collect();
    // Dead-node cleanup walks and parses every node's files: ~1 ms, and much more with
    // leftovers it cannot remove (7 of them cost 4 % of a core at every 100 ms here). It runs
    // every period while it finds something or a peer comes or goes, and backs off to every
    // 2 s while there is nothing to reclaim. (A restarted client reclaims a crashed one's slot
    // itself, when it is created.)
    let backoff_max = period.max(Duration::from_secs(2));
    let mut cleanup_every = period;
    let mut since_cleanup = cleanup_every;
    while !stop.load(Ordering::Relaxed) {
        if since_cleanup >= cleanup_every {
            since_cleanup = Duration::ZERO;
            let cleaned = node.try_cleanup_dead_nodes();
            if cleaned.cleanups > 0 {
                tracing::warn!(
                    cleaned = cleaned.cleanups,
                    "removed resources of dead iceoryx2 nodes"
                );
                cleanup_every = period;
            } else {
                cleanup_every = (cleanup_every * 2).min(backoff_max);
            }
        }
        let mut changed = false;
        for t in &mut trackers {
            changed |= t.track();
        }
        if changed {
            cleanup_every = period;
            since_cleanup = cleanup_every;
        }
        since_cleanup += period;
        // Sleep in short steps so that shutdown is prompt.
        let mut slept = Duration::ZERO;
        while slept < period && !stop.load(Ordering::Relaxed) {
            let step = (period - slept).min(Duration::from_millis(20));
            std::thread::sleep(step);
            slept += step;
        }
    }
}
