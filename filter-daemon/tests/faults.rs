//! Fault injection with real processes: clients killed in a loop, the daemon paused, and
//! adversarial samples sent through shared memory exactly as given.

use client_sdk::prelude::*;
use client_sdk::transport::{PubSub, VehicleServices};
use filter_daemon::process::{DaemonLaunch, DaemonProcess};
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::prelude::*;
use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{DEADLINE, hover_state as hover};

const DAEMON: &str = env!("CARGO_BIN_EXE_filter-daemon");

fn vehicle(test: &str) -> String {
    format!("f{}-{test}", std::process::id())
}

fn start_daemon(v: &str) -> DaemonProcess {
    let dir = std::env::temp_dir().join(format!("leash-faults-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg: PathBuf = dir.join(format!("{v}.toml"));
    let mut f = std::fs::File::create(&cfg).unwrap();
    writeln!(
        f,
        "[daemon]\nvehicles = [\"{v}\"]\n[filter.solver]\ntime-limit-us = 1000000"
    )
    .unwrap();
    DaemonLaunch::with_config_file(DAEMON, cfg)
        .spawn()
        .expect("filter-daemon starts and serves")
}

fn connected(v: &str) -> Client {
    let c = common::client(v);
    assert!(
        c.wait_connected(Duration::from_secs(20)),
        "daemon for {v} did not come up"
    );
    c
}

fn fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| d.count())
        .unwrap_or(0)
}

/// What each of process `pid`'s descriptors points at, for a failure message.
fn fd_targets(pid: u32) -> Vec<String> {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| {
            d.flatten()
                .filter_map(|e| std::fs::read_link(e.path()).ok())
                .map(|t| t.display().to_string())
                .collect()
        })
        .unwrap_or_default()
}

/// The iceoryx2 ids (decimal, as iceoryx2 spells them in file names) of the nodes of process
/// `pid` and of every port they hold on the vehicle's services.
fn iceoryx2_ids_of(pid: u32, svc: &VehicleServices) -> BTreeSet<String> {
    iceoryx2_ids(svc, |node| {
        node.pid::<ipc::Service>()
            .is_ok_and(|p| p.value() as u32 == pid)
    })
}

/// The ids of the ports on the vehicle's services, and of their nodes, that `keep` selects.
fn iceoryx2_ids(svc: &VehicleServices, keep: impl Fn(&UniqueNodeId) -> bool) -> BTreeSet<String> {
    let mut ids = BTreeSet::new();
    let mut add = |node: &UniqueNodeId, port: u128| {
        if keep(node) {
            ids.insert(node.value().to_string());
            ids.insert(port.to_string());
        }
    };
    fn pubsub<T: std::fmt::Debug + ZeroCopySend>(
        svc: &PubSub<T>,
        add: &mut impl FnMut(&UniqueNodeId, u128),
    ) {
        svc.dynamic_config().list_publishers(|p| {
            add(&p.node_id, p.publisher_id.value());
            CallbackProgression::Continue
        });
        svc.dynamic_config().list_subscribers(|p| {
            add(&p.node_id, p.subscriber_id.value());
            CallbackProgression::Continue
        });
    }
    pubsub(&svc.state, &mut add);
    pubsub(&svc.nominal, &mut add);
    pubsub(&svc.filtered, &mut add);
    for ev in [&svc.state_event, &svc.nominal_event, &svc.filtered_event] {
        ev.dynamic_config().list_notifiers(|n| {
            add(&n.node_id, n.notifier_id.value());
            CallbackProgression::Continue
        });
        ev.dynamic_config().list_listeners(|l| {
            add(&l.node_id, l.listener_id.value());
            CallbackProgression::Continue
        });
    }
    ids
}

/// Every file or directory under iceoryx2's roots (shared memory in /dev/shm, sockets, node and
/// port records under /tmp/iceoryx2) whose name holds one of `ids`.
fn iceoryx2_files_naming(ids: &BTreeSet<String>) -> Vec<PathBuf> {
    fn walk(dir: &Path, ids: &BTreeSet<String>, found: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if ids.iter().any(|id| name.contains(id.as_str())) {
                found.push(e.path());
            }
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&e.path(), ids, found);
            }
        }
    }
    let mut found = Vec::new();
    for root in ["/dev/shm", "/tmp/iceoryx2"] {
        walk(Path::new(root), ids, &mut found);
    }
    found
}

/// Runs as a client in a child process when LEASH_FAULT_VEHICLE is set; a no-op otherwise.
#[test]
fn fault_child_client() {
    let Ok(v) = std::env::var("LEASH_FAULT_VEHICLE") else {
        return;
    };
    let mut c = Client::builder()
        .vehicle(&v)
        .deadline(DEADLINE)
        .create()
        .unwrap();
    loop {
        let _ = c.filter(&hover(), &NominalCommand::default(), DEADLINE);
    }
}

#[test]
fn twenty_client_kills_leave_the_daemon_serving_without_leaks() {
    let v = vehicle("kill20");
    let daemon = start_daemon(&v);
    drop(connected(&v));
    std::thread::sleep(Duration::from_millis(300));
    let fds_before = fds(daemon.pid());
    let census_node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let services =
        VehicleServices::open_or_create(&census_node, &VehicleId::new(&v).unwrap()).unwrap();
    let mut killed_ids = BTreeSet::new();
    for round in 0..20 {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "fault_child_client",
                "--nocapture",
                "--test-threads",
                "1",
            ])
            .env("LEASH_FAULT_VEHICLE", &v)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Census of what the client holds, taken while it runs: its node and its ports, and the
        // files that carry their ids (which shows the census can see them). The child needs a
        // moment to start and connect: 150 ms was not always enough on a busy CI host, so the
        // census is retaken until it is complete, for up to 10 s.
        let started = Instant::now();
        let ids = loop {
            std::thread::sleep(Duration::from_millis(50));
            let ids = iceoryx2_ids_of(child.id(), &services);
            if ids.len() >= 7 || started.elapsed() > Duration::from_secs(10) {
                break ids;
            }
        };
        assert!(
            ids.len() >= 7,
            "round {round}: the client's node and its 6 ports, found {ids:?}"
        );
        assert!(
            !iceoryx2_files_naming(&ids).is_empty(),
            "round {round}: the running client's files must be visible"
        );
        killed_ids.extend(ids);
        child.kill().unwrap();
        child.wait().unwrap();
        let start = Instant::now();
        let mut c = loop {
            match Client::builder().vehicle(&v).deadline(DEADLINE).create() {
                Ok(c) => break c,
                Err(e) => assert!(
                    start.elapsed() < Duration::from_secs(5),
                    "round {round}: {e}"
                ),
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let cmd = c
            .filter(&hover(), &NominalCommand::default(), DEADLINE)
            .unwrap();
        assert_eq!(
            cmd.status(),
            Some(CommandStatus::Passthrough),
            "round {round}"
        );
    }
    std::thread::sleep(Duration::from_millis(300));
    // No iceoryx2 resource of the 20 killed clients is left: no port in any of the vehicle's
    // services, and no shared-memory segment, socket, node or port record on disk.
    let ports_left: Vec<_> = iceoryx2_ids(&services, |_| true)
        .intersection(&killed_ids)
        .cloned()
        .collect();
    assert!(
        ports_left.is_empty(),
        "ports of killed clients still registered: {ports_left:?}"
    );
    let stale_files = iceoryx2_files_naming(&killed_ids);
    assert!(
        stale_files.is_empty(),
        "leaked iceoryx2 files of killed clients: {stale_files:?}"
    );
    // The daemon lets go of the last client's segments when it next sees that client's ports
    // gone, which a busy host can put off past the 300 ms above: a leak is descriptors that stay,
    // so the count is retaken for up to 10 s before it is judged.
    let settled = Instant::now();
    while fds(daemon.pid()) > fds_before && settled.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let fds_after = fds(daemon.pid());
    assert!(
        fds_after <= fds_before,
        "daemon descriptors grew: {fds_before} → {fds_after}, held 10 s after the last kill: {:?}",
        fd_targets(daemon.pid())
    );
}

#[test]
fn a_paused_daemon_is_reported_and_the_loop_recovers() {
    let v = vehicle("sigstop");
    let daemon = start_daemon(&v);
    let mut c = connected(&v);
    let short = Duration::from_millis(50);
    for _ in 0..20 {
        c.filter(&hover(), &NominalCommand::default(), DEADLINE)
            .unwrap();
    }
    // SAFETY: signalling our own child.
    unsafe { libc::kill(daemon.pid() as i32, libc::SIGSTOP) };
    let paused = Instant::now();
    let err = c
        .filter(&hover(), &NominalCommand::default(), short)
        .unwrap_err();
    assert!(
        matches!(err, ClientError::DaemonUnavailable { .. }),
        "client-side watchdog: {err}"
    );
    std::thread::sleep(Duration::from_millis(200).saturating_sub(paused.elapsed()));
    // SAFETY: as above.
    unsafe { libc::kill(daemon.pid() as i32, libc::SIGCONT) };
    // After the pause the daemon answers the command sent during it, late, against the
    // freshest state it has; the answer's stamps show the stall.
    let late = c
        .recv_filtered(DEADLINE)
        .expect("the queued command is answered after SIGCONT");
    let age_ns = late.stamp_ns.saturating_sub(late.nominal_stamp_ns);
    assert!(
        age_ns >= 150_000_000,
        "answer age {age_ns} ns after a 200 ms pause"
    );
    let start = Instant::now();
    loop {
        match c.filter(&hover(), &NominalCommand::default(), DEADLINE) {
            Ok(cmd) if cmd.status() == Some(CommandStatus::Passthrough) => break,
            Ok(_) | Err(_) => {}
        }
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "the loop did not recover"
        );
    }
}

#[test]
fn adversarial_samples_through_shared_memory_get_the_right_reason() {
    let v = vehicle("adversarial");
    let _daemon = start_daemon(&v);
    drop(connected(&v));
    let mut c = Client::builder()
        .vehicle(&v)
        .deadline(DEADLINE)
        .raw(true)
        .create()
        .unwrap();
    let now = monotonic_ns;
    let good = |seq: u64| {
        (
            VehicleState {
                seq,
                stamp_ns: now(),
                ..hover()
            },
            NominalCommand {
                seq,
                stamp_ns: now(),
                ..NominalCommand::default()
            },
        )
    };
    let mut seq = 100;
    let mut next = || {
        seq += 1;
        seq
    };
    let expect =
        |c: &mut Client, s: VehicleState, n: NominalCommand, reason: FallbackReason, what: &str| {
            let cmd = c
                .filter(&s, &n, DEADLINE)
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(cmd.reason(), Some(reason), "{what}");
            assert!(cmd.accel_mps2.iter().all(|a| a.is_finite()), "{what}");
        };
    let (s, n) = good(next());
    expect(&mut c, s, n, FallbackReason::None, "a good sample");
    for (value, reason) in [
        (f64::NAN, FallbackReason::NonFiniteState),
        (f64::INFINITY, FallbackReason::NonFiniteState),
        (1e308, FallbackReason::StateOutOfEnvelope),
        (f64::from_bits(1), FallbackReason::None),
    ] {
        let (mut s, n) = good(next());
        s.position_m[0] = value; // f64::from_bits(1) is a subnormal: valid, tiny
        expect(&mut c, s, n, reason, &format!("position {value:e}"));
    }
    for (value, reason) in [
        (f64::NEG_INFINITY, FallbackReason::NonFiniteNominal),
        (-1e308, FallbackReason::NominalOutOfRange),
    ] {
        let (s, mut n) = good(next());
        n.accel_mps2[2] = value;
        expect(&mut c, s, n, reason, &format!("nominal {value:e}"));
    }
    let (mut s, n) = good(next());
    s.stamp_ns = 0;
    expect(&mut c, s, n, FallbackReason::StaleState, "zero stamp");
    let (mut s, n) = good(next());
    s.stamp_ns = now() + 10_000_000_000;
    expect(
        &mut c,
        s,
        n,
        FallbackReason::StaleState,
        "stamp from the future",
    );
    let (s, mut n) = good(next());
    n.seq = 5;
    expect(
        &mut c,
        s,
        n,
        FallbackReason::OutOfOrder,
        "nominal sequence going backwards",
    );
    let (s, mut n) = good(next());
    n.contract_version = 7;
    expect(
        &mut c,
        s,
        n,
        FallbackReason::ContractMismatch,
        "wrong contract version",
    );
    // A state of another contract version, or one whose sequence number goes backwards, is
    // not silently dropped: the next command is answered with the reason, not against the
    // older state.
    let (mut s, n) = good(next());
    s.contract_version = 1;
    expect(
        &mut c,
        s,
        n,
        FallbackReason::ContractMismatch,
        "a state of another contract version",
    );
    let (mut s, n) = good(next());
    s.seq = 7;
    expect(
        &mut c,
        s,
        n,
        FallbackReason::OutOfOrder,
        "a state sequence going backwards",
    );
    let (mut s, n) = good(next());
    s.position_m = [9000.0, 0.0, 5.0];
    expect(
        &mut c,
        s,
        n,
        FallbackReason::StateOutOfEnvelope,
        "far outside the envelope",
    );
    let (mut s, n) = good(next());
    s.tether_length_m = -3.0;
    expect(
        &mut c,
        s,
        n,
        FallbackReason::NegativeTetherLength,
        "negative tether length",
    );
    // The daemon is still serving normally.
    let (s, n) = good(next());
    expect(
        &mut c,
        s,
        n,
        FallbackReason::None,
        "a good sample after the attack",
    );
}
