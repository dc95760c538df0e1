//! With no daemon, `filter` reports `DaemonUnavailable` after its deadline: never before it, and
//! not whole scheduler ticks after it. (iceoryx2's `Listener::timed_wait` rounds its timeout up
//! to kernel ticks: a 2 ms deadline lasted 8 ms on this HZ=250 machine, which is why the client
//! waits with `ppoll`.) The bound is the contract an autopilot relies on to fail safe in time,
//! checked on the median of repeated calls so that scheduling noise does not decide it.

use client_sdk::prelude::*;
use std::time::{Duration, Instant};

#[test]
fn daemon_unavailable_is_reported_at_the_deadline() {
    const DEADLINE: Duration = Duration::from_millis(2);
    let vehicle = format!("nodaemon{}", std::process::id());
    let mut client = Client::builder()
        .vehicle(&vehicle)
        .deadline(DEADLINE)
        .create()
        .unwrap();
    let state = VehicleState::default();
    let nominal = NominalCommand::default();
    let mut waits: Vec<Duration> = (0..21)
        .map(|_| {
            let start = Instant::now();
            let err = client.filter(&state, &nominal, DEADLINE).unwrap_err();
            let waited = start.elapsed();
            match err {
                ClientError::DaemonUnavailable { waited: reported } => {
                    assert!(
                        reported >= DEADLINE,
                        "reported {reported:?} before the deadline"
                    );
                }
                other => panic!("expected DaemonUnavailable, got {other}"),
            }
            assert!(waited >= DEADLINE, "gave up after {waited:?}");
            waited
        })
        .collect();
    waits.sort();
    let median = waits[waits.len() / 2];
    assert!(
        median < DEADLINE + Duration::from_millis(3),
        "median wait {median:?} for a {DEADLINE:?} deadline"
    );
}
