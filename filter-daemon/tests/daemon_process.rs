//! Integration tests that start the real `filter-daemon` binary as a separate process and talk
//! to it through `client-sdk`, as an autopilot would.

mod common;
use client_sdk::prelude::*;
use common::{DEADLINE, Rng, client, envelope_state, hover_state, nominal_command};
use filter_daemon::process::DaemonLaunch;
use filter_daemon::{FilterConfig, SafetyFilter};
use iceoryx2::prelude::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const DAEMON: &str = env!("CARGO_BIN_EXE_filter-daemon");

fn vehicle(test: &str) -> String {
    format!("t{}-{test}", std::process::id())
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("leash-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A config whose solve deadline cannot trip on a loaded test machine.
fn test_config(vehicle: &str, extra: &str) -> PathBuf {
    let path = scratch(&format!("{vehicle}.toml"));
    let mut f = std::fs::File::create(&path).unwrap();
    writeln!(f, "[daemon]\nvehicles = [\"{vehicle}\"]\nsummary-period-s = 0.5\n{extra}\n[filter.solver]\ntime-limit-us = 1000000").unwrap();
    path
}

/// The shared launcher (`filter_daemon::process`) with this file's test configuration; the
/// daemon's log goes to a scratch file that failures quote.
struct DaemonProcess(filter_daemon::process::DaemonProcess);

impl DaemonProcess {
    fn start(vehicle: &str, args: &[&str]) -> Self {
        Self::start_with(vehicle, args, "")
    }

    fn start_with(vehicle: &str, args: &[&str], extra_config: &str) -> Self {
        let config = test_config(vehicle, extra_config);
        let log = scratch(&format!(
            "{vehicle}-{}.log",
            Instant::now().elapsed().as_nanos()
        ));
        let mut launch = DaemonLaunch::with_config_file(DAEMON, config).log(log);
        for a in args {
            launch = launch.arg(a);
        }
        Self(launch.spawn().expect("filter-daemon starts and serves"))
    }

    fn log_text(&self) -> String {
        self.0.log_text()
    }

    fn signal(&self, sig: i32) {
        self.0.signal(sig);
    }

    fn wait_exit(&mut self, within: Duration) -> std::process::ExitStatus {
        match self.0.wait_exit(within) {
            Ok(status) => status,
            Err(e) => panic!("{e}; log: {}", self.log_text()),
        }
    }
}

#[test]
fn round_trip_equals_the_in_process_filter() {
    let v = vehicle("roundtrip");
    let _daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    let mut cfg = FilterConfig::default();
    cfg.solver.time_limit_us = 1_000_000;
    let mut local = SafetyFilter::new(cfg).unwrap();
    let mut rng = Rng::new(99);
    let mut modified = 0;
    for _ in 0..300 {
        let s = envelope_state(&local, &mut rng);
        let n = nominal_command(&mut rng);
        let remote = c.filter(&s, &n, DEADLINE).expect("the daemon answers");
        // The client numbers and stamps what it sends; the filter is stateful (its observer),
        // so the local copy must see the same sequence and stamps.
        let s = VehicleState {
            seq: remote.state_seq,
            stamp_ns: remote.state_stamp_ns,
            ..s
        };
        let n = NominalCommand {
            seq: remote.nominal_seq,
            stamp_ns: remote.nominal_stamp_ns,
            ..n
        };
        let expected = local.filter(&s, &n);
        assert_eq!(remote.status, expected.status, "status for {s:?} {n:?}");
        assert_eq!(remote.iterations, expected.iterations, "{s:?} {n:?}");
        assert_eq!(remote.accel_mps2, expected.accel_mps2);
        assert_eq!(remote.active_constraints, expected.active_constraints);
        assert_eq!(remote.nominal_seq, c_last_nominal(&remote));
        modified += (remote.status() == Some(CommandStatus::Modified)) as u32;
    }
    assert!(modified > 50);
}

fn c_last_nominal(cmd: &FilteredCommand) -> u64 {
    // The client numbers its commands 1, 2, ...; the answer must echo the one it answers.
    assert!(cmd.nominal_seq > 0 && cmd.state_seq > 0);
    cmd.nominal_seq
}

#[test]
fn spin_mode_round_trip_works() {
    let v = vehicle("spin");
    let _daemon = DaemonProcess::start(&v, &["--spin"]);
    let mut c = Client::builder()
        .vehicle(&v)
        .deadline(DEADLINE)
        .spin(true)
        .create()
        .unwrap();
    for i in 0..200 {
        let n = NominalCommand {
            accel_mps2: [0.1 * (i % 5) as f64, 0.0, 0.0],
            ..NominalCommand::default()
        };
        let cmd = c.filter(&hover_state(), &n, DEADLINE).unwrap();
        assert_eq!(
            cmd.status(),
            Some(CommandStatus::Passthrough),
            "{i}: {:?}",
            cmd.reason()
        );
    }
}

#[test]
fn watchdog_publishes_fallbacks_when_nominal_commands_stop() {
    let v = vehicle("watchdog");
    let _daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    for _ in 0..10 {
        c.filter(&hover_state(), &NominalCommand::default(), DEADLINE)
            .unwrap();
    }
    // Keep the state fresh but stop the nominal commands.
    let start = Instant::now();
    let mut watchdog = 0;
    while start.elapsed() < Duration::from_millis(600) {
        c.publish_state(&hover_state()).unwrap();
        let cmd = c.recv_filtered(Duration::from_millis(20));
        if let Some(cmd) = cmd
            .ok()
            .filter(|c| c.reason() == Some(FallbackReason::Watchdog))
        {
            assert!(cmd.is_fallback() && cmd.nominal_seq == 0);
            assert!(cmd.accel_mps2.iter().all(|a| a.is_finite()));
            watchdog += 1;
        }
    }
    // 100 Hz after a 50 ms timeout over ~0.55 s: dozens; at least a handful on a loaded machine.
    assert!(watchdog >= 5, "only {watchdog} watchdog fallbacks");
    // Inputs come back: normal service resumes.
    let cmd = c
        .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(cmd.status(), Some(CommandStatus::Passthrough));
}

#[test]
fn stale_state_gives_a_fallback() {
    let v = vehicle("stale");
    let _daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    let old = VehicleState {
        stamp_ns: monotonic_ns() - 1_000_000_000,
        ..hover_state()
    };
    let cmd = c
        .filter(&old, &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(cmd.reason(), Some(FallbackReason::StaleState));
    let future = VehicleState {
        stamp_ns: monotonic_ns() + 1_000_000_000,
        ..hover_state()
    };
    let cmd = c
        .filter(&future, &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(cmd.reason(), Some(FallbackReason::StaleState));
    let cmd = c
        .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(cmd.status(), Some(CommandStatus::Passthrough));
}

#[test]
fn nan_input_gives_a_fallback_and_the_daemon_keeps_serving() {
    let v = vehicle("nan");
    let mut daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    let bad = NominalCommand {
        accel_mps2: [f64::NAN, 0.0, 0.0],
        ..NominalCommand::default()
    };
    let cmd = c.filter(&hover_state(), &bad, DEADLINE).unwrap();
    assert_eq!(cmd.reason(), Some(FallbackReason::NonFiniteNominal));
    let bad_state = VehicleState {
        velocity_mps: [f64::INFINITY, 0.0, 0.0],
        ..hover_state()
    };
    let cmd = c
        .filter(&bad_state, &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(cmd.reason(), Some(FallbackReason::NonFiniteState));
    let cmd = c
        .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(
        cmd.status(),
        Some(CommandStatus::Passthrough),
        "{:?}",
        cmd.reason()
    );
    assert!(
        daemon.0.try_wait().unwrap().is_none(),
        "daemon still running"
    );
}

/// Runs as a client in a child process when LEASH_CHILD_VEHICLE is set; a no-op otherwise.
#[test]
fn child_client_loop() {
    let Ok(v) = std::env::var("LEASH_CHILD_VEHICLE") else {
        return;
    };
    let mut c = client(&v);
    loop {
        let _ = c.filter(&hover_state(), &NominalCommand::default(), DEADLINE);
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn spawn_child_client(v: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_client_loop",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("LEASH_CHILD_VEHICLE", v)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn daemon_serves_a_new_client_after_kill_9_of_the_old_one() {
    let v = vehicle("clientkill");
    let mut daemon = DaemonProcess::start(&v, &[]);
    for round in 0..3 {
        let mut child = spawn_child_client(&v);
        std::thread::sleep(Duration::from_millis(300));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        // The dead client's single-writer slot is reclaimed and a new client is served.
        let start = Instant::now();
        let mut c = loop {
            match Client::builder().vehicle(&v).deadline(DEADLINE).create() {
                Ok(c) => break c,
                Err(e) => assert!(
                    start.elapsed() < Duration::from_secs(5),
                    "round {round}: {e}"
                ),
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let cmd = c
            .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
            .unwrap();
        assert_eq!(
            cmd.status(),
            Some(CommandStatus::Passthrough),
            "round {round}"
        );
    }
    assert!(
        daemon.0.try_wait().unwrap().is_none(),
        "daemon still running"
    );
}

#[test]
fn client_reports_daemon_unavailable_after_kill_9_and_recovers_after_restart() {
    let v = vehicle("daemonkill");
    let mut daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    c.filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    daemon.signal(libc::SIGKILL);
    daemon.wait_exit(Duration::from_secs(5));
    let start = Instant::now();
    let err = c
        .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap_err();
    let waited = start.elapsed();
    assert!(
        matches!(err, ClientError::DaemonUnavailable { .. }),
        "{err}"
    );
    assert!(
        waited < DEADLINE + Duration::from_millis(100),
        "reported after {waited:?}"
    );
    let _restarted = DaemonProcess::start(&v, &[]);
    let start = Instant::now();
    loop {
        match c.filter(&hover_state(), &NominalCommand::default(), DEADLINE) {
            Ok(cmd) => {
                assert!(!cmd.is_fallback() || cmd.reason() == Some(FallbackReason::StaleState));
                break;
            }
            Err(e) => assert!(start.elapsed() < Duration::from_secs(5), "no recovery: {e}"),
        }
    }
}

#[test]
fn a_second_state_publisher_is_refused() {
    let v = vehicle("writer");
    let _daemon = DaemonProcess::start(&v, &[]);
    let _first = client(&v);
    let second = Client::builder().vehicle(&v).create();
    assert!(
        matches!(second, Err(ClientError::WriterTaken { .. })),
        "{second:?}"
    );
}

#[test]
fn sigint_exits_cleanly_and_sigstop_sigcont_does_not() {
    let v = vehicle("sigint");
    let mut daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    // A stop/continue interrupts the daemon's wait; it must keep serving.
    daemon.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(50));
    daemon.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        daemon.0.try_wait().unwrap().is_none(),
        "SIGSTOP/SIGCONT stopped the daemon"
    );
    let cmd = c
        .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(cmd.status(), Some(CommandStatus::Passthrough));
    daemon.signal(libc::SIGINT);
    let status = daemon.wait_exit(Duration::from_secs(10));
    assert!(status.success(), "exit {status:?}");
    assert!(daemon.log_text().contains("final latency summary"));
}

#[test]
fn sigterm_exits_cleanly_and_leaves_no_service_behind() {
    let v = vehicle("sigterm");
    let mut daemon = DaemonProcess::start(&v, &[]);
    daemon.signal(libc::SIGTERM);
    let status = daemon.wait_exit(Duration::from_secs(10));
    assert!(
        status.success(),
        "exit {status:?}; log: {}",
        daemon.log_text()
    );
    let log = daemon.log_text();
    assert!(
        log.contains("stopping") && log.contains("final latency summary"),
        "{log}"
    );
    let config = iceoryx2::config::Config::global_config();
    let names = ServiceNames::for_vehicle(&VehicleId::new(&v).unwrap());
    for name in [
        &names.state,
        &names.nominal,
        &names.filtered,
        &names.diagnostics,
    ] {
        let n = ServiceName::new(name).unwrap();
        assert!(
            !ipc::Service::does_exist(&n, config, MessagingPattern::PublishSubscribe).unwrap(),
            "{name} left behind"
        );
        let e = ServiceName::new(&ServiceNames::event_of(name)).unwrap();
        assert!(
            !ipc::Service::does_exist(&e, config, MessagingPattern::Event).unwrap(),
            "{name}/event left behind"
        );
    }
}

#[test]
fn exit_codes_tell_a_bad_config_from_a_usage_error() {
    let path = scratch("bad.toml");
    std::fs::write(&path, "[filter.barrier]\nl-max-m = -3.0\n").unwrap();
    // 78 (EX_CONFIG), naming the key, for every subcommand that reads a configuration.
    let csv = scratch("exit-codes.csv");
    std::fs::write(&csv, "stamp_ns\n").unwrap();
    let (csv, out_csv) = (csv.to_str().unwrap(), scratch("exit-out.csv"));
    let out_csv = out_csv.to_str().unwrap();
    for sub in [
        vec!["run", "--config"],
        vec!["check-config"],
        vec!["replay", "--input", csv, "--output", out_csv, "--config"],
    ] {
        let out = Command::new(DAEMON).args(&sub).arg(&path).output().unwrap();
        assert_eq!(out.status.code(), Some(78), "{sub:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("filter.barrier.l-max-m") && err.contains("-3"),
            "{err}"
        );
    }
    // A file that is not there is a configuration error too.
    let out = Command::new(DAEMON)
        .args(["check-config", "/nonexistent/leash.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    // 64 (EX_USAGE): `run` without --config (never a silent built-in vehicle), an unknown
    // option, an unknown subcommand, a bad value.
    for args in [
        vec!["run"],
        vec!["run", "--config", "x.toml", "--bogus"],
        vec!["fly"],
        vec!["run", "--config", "x.toml", "--rt-priority", "200"],
        vec!["stats", "--period-s", "0", "--watch"],
    ] {
        let out = Command::new(DAEMON).args(&args).output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(64),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let out = Command::new(DAEMON).arg("run").output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--config"));
    // --help exits 0 and lists the codes.
    let out = Command::new(DAEMON).arg("--help").output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    let help = String::from_utf8_lossy(&out.stdout);
    for code in ["64", "78", "EX_CONFIG", "EX_USAGE"] {
        assert!(help.contains(code), "{help}");
    }
    let out = Command::new(DAEMON)
        .args(["check-config", "../deploy/config/filter-daemon.toml"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn replay_keeps_every_row() {
    let input = scratch("replay-in.csv");
    let output = scratch("replay-out.csv");
    let mut text = String::from(
        "stamp_ns,px_m,py_m,pz_m,vx_mps,vy_mps,vz_mps,roll_rad,pitch_rad,yaw_rad,tether_length_m,tether_tension_n,ax_nom_mps2,ay_nom_mps2,az_nom_mps2\n",
    );
    for i in 0..50 {
        text.push_str(&format!(
            "{i},{},0,5,0.2,0,0,0,0,0,10,0,3,0,0\n",
            8.0 + 0.07 * i as f64
        ));
    }
    text.push_str("50,nan,0,5,1,0,0,0,0,0,10,0,3,0,0\n51,x,y\n52,1,0,5,0,0,0,0,0,0,5,0,inf,0,0\n");
    std::fs::write(&input, text).unwrap();
    let out = Command::new(DAEMON)
        .args([
            "replay",
            "--input",
            input.to_str().unwrap(),
            "--output",
            output.to_str().unwrap(),
            "--config",
            "../deploy/config/filter-daemon.toml",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let result = std::fs::read_to_string(&output).unwrap();
    assert_eq!(result.lines().count(), 54, "header + 53 rows");
    assert_eq!(
        result.lines().filter(|l| l.contains(",fallback,")).count(),
        3
    );
}

#[test]
fn stats_reads_the_diagnostics_of_a_running_daemon() {
    let v = vehicle("stats");
    let _daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    for _ in 0..50 {
        c.filter(&hover_state(), &NominalCommand::default(), DEADLINE)
            .unwrap();
    }
    // An autopilot at 50 Hz: the daemon measures the period (sleeps only lengthen it).
    let mut last = c
        .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    for _ in 0..10 {
        std::thread::sleep(Duration::from_millis(20));
        last = c
            .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
            .unwrap();
    }
    assert!(last.command_period_s >= 0.020, "{last:?}");
    assert!(last.flags & command_flags::PERIOD_WIDENED != 0, "{last:?}");
    std::thread::sleep(Duration::from_millis(700));
    let out = Command::new(DAEMON)
        .args(["stats", "--vehicle", &v])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("ticks 61") && text.contains("tick"), "{text}");
    assert!(text.contains("beyond declared bounds 0"), "{text}");
    let period_ms: f64 = text
        .split("command period ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("no command period in {text}"));
    assert!(period_ms >= 20.0, "{text}");
}

#[test]
fn stats_json_round_trips_and_watch_refreshes() {
    let v = vehicle("statsjson");
    let _daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    let mut modified = 0;
    for i in 0..40 {
        // Every fourth command pushes outward from near the boundary: the filter modifies it.
        let (state, nominal) = if i % 4 == 0 {
            (
                VehicleState {
                    position_m: [12.0, 0.0, 2.0],
                    velocity_mps: [1.0, 0.0, 0.0],
                    ..hover_state()
                },
                NominalCommand {
                    accel_mps2: [4.0, 0.0, 0.0],
                    ..NominalCommand::default()
                },
            )
        } else {
            (hover_state(), NominalCommand::default())
        };
        let out = c.filter(&state, &nominal, DEADLINE).unwrap();
        modified += u64::from(out.status() == Some(CommandStatus::Modified));
    }
    assert!(modified > 0);
    std::thread::sleep(Duration::from_millis(700));
    let out = Command::new(DAEMON)
        .args(["stats", "--vehicle", &v, "--format", "json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stats: Vec<filter_daemon::stats::VehicleStats> =
        serde_json::from_slice(&out.stdout).expect("stats --format json parses");
    assert_eq!(stats.len(), 1);
    let s = &stats[0];
    assert_eq!(s.vehicle, v);
    assert_eq!(s.state, "running");
    // 40 answered commands (the ticks), then the watchdog's fallbacks while the client is
    // silent, which count as fallbacks but answer no command.
    let watchdog = s.fallback_by_reason.get("watchdog").copied().unwrap_or(0);
    assert!(watchdog > 0, "{s:?}");
    assert_eq!(s.ticks, 40, "{s:?}");
    assert_eq!(s.modified, modified);
    assert_eq!(
        s.passthrough + s.modified + s.fallback - watchdog,
        40,
        "{s:?}"
    );
    assert!(s.latency["solve"].p50_us > 0.0);
    // Serialising what was parsed gives the same JSON back.
    let again = serde_json::to_value(&stats).unwrap();
    let original: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(again, original);

    // A vehicle whose diagnostics service exists but says nothing, as a daemon that is
    // stopping or has died leaves it (or another test's daemon on this host, mid-shutdown).
    let silent = vehicle("statssilent");
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let names =
        client_sdk::ServiceNames::for_vehicle(&client_sdk::VehicleId::new(&silent).unwrap());
    let _silent_service = node
        .service_builder(&ServiceName::new(&names.diagnostics).unwrap())
        .publish_subscribe::<client_sdk::Diagnostics>()
        .open_or_create()
        .unwrap();
    // Asked for by name, the silent vehicle is an error that names it.
    let out = Command::new(DAEMON)
        .args(["stats", "--vehicle", &silent, "--timeout-ms", "300"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("no diagnostics from vehicle") && err.contains(&silent),
        "{err}"
    );

    // Without --vehicle it finds the vehicles, leaves the silent one out with a note on
    // stderr, and --watch prints one line per answering vehicle per refresh.
    let out = Command::new(DAEMON)
        .args([
            "stats",
            "--watch",
            "--period-s",
            "0.2",
            "--count",
            "3",
            "--timeout-ms",
            "1000",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains(&silent) && err.contains("left out"), "{err}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.matches("ticks/s").count(), 3, "{text}");
    assert!(
        text.lines().filter(|l| l.starts_with(&v)).count() >= 3,
        "{text}"
    );
    assert!(!text.contains(&silent), "{text}");
}

#[test]
fn record_then_replay_reproduces_the_live_answers() {
    let v = vehicle("record");
    let config = test_config(&v, "");
    let _daemon = DaemonProcess::start(&v, &[]);
    let output = scratch(&format!("{v}-ticks.csv"));
    let recorder = Command::new(DAEMON)
        .args([
            "record",
            "--vehicle",
            &v,
            "--count",
            "300",
            "--duration-s",
            "60",
        ])
        .arg("--output")
        .arg(&output)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500)); // the recorder subscribes
    let mut c = client(&v);
    let mut rng = Rng::new(11);
    let sampler = SafetyFilter::new(FilterConfig::default()).unwrap();
    let mut answers = Vec::new();
    for k in 0..300u64 {
        let mut s = envelope_state(&sampler, &mut rng);
        s.seq = k + 1;
        s.stamp_ns = monotonic_ns();
        let mut n = nominal_command(&mut rng);
        n.seq = k + 1;
        n.stamp_ns = s.stamp_ns;
        answers.push(c.filter(&s, &n, DEADLINE).unwrap());
        std::thread::sleep(Duration::from_micros(500));
    }
    let done = recorder.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&done.stdout);
    assert!(
        done.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert!(said.contains("recorded 300 ticks"), "{said}");
    let recorded = std::fs::read_to_string(&output).unwrap();
    assert_eq!(recorded.lines().count(), 301, "header + 300 ticks");
    // The recording holds what the client was answered.
    let header: Vec<&str> = recorded.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for (line, answer) in recorded.lines().skip(1).zip(&answers) {
        let f: Vec<&str> = line.split(',').collect();
        let ax: f64 = f[col("ax_mps2")].parse().unwrap();
        assert_eq!(ax.to_bits(), answer.accel_mps2[0].to_bits(), "{line}");
        assert_eq!(f[col("state_seq")], answer.state_seq.to_string());
    }
    // Replayed through the same configuration, offline: every answer, bit for bit.
    let replay_with = |config: &std::path::Path| {
        Command::new(DAEMON)
            .args(["replay", "--check", "--input"])
            .arg(&output)
            .arg("--output")
            .arg(scratch(&format!("{v}-replayed.csv")))
            .arg("--config")
            .arg(config)
            .output()
            .unwrap()
    };
    let out = replay_with(&config);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("300 of 300 reproduced bit for bit"), "{said}");
    // And --check does fail: with another configuration the answers differ.
    let other = scratch(&format!("{v}-other.toml"));
    std::fs::write(&other, "[filter.barrier]\nl-max-m = 11.0\n").unwrap();
    let out = replay_with(&other);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn logs_to_a_file_are_plain_text_and_name_the_configuration() {
    let v = vehicle("plainlog");
    let mut daemon = DaemonProcess::start(&v, &[]);
    daemon.signal(libc::SIGTERM);
    let status = daemon.wait_exit(Duration::from_secs(10));
    assert!(status.success());
    let log = daemon.log_text();
    assert!(!log.is_empty());
    // stderr is a file here, not a terminal: no ANSI escape anywhere.
    assert!(
        !log.contains('\u{1b}'),
        "ANSI escapes in a log file:\n{log}"
    );
    // The built-in vehicle is never flown silently: the log says which tether it enforces.
    assert!(
        log.contains("configuration loaded") && log.contains("l_max_m=13"),
        "{log}"
    );
}

#[test]
fn unwritable_histogram_log_is_reported_and_filtering_continues() {
    let v = vehicle("histlog");
    let daemon = DaemonProcess::start(&v, &["--histogram-log", "/nonexistent-dir/h.hlog"]);
    let mut c = client(&v);
    let cmd = c
        .filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(cmd.status(), Some(CommandStatus::Passthrough));
    assert!(
        daemon.log_text().contains("histogram log unwritable"),
        "{}",
        daemon.log_text()
    );
}

#[test]
fn histogram_log_is_written_in_interval_format() {
    let v = vehicle("histok");
    let path = scratch("ok.hlog");
    let mut daemon = DaemonProcess::start(&v, &["--histogram-log", path.to_str().unwrap()]);
    let mut c = client(&v);
    for _ in 0..100 {
        c.filter(&hover_state(), &NominalCommand::default(), DEADLINE)
            .unwrap();
    }
    std::thread::sleep(Duration::from_millis(800));
    daemon.signal(libc::SIGTERM);
    daemon.wait_exit(Duration::from_secs(10));
    let log = std::fs::read(&path).unwrap();
    let tags: Vec<String> =
        hdrhistogram::serialization::interval_log::IntervalLogIterator::new(&log)
            .filter_map(|e| match e {
                Ok(hdrhistogram::serialization::interval_log::LogEntry::Interval(h)) => {
                    h.tag().map(|t| t.as_str().to_owned())
                }
                _ => None,
            })
            .collect();
    assert!(tags.contains(&format!("{v}.tick")), "{tags:?}");
}

#[test]
fn systemd_readiness_and_watchdog_are_notified() {
    let v = vehicle("sdnotify");
    let sock_path = scratch("notify.sock");
    let _ = std::fs::remove_file(&sock_path);
    let sock = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let config = test_config(&v, "housekeeping-period-ms = 50.0");
    let mut child = Command::new(DAEMON)
        .args(["run", "--config", config.to_str().unwrap()])
        .env("NOTIFY_SOCKET", &sock_path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut seen = String::new();
    let mut buf = [0u8; 256];
    let start = Instant::now();
    while !(seen.contains("READY=1") && seen.contains("WATCHDOG=1"))
        && start.elapsed() < Duration::from_secs(10)
    {
        if let Ok(n) = sock.recv(&mut buf) {
            seen.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    }
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    assert!(child.wait().unwrap().success());
    assert!(
        seen.contains("READY=1") && seen.contains("WATCHDOG=1"),
        "got {seen:?}"
    );
}

#[test]
fn shared_memory_and_sockets_are_private_to_the_service_user() {
    use std::os::unix::fs::PermissionsExt;
    let v = vehicle("modes");
    let _daemon = DaemonProcess::start(&v, &[]);
    let mut checked = 0;
    for dir in [
        "/dev/shm",
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2/nodes",
    ] {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.starts_with("iox2_") {
                continue;
            }
            let Ok(meta) = e.metadata() else { continue }; // another test's file may vanish
            let mode = meta.permissions().mode() & 0o777;
            // The one exception, pinned by name: iceoryx2's global node-management segment is
            // shared by every user's nodes on the host and created 0666 (deploy/README.md).
            if name.ends_with(".global_mgmt") {
                assert_eq!(
                    mode, 0o666,
                    "{name}: iceoryx2 changed its global segment's mode to {mode:o}"
                );
                continue;
            }
            let limit = if meta.is_dir() { 0o750 } else { 0o600 };
            assert_eq!(
                mode & !limit,
                0,
                "{dir}/{name} has mode {mode:o}, more than {limit:o}"
            );
            checked += 1;
        }
    }
    assert!(
        checked >= 7,
        "the daemon's resources were found ({checked})"
    );
}

/// A restarted state stream (a new publisher) resets the vehicle's disturbance observer, even
/// with no gap in the stamps. The daemon judges ages by the stamps here, so that the test sets
/// every stamp itself: the second client continues 1 ms after the first one's last state.
#[test]
fn a_new_state_publisher_resets_the_observer() {
    let v = vehicle("obsreset");
    let _daemon = DaemonProcess::start(&v, &["--clock", "stamps"]);
    let t0 = 1_000_000_000u64;
    let stamped = |k: u64| {
        let stamp_ns = t0 + k * 1_000_000;
        (
            VehicleState {
                stamp_ns,
                ..hover_state()
            },
            NominalCommand {
                stamp_ns,
                ..NominalCommand::default()
            },
        )
    };
    let mut first = client(&v);
    let mut last = None;
    // 1.5 s of simulated flight: the observer's initial error decays below the flag.
    for k in 0..1500 {
        let (s, n) = stamped(k);
        last = Some(first.filter(&s, &n, DEADLINE).expect("answered"));
    }
    let last = last.unwrap();
    assert_eq!(
        last.flags & command_flags::OBSERVER_TRANSIENT,
        0,
        "{last:?}"
    );
    drop(first);
    let mut second = client(&v);
    let (s, n) = stamped(1500);
    let after = second.filter(&s, &n, DEADLINE).expect("answered");
    assert_ne!(
        after.flags & command_flags::OBSERVER_TRANSIENT,
        0,
        "{after:?}"
    );
    assert!(
        after.observer_error_mps2 > last.observer_error_mps2 + 1.0,
        "{after:?}"
    );
}

#[test]
fn a_hybrid_daemon_sleeps_with_exact_timer_slack() {
    // A normal thread's timed sleeps may end up to 50 µs late (its timer slack); the hybrid
    // wait's precise sleeps ask for none. Some thread of the daemon (the serving one) has 1 ns,
    // and an event-mode daemon leaves the default alone.
    let slacks = |pid: u32| -> Vec<u64> {
        std::fs::read_dir(format!("/proc/{pid}/task"))
            .unwrap()
            .filter_map(|t| {
                // /proc/<tid> serves any thread, though only /proc/<pid>/task lists them.
                let tid = t.ok()?.file_name();
                let path = Path::new("/proc").join(tid).join("timerslack_ns");
                std::fs::read_to_string(path).ok()?.trim().parse().ok()
            })
            .collect()
    };
    let v = vehicle("slack");
    let hybrid = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    c.filter(&hover_state(), &NominalCommand::default(), DEADLINE)
        .unwrap();
    let found = slacks(hybrid.0.pid());
    assert!(
        !found.is_empty(),
        "/proc/<pid>/task/*/timerslack_ns unreadable"
    );
    assert!(found.contains(&1), "{found:?}");
    drop(c);
    drop(hybrid);

    let v = vehicle("slackevent");
    let event = DaemonProcess::start_with(&v, &[], "[daemon.wait]\nmode = \"event\"");
    let found = slacks(event.0.pid());
    assert!(!found.is_empty() && !found.contains(&1), "{found:?}");
}

#[test]
fn the_state_age_limit_follows_the_measured_state_period() {
    // States every 40 ms (a 25 Hz telemetry), each 35 ms old when its command comes: older
    // than max-state-age-ms (20), within the 60 ms that 1.5 periods allow once the period is
    // measured. Older than that is still stale.
    let v = vehicle("stateperiod");
    let _daemon = DaemonProcess::start(&v, &[]);
    let mut c = client(&v);
    let aged = |age_ms: u64| VehicleState {
        stamp_ns: monotonic_ns() - age_ms * 1_000_000,
        ..hover_state()
    };
    let s0 = aged(35);
    let first = c.filter(&s0, &NominalCommand::default(), DEADLINE).unwrap();
    assert_eq!(
        first.reason(),
        Some(FallbackReason::StaleState),
        "no period yet"
    );
    let mut fresh = 0;
    // The daemon measures the period from the stamps, as a peak: a busy host that stretches
    // one 40 ms sleep stretches the limit with it, so the state that must be stale is older
    // than 1.5 times the widest interval these stamps had (75 ms when none was stretched).
    let mut last_stamp = s0.stamp_ns;
    let mut widest_ns = 0;
    for _ in 0..10 {
        std::thread::sleep(Duration::from_millis(40));
        let state = aged(35);
        widest_ns = widest_ns.max(state.stamp_ns.saturating_sub(last_stamp));
        last_stamp = state.stamp_ns;
        let cmd = c
            .filter(&state, &NominalCommand::default(), DEADLINE)
            .unwrap();
        fresh += usize::from(!cmd.is_fallback());
    }
    assert!(fresh >= 9, "{fresh} of 10 filtered");
    std::thread::sleep(Duration::from_millis(40));
    let too_old_ms = 75.max(widest_ns * 3 / 2 / 1_000_000 + 15);
    let cmd = c
        .filter(&aged(too_old_ms), &NominalCommand::default(), DEADLINE)
        .unwrap();
    assert_eq!(
        cmd.reason(),
        Some(FallbackReason::StaleState),
        "{too_old_ms} ms old, the widest interval {widest_ns} ns"
    );
}
