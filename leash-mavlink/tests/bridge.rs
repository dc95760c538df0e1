//! The bridge between a fake offboard application and a fake autopilot (both UDP sockets of
//! this test, speaking MAVLink 2 as PX4 SITL does) with a real daemon behind it: frames pass
//! through byte for byte, a setpoint pushing out of the tether sphere reaches the autopilot
//! as a braking acceleration setpoint, malformed input is dropped and counted, and without
//! the daemon the autopilot gets the failsafe and the application a STATUSTEXT.

use leash_mavlink::frame::{
    encode, position_and_velocity_ignored, split, velocity_and_acceleration_ignored,
};
use mavlink::MavHeader;
use mavlink::dialects::common::*;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn daemon_binary() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let bin = exe
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("filter-daemon");
    assert!(
        bin.exists(),
        "{} missing: cargo test --workspace builds it",
        bin.display()
    );
    bin
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

const AP: MavHeader = MavHeader {
    system_id: 1,
    component_id: 1,
    sequence: 0,
};
const APP: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

/// Everything that arrives within `within`, but for the bridge's own heartbeats and stream
/// requests (see `own_traffic`).
fn recv_all(sock: &UdpSocket, within: Duration) -> Vec<Vec<u8>> {
    recv_raw(sock, within)
        .into_iter()
        .filter(|d| !own_traffic(d))
        .collect()
}

fn recv_raw(sock: &UdpSocket, within: Duration) -> Vec<Vec<u8>> {
    let end = Instant::now() + within;
    let mut out = Vec::new();
    let mut buf = [0u8; 2048];
    while Instant::now() < end {
        if let Ok(n) = sock.recv(&mut buf) {
            out.push(buf[..n].to_vec());
        }
    }
    out
}

/// A datagram the bridge sends of its own accord: its heartbeat, or a stream request.
fn own_traffic(d: &[u8]) -> bool {
    split(d).unwrap().iter().all(|f| {
        f.header.component_id == leash_mavlink::bridge::BRIDGE_COMPONENT
            && matches!(
                f.message,
                Some(MavMessage::HEARTBEAT(_) | MavMessage::COMMAND_LONG(_))
            )
    })
}

/// The failsafe the bridge sends: zero velocity, position and acceleration ignored, so the
/// autopilot closes its own loop on it.
fn assert_hold(sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
    use PositionTargetTypemask as T;
    assert!(
        sp.type_mask
            .contains(T::POSITION_TARGET_TYPEMASK_X_IGNORE | T::POSITION_TARGET_TYPEMASK_AX_IGNORE)
            && !sp.type_mask.contains(T::POSITION_TARGET_TYPEMASK_VX_IGNORE)
            && !sp
                .type_mask
                .contains(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE),
        "a zero-velocity hold at a yaw: {sp:?}"
    );
    assert_eq!([sp.vx, sp.vy, sp.vz], [0.0; 3], "{sp:?}");
}

fn messages(datagrams: &[Vec<u8>]) -> Vec<MavMessage> {
    datagrams
        .iter()
        .flat_map(|d| {
            split(d)
                .unwrap()
                .into_iter()
                .filter_map(|f| f.message)
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The next state stamp, ms since boot: 20 ms after the last, as a 50 Hz stream (the bridge
/// refuses a state not newer than the last).
fn next_ms() -> u32 {
    static T: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(1000);
    T.fetch_add(20, std::sync::atomic::Ordering::Relaxed)
}

fn state_frames(n_m: f32, vn: f32) -> Vec<u8> {
    let mut d = encode(
        AP,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: next_ms(),
            x: n_m,
            z: -2.0,
            vx: vn,
            ..LOCAL_POSITION_NED_DATA::default()
        }),
    );
    d.extend(tether_frames(n_m + 0.5, 3.0));
    d
}

fn tether_frames(length_m: f32, tension_n: f32) -> Vec<u8> {
    tether_frames_from(AP, length_m, tension_n)
}

/// The tether's length and tension as two `NAMED_VALUE_FLOAT`s from `h`.
fn tether_frames_from(h: MavHeader, length_m: f32, tension_n: f32) -> Vec<u8> {
    let mut d = Vec::new();
    for (name, value) in [("TETH_LEN", length_m), ("TETH_TEN", tension_n)] {
        d.extend(encode(
            h,
            &MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                name: name.into(),
                value,
                ..NAMED_VALUE_FLOAT_DATA::default()
            }),
        ));
    }
    d
}

fn first_setpoint(datagrams: &[Vec<u8>]) -> Option<SET_POSITION_TARGET_LOCAL_NED_DATA> {
    messages(datagrams).into_iter().find_map(|m| match m {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s),
        _ => None,
    })
}

/// A daemon serving a fresh vehicle, and a bridge in front of it (with `extra` arguments)
/// between two sockets of the test, already introduced to it.
struct Rig {
    // Tests share the machine with each other, but the fuzz runs alone: its 10 000 frames
    // would starve the others' timing (a hold's 0.4 s) on two cores.
    _turn: Option<std::sync::RwLockReadGuard<'static, ()>>,
    daemon: Kill,
    _bridge: Kill,
    app: UdpSocket,
    ap: UdpSocket,
    log: PathBuf,
}

static TURNS: std::sync::RwLock<()> = std::sync::RwLock::new(());

impl Rig {
    fn start(tag: &str, extra: &[&str]) -> Self {
        let turn = TURNS.read().unwrap_or_else(|e| e.into_inner());
        Self {
            _turn: Some(turn),
            ..Self::start_alone(tag, extra)
        }
    }

    /// A rig for a test that holds `TURNS` for writing.
    fn start_alone(tag: &str, extra: &[&str]) -> Self {
        let vehicle = format!("mav{tag}{}", std::process::id());
        let dir = std::env::temp_dir().join(format!("leash-mavlink-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let config = dir.join("daemon.toml");
        std::fs::write(
            &config,
            format!(
                "[daemon]\nvehicles = [\"{vehicle}\"]\n[filter.solver]\ntime-limit-us = 1000000\n"
            ),
        )
        .unwrap();
        let daemon = Kill(
            Command::new(daemon_binary())
                .args(["run", "--config"])
                .arg(&config)
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
        let probe = client_sdk::Client::builder()
            .vehicle(&vehicle)
            .create()
            .unwrap();
        assert!(probe.wait_connected(Duration::from_secs(20)));
        drop(probe);
        // The bridge starts after the probe is gone: each topic admits one writer.
        let (app_port, ap_port) = (free_port(), free_port());
        let log = dir.join("bridge.log");
        let bridge = Kill(
            Command::new(env!("CARGO_BIN_EXE_leash-mavlink"))
                .args(["--vehicle", &vehicle, "--duration-s", "30"])
                // Single setpoints seconds apart: the outer loop's jerk limit (its own unit
                // test) would make each a ramp's first step.
                .args(["--outer-max-jerk-mps3", "1e6"])
                .args(["--app-listen", &format!("127.0.0.1:{app_port}")])
                .args(["--autopilot-listen", &format!("127.0.0.1:{ap_port}")])
                .args(extra)
                .stderr(std::fs::File::create(&log).unwrap())
                .spawn()
                .unwrap(),
        );
        // Frames sent before the bridge binds are lost: wait for it to say it serves (a fixed
        // 300 ms was too short for twelve rigs starting at once on two cores).
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        while !std::fs::read_to_string(&log).is_ok_and(|l| l.contains("leash-mavlink: serving")) {
            assert!(
                std::time::Instant::now() < deadline,
                "the bridge did not start: {:?}",
                std::fs::read_to_string(&log)
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        let app = UdpSocket::bind("127.0.0.1:0").unwrap();
        let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
        for s in [&app, &ap] {
            s.set_read_timeout(Some(Duration::from_millis(5))).unwrap();
        }
        app.connect(("127.0.0.1", app_port)).unwrap();
        ap.connect(("127.0.0.1", ap_port)).unwrap();
        Self {
            _turn: None,
            daemon,
            _bridge: bridge,
            app,
            ap,
            log,
        }
    }

    /// The application's heartbeat, so the bridge knows where it is.
    fn introduce_app(&self) {
        self.app
            .send(&encode(
                APP,
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            ))
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }

    /// The counters line the bridge printed last (it prints once a second).
    fn counters(&self) -> String {
        std::thread::sleep(Duration::from_millis(1100));
        let log = std::fs::read_to_string(&self.log).unwrap();
        // The last counters line (the first line says the bridge serves).
        log.lines()
            .rfind(|l| l.contains('='))
            .unwrap_or_default()
            .to_owned()
    }
}

fn outward_setpoint(target: u8) -> Vec<u8> {
    encode(APP, &outward_message(target))
}

fn outward_message(target: u8) -> MavMessage {
    use PositionTargetTypemask as T;
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        target_system: target,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: position_and_velocity_ignored() | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        afx: 4.0, // 4 m/s² north, outward
        ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
    })
}

#[test]
fn the_bridge_filters_setpoints_and_passes_everything_else() {
    let mut rig = Rig::start("main", &[]);
    let (app, ap) = (&rig.app, &rig.ap);

    // Both sides introduce themselves; the autopilot's heartbeat and state reach the app as sent.
    let hb = encode(AP, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    app.send(&encode(
        APP,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    ))
    .unwrap();
    std::thread::sleep(Duration::from_millis(50));
    ap.send(&hb).unwrap();
    // 11 m north of the winch, 2 m up, 1 m/s outward: close to the 13 m tether limit, inside
    // the braking curve (closer or faster, the daemon answers with its outside-envelope
    // fallback, which the bridge turns into a hold).
    let state = state_frames(11.0, 1.0);
    ap.send(&state).unwrap();
    let got = recv_all(app, Duration::from_millis(200));
    assert!(got.contains(&hb), "the heartbeat reaches the app unchanged");
    let joined: Vec<u8> = got.concat();
    assert!(
        joined.windows(state.len()).any(|w| w == state.as_slice()),
        "the state frames pass"
    );
    // The app's heartbeat reaches the autopilot now that the bridge knows where it is.
    let app_hb = encode(APP, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    app.send(&app_hb).unwrap();
    assert!(recv_all(ap, Duration::from_millis(200)).contains(&app_hb));

    // An outward acceleration setpoint comes out as a braking one, acceleration only. (The
    // autopilot streams its state; the bridge filters only with a state under 100 ms old.)
    ap.send(&state_frames(11.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let out = messages(&recv_all(ap, Duration::from_millis(300)));
    let sp = out
        .iter()
        .find_map(|m| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s.clone()),
            _ => None,
        })
        .expect("a setpoint reaches the autopilot");
    assert!(sp.afx < 0.0, "filtered: {sp:?}");
    use PositionTargetTypemask as T;
    assert!(
        sp.type_mask
            .contains(T::POSITION_TARGET_TYPEMASK_X_IGNORE | T::POSITION_TARGET_TYPEMASK_VX_IGNORE)
    );
    assert!(!sp.type_mask.contains(T::POSITION_TARGET_TYPEMASK_AX_IGNORE));
    assert!(!sp.type_mask.contains(T::POSITION_TARGET_TYPEMASK_FORCE_SET));

    // PARAM_REQUEST_LIST passes through byte for byte.
    let params = encode(
        APP,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    );
    app.send(&params).unwrap();
    assert!(recv_all(ap, Duration::from_millis(200)).contains(&params));

    // Malformed input of each kind is dropped: garbage, a bad checksum, a cut frame, and a
    // setpoint for another system.
    let mut bad_crc = params.clone();
    let last = bad_crc.len() - 1;
    bad_crc[last] ^= 0xFF;
    app.send(b"not mavlink at all").unwrap();
    app.send(&bad_crc).unwrap();
    app.send(&params[..params.len() - 3]).unwrap();
    app.send(&outward_setpoint(7)).unwrap();
    assert!(
        recv_all(ap, Duration::from_millis(300)).is_empty(),
        "nothing bad is forwarded"
    );

    // Without the daemon: the failsafe brake reaches the autopilot, a STATUSTEXT the app.
    let _ = rig.daemon.0.kill();
    let _ = rig.daemon.0.wait();
    ap.send(&state_frames(12.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let _ = recv_all(app, Duration::from_millis(50));
    app.send(&outward_setpoint(1)).unwrap();
    let out = messages(&recv_all(ap, Duration::from_millis(400)));
    let sp = out
        .iter()
        .find_map(|m| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s.clone()),
            _ => None,
        })
        .expect("the failsafe reaches the autopilot");
    assert_hold(&sp);
    let told = messages(&recv_all(app, Duration::from_millis(300)));
    assert!(
        told.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(_))),
        "{told:?}"
    );

    let counters = rig.counters();
    for want in [
        "filtered=1",
        "failsafe=1",
        "malformed=2",
        "bad_crc=1",
        "wrong_target=1",
    ] {
        assert!(counters.contains(want), "{want} in {counters}");
    }
}

fn counter(line: &str, name: &str) -> u64 {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(&format!("{name}=")))
        .unwrap_or_else(|| panic!("{name} in {line}"))
        .parse()
        .unwrap()
}

fn odometry(frame_id: MavFrame) -> Vec<u8> {
    odometry_reset(frame_id, 0)
}

/// An `ODOMETRY` with this `reset_counter`.
fn odometry_reset(frame_id: MavFrame, reset_counter: u8) -> Vec<u8> {
    // 11 m north of the winch, 2 m up, nose east, 1 m/s to the body's left: north, outward.
    let (s, c) = (std::f32::consts::FRAC_PI_4).sin_cos();
    encode(
        AP,
        &MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: u64::from(next_ms()) * 1000,
            x: 11.0,
            z: -2.0,
            q: [c, 0.0, 0.0, s],
            vy: -1.0,
            frame_id,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            reset_counter,
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_AUTOPILOT,
            quality: 100,
            ..ODOMETRY_DATA::default()
        }),
    )
}

fn debug_vect(length_m: f32, tension_n: f32) -> Vec<u8> {
    encode(
        AP,
        &MavMessage::DEBUG_VECT(DEBUG_VECT_DATA {
            name: "TETHER".into(),
            x: length_m,
            y: tension_n,
            ..DEBUG_VECT_DATA::default()
        }),
    )
}

#[test]
fn odometry_and_a_debug_vect_tether_are_filtered_stale_tether_fails_safe_and_floods_are_cut() {
    let rig = Rig::start(
        "odom",
        &["--tether-source", "debug-vect", "--max-rate-hz", "200"],
    );
    let (app, ap) = (&rig.app, &rig.ap);
    let hb = |h| encode(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    app.send(&hb(APP)).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    ap.send(&hb(AP)).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let _ = recv_all(app, Duration::from_millis(50));

    // ODOMETRY with a body-frame velocity and the tether as a DEBUG_VECT: filtered.
    let mut state = odometry(MavFrame::MAV_FRAME_LOCAL_NED);
    state.extend(debug_vect(11.5, 3.0));
    ap.send(&state).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let sp = first_setpoint(&recv_all(ap, Duration::from_millis(300))).expect("a setpoint");
    assert!(sp.afx < 0.0, "filtered into a brake: {sp:?}");

    // The tether station falls silent for longer than --max-tether-age-ms (500): a fresh
    // vehicle state alone is not enough, and the app is told why.
    std::thread::sleep(Duration::from_millis(600));
    let _ = recv_all(app, Duration::from_millis(20));
    ap.send(&odometry(MavFrame::MAV_FRAME_LOCAL_NED)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let sp = first_setpoint(&recv_all(ap, Duration::from_millis(300))).expect("the failsafe");
    assert_hold(&sp);
    let told = messages(&recv_all(app, Duration::from_millis(300)));
    assert!(
        told.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t)
            if t.text.to_str().unwrap_or("").contains("tether data stale"))),
        "{told:?}"
    );

    // An ODOMETRY pose in a frame the bridge cannot place is refused and counted.
    ap.send(&odometry(MavFrame::MAV_FRAME_LOCAL_FRD)).unwrap();
    // Another system's estimate on the link (a second vehicle, say) is forwarded, never used:
    // it would put this vehicle at the winch, where an outward push would pass unchanged.
    let foreign = MavHeader { system_id: 2, ..AP };
    let mut other = encode(
        foreign,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: next_ms(),
            z: -2.0,
            ..LOCAL_POSITION_NED_DATA::default()
        }),
    );
    other.extend(debug_vect(2.5, 0.0));
    ap.send(&other).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let sp = first_setpoint(&recv_all(ap, Duration::from_millis(300))).expect("a setpoint");
    assert_hold(&sp);

    // A flood from the app: 600 datagrams in well under a second against a limit of 200 per
    // second. Most are dropped and counted; what passes stays within the limit.
    let before = rig.counters();
    for _ in 0..600 {
        app.send(&hb(APP)).unwrap();
        std::thread::sleep(Duration::from_micros(200));
    }
    let passed = recv_all(ap, Duration::from_millis(200)).len() as u64;
    let after = rig.counters();
    let flood = counter(&after, "flood") - counter(&before, "flood");
    assert!(passed <= 400, "{passed} passed a 200/s limit within 1 s");
    assert!(flood >= 200, "{flood} counted as flood: {after}");
    assert_eq!(
        counter(&after, "to_autopilot") - counter(&before, "to_autopilot"),
        passed
    );
    // The bridge is still serving after the flood.
    app.send(&hb(APP)).unwrap();
    assert!(recv_all(ap, Duration::from_millis(200)).contains(&hb(APP)));
    let last = rig.counters();
    assert_eq!(counter(&last, "filtered"), 1, "{last}");
    assert_eq!(counter(&last, "failsafe"), 2, "{last}");
    assert_eq!(counter(&last, "unusable_state"), 1, "{last}");
    assert_eq!(counter(&last, "wrong_target"), 1, "{last}");
}

fn ardupilot_heartbeat(custom_mode: u32) -> Vec<u8> {
    encode(
        AP,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            ..HEARTBEAT_DATA::default()
        }),
    )
}

fn statustexts(datagrams: &[Vec<u8>]) -> Vec<String> {
    messages(datagrams)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_owned()),
            _ => None,
        })
        .collect()
}

/// A setpoint to the autopilot (1, 1) with `mask` and these fields, NED.
fn setpoint(mask: PositionTargetTypemask, p: [f32; 3], a: [f32; 3]) -> Vec<u8> {
    encode(
        APP,
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: mask,
            x: p[0],
            y: p[1],
            z: p[2],
            afx: a[0],
            afy: a[1],
            afz: a[2],
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        }),
    )
}

/// A fresh state at `n_m` north moving `vn` outward, then the app's 1 m/s² outward push: what
/// reaches the autopilot.
fn push(rig: &Rig, n_m: f32, vn: f32) -> Option<SET_POSITION_TARGET_LOCAL_NED_DATA> {
    use PositionTargetTypemask as T;
    let acc_only = position_and_velocity_ignored() | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    rig.ap.send(&state_frames(n_m, vn)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    rig.app
        .send(&setpoint(acc_only, [0.0; 3], [1.0, 0.0, 0.0]))
        .unwrap();
    first_setpoint(&recv_all(&rig.ap, Duration::from_millis(200)))
}

#[test]
fn ardupilot_modes_masks_force_streams_and_a_hold_that_ends() {
    let mut rig = Rig::start("ardupilot", &["--failsafe-hold-s", "0.4"]);
    let (app, ap) = (&rig.app, &rig.ap);
    rig.introduce_app();

    // ArduCopter in LOITER (5): the bridge asks for its state streams, and says once that the
    // guarantee does not hold in this mode, while it still filters.
    ap.send(&ardupilot_heartbeat(5)).unwrap();
    let raw = recv_raw(ap, Duration::from_millis(300));
    let asked: Vec<f32> = messages(&raw)
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                assert_eq!(c.param2, 20_000.0, "50 Hz");
                Some(c.param1)
            }
            _ => None,
        })
        .collect();
    assert!(asked.contains(&32.0) && asked.contains(&30.0), "{asked:?}");
    assert!(
        messages(&raw)
            .iter()
            .any(|m| matches!(m, MavMessage::HEARTBEAT(h)
            if h.mavtype == MavType::MAV_TYPE_ONBOARD_CONTROLLER)),
        "the bridge's own heartbeat"
    );
    let _ = recv_all(app, Duration::from_millis(20));
    use PositionTargetTypemask as T;
    let acc_only = position_and_velocity_ignored() | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    for _ in 0..2 {
        ap.send(&state_frames(5.0, 0.0)).unwrap();
        std::thread::sleep(Duration::from_millis(10));
        app.send(&setpoint(acc_only, [0.0; 3], [1.0, 0.0, 0.0]))
            .unwrap();
        assert!(first_setpoint(&recv_all(ap, Duration::from_millis(200))).is_some());
    }
    let told = statustexts(&recv_all(app, Duration::from_millis(200)));
    let warned = told.iter().filter(|t| t.contains("guarantee off")).count();
    assert_eq!(warned, 1, "told once: {told:?}");

    // In GUIDED (4) the warning stops.
    ap.send(&ardupilot_heartbeat(4)).unwrap();
    let sp = push(&rig, 5.0, 0.0).expect("filtered");
    assert!(
        (sp.afx - 1.0).abs() < 0.05,
        "an inward-safe push passes: {sp:?}"
    );

    // ArduPilot's masks: a position with only x ignored ignores the whole position group, so
    // the y position 6 m east is not flown; the same position with nothing ignored is.
    let vel_acc_ignored = T::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE;
    let fly = |mask| {
        ap.send(&state_frames(5.0, 0.0)).unwrap();
        std::thread::sleep(Duration::from_millis(10));
        app.send(&setpoint(mask, [5.0, 6.0, -2.0], [0.0; 3]))
            .unwrap();
        first_setpoint(&recv_all(ap, Duration::from_millis(200))).expect("a setpoint")
    };
    let x_ignored = fly(vel_acc_ignored | T::POSITION_TARGET_TYPEMASK_X_IGNORE);
    assert!(x_ignored.afy.abs() < 0.05, "{x_ignored:?}");
    let all = fly(vel_acc_ignored);
    assert!(all.afy > 1.0, "east toward the position: {all:?}");

    // At rest past the enforced sphere (12.95 m of 13, beyond the margin), the daemon falls
    // back outside its envelope; the bridge asks for a slow return along the gradient, not the
    // instantaneous maximum brake. ArduCopter (GUIDED_OPTIONS 48) does not close a velocity
    // setpoint, so the bridge closes it on the fresh estimate: kv·(−0.5 − 0) = −1 m/s² north.
    let back = push(&rig, 12.95, 0.0).expect("a setpoint");
    assert!(
        back.type_mask.contains(position_and_velocity_ignored()),
        "an acceleration: {back:?}"
    );
    let kv = leash_mavlink::convert::OuterLoop::default().kv as f32;
    assert!(
        (back.afx + 0.5 * kv).abs() < 0.05 && back.afy.abs() < 0.05,
        "toward a 0.5 m/s return: {back:?}"
    );
    // Moving outward at 1 m/s there, the same hold brakes harder: it is closed on the state.
    let brake = push(&rig, 12.95, 1.0).expect("a setpoint");
    assert!(
        (brake.afx + 1.5 * kv).abs() < 0.05,
        "kv·(−0.5 − 1): {brake:?}"
    );

    // FORCE is refused with a reason, and nothing reaches the autopilot.
    app.send(&setpoint(
        acc_only | T::POSITION_TARGET_TYPEMASK_FORCE_SET,
        [0.0; 3],
        [1.0, 0.0, 0.0],
    ))
    .unwrap();
    assert!(first_setpoint(&recv_all(ap, Duration::from_millis(200))).is_none());
    let told = statustexts(&recv_all(app, Duration::from_millis(1100)));
    assert!(told.iter().any(|t| t.contains("FORCE")), "{told:?}");

    // The app may not slow the state stream: refused, with a DENIED ack.
    let slow = encode(
        APP,
        &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 32.0,
            param2: 1e6,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: 1,
            target_component: 1,
            ..COMMAND_LONG_DATA::default()
        }),
    );
    app.send(&slow).unwrap();
    assert!(!recv_all(ap, Duration::from_millis(200)).contains(&slow));
    let back = messages(&recv_all(app, Duration::from_millis(200)));
    assert!(
        back.iter().any(|m| matches!(m, MavMessage::COMMAND_ACK(a)
            if a.result == MavResult::MAV_RESULT_DENIED)),
        "{back:?}"
    );

    // Back inside, filtered again (which also ends the failsafe streak of the return).
    let sp = push(&rig, 5.0, 0.0).expect("filtered");
    assert!((sp.afx - 1.0).abs() < 0.05, "{sp:?}");

    // A state older than --max-state-age-ms (100) at the start of a failing streak: no
    // acceleration from a velocity that old, and no velocity "hold" ArduCopter would not
    // close either; silence at once, and GUID_TIMEOUT stops the vehicle.
    let silent_before = counter(&rig.counters(), "silent");
    std::thread::sleep(Duration::from_millis(150));
    app.send(&setpoint(acc_only, [0.0; 3], [1.0, 0.0, 0.0]))
        .unwrap();
    assert!(
        first_setpoint(&recv_all(ap, Duration::from_millis(200))).is_none(),
        "nothing from a stale state"
    );
    assert_eq!(
        counter(&rig.counters(), "silent"),
        silent_before + 1,
        "{}",
        rig.counters()
    );
    // Fresh again: filtered, which ends the streak.
    let sp = push(&rig, 5.0, 0.0).expect("filtered");
    assert!((sp.afx - 1.0).abs() < 0.05, "{sp:?}");

    // Without the daemon: the hold (here at rest: no acceleration), then, past
    // --failsafe-hold-s, silence so that the autopilot's own failsafe takes over.
    let _ = rig.daemon.0.kill();
    let _ = rig.daemon.0.wait();
    let mut holds = 0;
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(1000) {
        ap.send(&state_frames(5.0, 0.0)).unwrap();
        app.send(&setpoint(acc_only, [0.0; 3], [1.0, 0.0, 0.0]))
            .unwrap();
        if let Some(sp) = first_setpoint(&recv_all(ap, Duration::from_millis(40))) {
            assert!(
                sp.type_mask.contains(position_and_velocity_ignored())
                    && [sp.afx, sp.afy, sp.afz] == [0.0; 3],
                "a hold at rest: {sp:?}"
            );
            assert!(
                start.elapsed() < Duration::from_millis(600),
                "silent after the hold"
            );
            holds += 1;
        }
    }
    assert!(holds >= 3, "{holds} holds");
    let counters = rig.counters();
    assert!(counter(&counters, "silent") >= 5, "{counters}");
    assert_eq!(counter(&counters, "refused"), 2, "{counters}");
    assert!(counter(&counters, "fallback_hold") >= 1, "{counters}");
    assert!(counter(&counters, "unguarded_mode") >= 2, "{counters}");
}

/// Ways to move a vehicle that PX4 or ArduPilot fly, written down here apart from the bridge's
/// table (`policy.rs`): none may reach the autopilot unchanged.
const MOVING_MESSAGES: [&str; 19] = [
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_ATTITUDE_TARGET",
    "SET_ACTUATOR_CONTROL_TARGET",
    "MANUAL_CONTROL",
    "MANUAL_SETPOINT",
    "RC_CHANNELS_OVERRIDE",
    "MISSION_ITEM",
    "MISSION_ITEM_INT",
    "MISSION_COUNT",
    "MISSION_SET_CURRENT",
    "PARAM_SET",
    "PARAM_EXT_SET",
    "SET_GPS_GLOBAL_ORIGIN",
    "SET_HOME_POSITION",
    "FOLLOW_TARGET",
    "VISION_POSITION_ESTIMATE",
    "ODOMETRY",
    "GPS_INPUT",
];
const MOVING_COMMANDS: [MavCmd; 10] = [
    MavCmd::MAV_CMD_DO_REPOSITION,
    MavCmd::MAV_CMD_NAV_WAYPOINT,
    MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MavCmd::MAV_CMD_MISSION_START,
    MavCmd::MAV_CMD_DO_SET_HOME,
    MavCmd::MAV_CMD_DO_MOTOR_TEST,
    MavCmd::MAV_CMD_DO_ORBIT,
    MavCmd::MAV_CMD_DO_SET_SERVO,
    MavCmd::MAV_CMD_DO_WINCH,
    MavCmd::MAV_CMD_NAV_VTOL_TAKEOFF,
];

/// Whether `m`, had it reached the autopilot unchanged, would be a way around the filter
/// (judged here, not by the bridge's table): a moving message, a moving command, a takeoff
/// above the bridge's 5 m, a forced disarm, a landing or loiter at a point, or a mode other than
/// ArduCopter's GUIDED, LAND, BRAKE and LOITER.
#[allow(deprecated)]
fn gets_around(m: &MavMessage) -> bool {
    use mavlink::Message;
    let given = |x: f32| x.is_finite() && x != 0.0;
    let command = |cmd: MavCmd, p: [f32; 7]| {
        MOVING_COMMANDS.contains(&cmd)
            || (cmd == MavCmd::MAV_CMD_NAV_TAKEOFF && (p[6].is_nan() || p[6] > 5.0))
            || (cmd == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && p[0] == 0.0 && p[1] == 21196.0)
            || ([MavCmd::MAV_CMD_NAV_LAND, MavCmd::MAV_CMD_NAV_LOITER_UNLIM].contains(&cmd)
                && (given(p[4]) || given(p[5])))
            || (cmd == MavCmd::MAV_CMD_DO_SET_MODE && ![4.0, 9.0, 17.0, 5.0].contains(&p[1]))
    };
    match m {
        MavMessage::COMMAND_LONG(c) => command(
            c.command,
            [
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ],
        ),
        MavMessage::COMMAND_INT(c) => command(
            c.command,
            [c.param1, c.param2, c.param3, c.param4]
                .into_iter()
                .chain([c.x, c.y].map(|v| if v == i32::MAX { 0.0 } else { v as f32 }))
                .chain([c.z])
                .collect::<Vec<_>>()
                .try_into()
                .unwrap(),
        ),
        MavMessage::SET_MODE(s) => ![4, 9, 17, 5].contains(&s.custom_mode),
        _ => MOVING_MESSAGES.contains(&m.message_name()),
    }
}

/// xorshift64*: the fuzz's frames are the same on every run.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// A random frame that parses as a message of the common dialect: a random id's payload of
/// random length with random bytes, or a command, a mode change or a setpoint with random
/// fields (random bytes rarely make a valid command).
fn random_frame(rng: &mut Rng, ids: &[u32], seq: u8) -> (Vec<u8>, MavMessage) {
    use mavlink::Message;
    loop {
        let m = match rng.below(4) {
            0 => {
                let cmd = loop {
                    let c: Option<MavCmd> = num_traits::FromPrimitive::from_u64(rng.below(50_000));
                    if let Some(c) = c {
                        break c;
                    }
                };
                let mut p = [0f32; 7];
                for x in p.iter_mut() {
                    *x = [0.0, 1.0, 4.0, 9.0, 21196.0, -3.0, 100.0][rng.below(7) as usize];
                }
                MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    target_system: 1,
                    target_component: 1,
                    command: cmd,
                    param1: p[0],
                    param2: p[1],
                    param3: p[2],
                    param5: p[4],
                    param6: p[5],
                    param7: p[6],
                    ..COMMAND_LONG_DATA::default()
                })
            }
            _ => {
                let id = ids[rng.below(ids.len() as u64) as usize];
                let len = 1 + rng.below(64) as usize;
                let payload: Vec<u8> = (0..len)
                    .map(|_| {
                        if rng.below(3) == 0 {
                            rng.next() as u8
                        } else {
                            0
                        }
                    })
                    .collect();
                match MavMessage::parse(mavlink::MavlinkVersion::V2, id, &payload) {
                    Ok(m) => m,
                    Err(_) => continue,
                }
            }
        };
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(
            &mut bytes,
            MavHeader {
                sequence: seq,
                ..APP
            },
            &m,
        )
        .unwrap();
        return (bytes, m);
    }
}

/// Deny by default, by what reaches the autopilot: every message of the common dialect sent
/// once with its default fields, then 10 000 random well-formed frames. Nothing that gets
/// around the filter reaches the autopilot unchanged, what does reach it is what the table
/// passes, the bridge keeps serving, and a setpoint after it all is still filtered.
#[test]
fn nothing_that_moves_the_vehicle_gets_around_the_bridge() {
    use leash_mavlink::policy::{self, Class};
    use mavlink::Message;
    let _alone = TURNS.write().unwrap_or_else(|e| e.into_inner());
    let rig = Rig::start_alone("deny", &["--max-rate-hz", "1000000"]);
    let (app, ap) = (&rig.app, &rig.ap);
    rig.introduce_app();
    ap.send(&ardupilot_heartbeat(4)).unwrap(); // GUIDED
    let _ = recv_all(ap, Duration::from_millis(200));

    // What the autopilot receives, read on a thread while the app sends.
    let reader = ap.try_clone().unwrap();
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop = done.clone();
    let received = std::thread::spawn(move || {
        let mut out = Vec::new();
        let mut buf = [0u8; 2048];
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            if let Ok(n) = reader.recv(&mut buf) {
                out.push(buf[..n].to_vec());
            }
        }
        out
    });

    let ids: Vec<u32> = policy::all_messages().iter().map(|(id, _)| *id).collect();
    let mut sent: Vec<(Vec<u8>, MavMessage)> = Vec::new();
    for (i, &id) in ids.iter().enumerate() {
        let mut m = MavMessage::default_message_from_id(id).unwrap();
        if let Some(t) = m.target_system_id_mut() {
            *t = 1;
        }
        if let Some(t) = m.target_component_id_mut() {
            *t = 1;
        }
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(
            &mut bytes,
            MavHeader {
                sequence: i as u8,
                ..APP
            },
            &m,
        )
        .unwrap();
        app.send(&bytes).unwrap();
        sent.push((bytes, m));
        std::thread::sleep(Duration::from_micros(300));
    }
    let mut rng = Rng(0x0001_ea54_2026);
    for i in 0..10_000u32 {
        let (bytes, m) = random_frame(&mut rng, &ids, i as u8);
        app.send(&bytes).unwrap();
        sent.push((bytes, m));
        std::thread::sleep(Duration::from_micros(300));
    }
    std::thread::sleep(Duration::from_millis(300));

    // Still serving: a setpoint pushing outward at the sphere comes out as a brake.
    let sp = push(&rig, 11.0, 1.0);
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let got = received.join().unwrap();
    let sp = sp
        .or_else(|| first_setpoint(&got))
        .expect("still filtering");
    assert!(sp.afx < 0.0, "filtered into a brake: {sp:?}");

    let forwarded: std::collections::HashSet<&[u8]> = got
        .iter()
        .flat_map(|d| split(d).map(|fs| fs.iter().map(|f| f.bytes).collect::<Vec<_>>()))
        .flatten()
        .collect();
    let (mut passed, mut kinds) = (0, std::collections::BTreeSet::new());
    for (bytes, m) in &sent {
        if !forwarded.contains(bytes.as_slice()) {
            continue;
        }
        passed += 1;
        kinds.insert(m.message_name());
        assert!(!gets_around(m), "reached the autopilot unchanged: {m:?}");
        let class = policy::message(m.message_name()).class;
        assert!(
            matches!(class, Class::Passes | Class::Checked),
            "{} is {class:?} in the table and reached the autopilot",
            m.message_name()
        );
    }
    // Deny by default is not deny everything: the reads and the heartbeat went through.
    for name in [
        "HEARTBEAT",
        "PARAM_REQUEST_LIST",
        "COMMAND_LONG",
        "TIMESYNC",
    ] {
        assert!(kinds.contains(name), "{name} passed: {kinds:?}");
    }
    let counters = rig.counters();
    eprintln!(
        "{passed} of {} frames passed unchanged; {counters}",
        sent.len()
    );
    assert!(
        counter(&counters, "refused") > 5_000,
        "the rest was refused and counted: {counters}"
    );
}

/// A body-frame setpoint is read at the vehicle's heading and filtered like a local one: at
/// 11 m north, heading east, a 1 m/s² push to the body's left (north, outward) comes out as a
/// brake, in `LOCAL_NED`.
#[test]
#[allow(deprecated)]
fn a_body_frame_push_is_turned_by_the_heading_and_filtered() {
    use PositionTargetTypemask as T;
    let rig = Rig::start("body", &[]);
    rig.introduce_app();
    let attitude = encode(
        AP,
        &MavMessage::ATTITUDE(ATTITUDE_DATA {
            yaw: std::f32::consts::FRAC_PI_2,
            ..ATTITUDE_DATA::default()
        }),
    );
    let mut state = state_frames(11.0, 1.0);
    state.extend(attitude);
    rig.ap.send(&state).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    let acc_only = position_and_velocity_ignored() | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    let body = encode(
        APP,
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_BODY_NED,
            type_mask: acc_only,
            afy: -1.0, // the body's left: north when heading east
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        }),
    );
    rig.app.send(&body).unwrap();
    let sp = first_setpoint(&recv_all(&rig.ap, Duration::from_millis(300))).expect("a setpoint");
    assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED, "{sp:?}");
    assert!(sp.afx < 0.0, "an outward push braked: {sp:?}");
    assert!(sp.afy.abs() < 0.5, "not read as an eastward push: {sp:?}");
}

/// A global setpoint is read about the autopilot's origin and filtered: the bridge asks for
/// `GPS_GLOBAL_ORIGIN`, and a position 30 m north of it, sent while the vehicle is at 11 m
/// moving outward, comes out as a brake in `LOCAL_NED`; before the origin is known it is
/// refused, never forwarded.
#[test]
fn a_global_setpoint_is_read_about_the_origin_and_filtered() {
    use PositionTargetTypemask as T;
    let rig = Rig::start("global", &[]);
    rig.introduce_app();
    rig.ap.send(&ardupilot_heartbeat(4)).unwrap();
    let asked = messages(&recv_raw(&rig.ap, Duration::from_millis(300)));
    assert!(
        asked.iter().any(|m| matches!(m, MavMessage::COMMAND_LONG(c)
            if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && c.param1 == 49.0)),
        "the origin is asked for: {asked:?}"
    );
    let (lat0, lon0) = (473_977_418, 85_455_938);
    let global = encode(
        APP,
        &MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL,
            type_mask: velocity_and_acceleration_ignored()
                | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            lat_int: lat0 + 2698, // 30 m north
            lon_int: lon0,
            alt: 502.0, // 2 m above the origin
            ..SET_POSITION_TARGET_GLOBAL_INT_DATA::default()
        }),
    );
    rig.ap.send(&state_frames(11.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    rig.app.send(&global).unwrap();
    let before = recv_all(&rig.ap, Duration::from_millis(300));
    assert!(
        !before.contains(&global) && first_setpoint(&before).is_none(),
        "without the origin: refused"
    );
    let origin = origin_frame(lat0, lon0);
    rig.ap.send(&origin).unwrap();
    rig.ap.send(&state_frames(11.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    rig.app.send(&global).unwrap();
    let after = recv_all(&rig.ap, Duration::from_millis(300));
    assert!(!after.contains(&global), "never forwarded unchanged");
    let sp = first_setpoint(&after).expect("a filtered setpoint");
    assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED, "{sp:?}");
    assert!(
        sp.afx < 0.0,
        "the pull 19 m past the vehicle braked: {sp:?}"
    );
}

/// `DO_REPOSITION` becomes a go-to the bridge flies through the filter: accepted in GUIDED,
/// and at each new state the autopilot gets a filtered setpoint toward the point (a brake, at
/// 11 m moving outward toward a point 30 m out); refused with `DENIED` in another mode.
#[test]
fn a_reposition_is_flown_as_a_filtered_stream() {
    let rig = Rig::start("goto", &[]);
    rig.introduce_app();
    let (lat0, lon0) = (473_977_418, 85_455_938);
    let origin = origin_frame(lat0, lon0);
    let reposition = encode(
        APP,
        &MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            target_system: 1,
            target_component: 1,
            command: MavCmd::MAV_CMD_DO_REPOSITION,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            param1: -1.0,
            param4: f32::NAN,
            x: lat0 + 2698, // 30 m north
            y: lon0,
            z: 502.0,
            ..COMMAND_INT_DATA::default()
        }),
    );
    let acks = |datagrams: &[Vec<u8>]| -> Vec<MavResult> {
        messages(datagrams)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_REPOSITION => {
                    Some(a.result)
                }
                _ => None,
            })
            .collect()
    };
    // LOITER: not a mode the filter covers.
    rig.ap.send(&ardupilot_heartbeat(5)).unwrap();
    rig.ap.send(&origin).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let _ = recv_all(&rig.app, Duration::from_millis(100));
    rig.app.send(&reposition).unwrap();
    assert_eq!(
        acks(&recv_all(&rig.app, Duration::from_millis(300))),
        [MavResult::MAV_RESULT_DENIED]
    );
    // GUIDED: accepted, and flown at the next states without the app sending a setpoint.
    rig.ap.send(&ardupilot_heartbeat(4)).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let _ = recv_all(&rig.app, Duration::from_millis(100));
    rig.app.send(&reposition).unwrap();
    assert_eq!(
        acks(&recv_all(&rig.app, Duration::from_millis(300))),
        [MavResult::MAV_RESULT_ACCEPTED]
    );
    let _ = recv_all(&rig.ap, Duration::from_millis(100));
    rig.ap.send(&state_frames(11.0, 1.0)).unwrap();
    let out = recv_all(&rig.ap, Duration::from_millis(300));
    assert!(!out.contains(&reposition), "never forwarded");
    let sp = first_setpoint(&out).expect("the go-to's filtered setpoint");
    assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED, "{sp:?}");
    assert!(sp.afx < 0.0, "braked short of the sphere: {sp:?}");
    // Well inside, it pulls toward the point.
    rig.ap.send(&state_frames(3.0, 0.0)).unwrap();
    let sp = first_setpoint(&recv_all(&rig.ap, Duration::from_millis(300))).expect("a setpoint");
    assert!(sp.afx > 0.5, "toward the point: {sp:?}");
}

/// The autopilot's `GPS_GLOBAL_ORIGIN` at this latitude and longitude (degE7), 500 m above
/// mean sea level.
fn origin_frame(lat0: i32, lon0: i32) -> Vec<u8> {
    encode(
        AP,
        &MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: lat0,
            longitude: lon0,
            altitude: 500_000,
            ..GPS_GLOBAL_ORIGIN_DATA::default()
        }),
    )
}

/// The vehicle `n_m` north of the local origin (2 m up, 1 m/s north), stamped at `t_ms`, and
/// the tether at 11.5 m.
fn state_at(n_m: f32, t_ms: u32) -> Vec<u8> {
    let mut d = encode(
        AP,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            x: n_m,
            z: -2.0,
            vx: 1.0,
            ..LOCAL_POSITION_NED_DATA::default()
        }),
    );
    d.extend(tether_frames(11.5, 3.0));
    d
}

/// Sends `state` from the autopilot, then an outward push from the application: the answer
/// that reaches the autopilot, and what the application was told after it.
fn push_with(rig: &Rig, state: &[u8]) -> (SET_POSITION_TARGET_LOCAL_NED_DATA, Vec<Vec<u8>>) {
    let _ = recv_all(&rig.app, Duration::from_millis(5));
    rig.ap.send(state).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    rig.app.send(&outward_setpoint(1)).unwrap();
    let out = recv_all(&rig.ap, Duration::from_millis(200));
    (
        first_setpoint(&out).expect("an answer"),
        recv_all(&rig.app, Duration::from_millis(100)),
    )
}

fn heartbeat(h: MavHeader) -> Vec<u8> {
    encode(h, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()))
}

/// A socket of the test on the autopilot's side, beside the autopilot's own.
fn beside(rig: &Rig) -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.connect(rig.ap.peer_addr().unwrap()).unwrap();
    s
}

fn texts_contain(datagrams: &[Vec<u8>], what: &str) -> bool {
    statustexts(datagrams).iter().any(|t| t.contains(what))
}

#[test]
fn a_spoofed_autopilot_or_tether_station_is_dropped_and_counted() {
    let rig = Rig::start("spoof", &["--tether-station", "2/35"]);
    let (app, ap) = (&rig.app, &rig.ap);
    let (station, spoof) = (beside(&rig), beside(&rig));
    let station_id = MavHeader {
        system_id: 2,
        component_id: 35,
        sequence: 0,
    };
    let station_tether = |length_m: f32| tether_frames_from(station_id, length_m, 3.0);
    rig.introduce_app();
    ap.send(&heartbeat(AP)).unwrap(); // the autopilot is heard from its address first
    station.send(&station_tether(11.5)).unwrap(); // and the station from its own
    std::thread::sleep(Duration::from_millis(20));

    // The autopilot's state, 11 m out at 1 m/s (its own tether values, from 1/1, are not the
    // station's: counted, never used), then the autopilot's ids from another address putting
    // the vehicle at the winch, where an outward push would pass unchanged.
    ap.send(&state_frames(11.0, 1.0)).unwrap();
    let fake = encode(
        AP,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: next_ms(),
            z: -2.0,
            ..LOCAL_POSITION_NED_DATA::default()
        }),
    );
    spoof.send(&fake).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let sp = first_setpoint(&recv_all(ap, Duration::from_millis(300))).expect("a setpoint");
    assert!(sp.afx < 0.0, "filtered from the autopilot's state: {sp:?}");
    let _ = recv_all(app, Duration::from_millis(50));
    spoof.send(&fake).unwrap();
    let seen = recv_all(app, Duration::from_millis(100));
    assert!(!seen.contains(&fake), "a spoofed frame is not forwarded");

    // The station's ids from another address: its values are dropped, so once the station has
    // been silent past --max-tether-age-ms (500) the bridge holds.
    std::thread::sleep(Duration::from_millis(600));
    beside(&rig).send(&station_tether(11.5)).unwrap();
    ap.send(&state_frames(11.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let sp = first_setpoint(&recv_all(ap, Duration::from_millis(300))).expect("the hold");
    assert_hold(&sp);
    // The real station again: filtered.
    station.send(&station_tether(11.5)).unwrap();
    ap.send(&state_frames(11.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let sp = first_setpoint(&recv_all(ap, Duration::from_millis(300))).expect("a setpoint");
    assert!(sp.afx < 0.0, "{sp:?}\n{}", rig.counters());

    let c = rig.counters();
    // Three states carried 1/1's tether values (2 each), the spoofed autopilot sent twice, the
    // spoofed station once (2 values).
    assert_eq!(counter(&c, "spoofed"), 3 * 2 + 2 + 2, "{c}");
    assert_eq!(counter(&c, "filtered"), 2, "{c}");
}

#[test]
fn an_origin_change_or_an_estimator_reset_holds_until_the_frame_is_known_again() {
    let rig = Rig::start("frame", &[]);
    let (app, ap) = (&rig.app, &rig.ap);
    rig.introduce_app();
    ap.send(&heartbeat(AP)).unwrap();
    let (lat0, lon0) = (473_977_418, 85_455_938);
    ap.send(&origin_frame(lat0, lon0)).unwrap();
    let push = |n_m: f32| push_with(&rig, &state_at(n_m, next_ms()));
    let (sp, _) = push(11.0);
    assert!(sp.afx < 0.0, "filtered: {sp:?}");

    // The origin moves 20 m north (degE7 of latitude: 1.11 cm). The winch stays where it is on
    // the ground, now 20 m south of the new origin; the vehicle is held, and told why.
    let north_20m = (20.0f64 / 6_371_000.0).to_degrees() * 1e7;
    ap.send(&origin_frame(lat0 + north_20m.round() as i32, lon0))
        .unwrap();
    let (sp, told) = push(-9.0);
    assert_hold(&sp);
    assert!(
        texts_contain(&told, "local origin changed"),
        "{:?}",
        statustexts(&told)
    );
    // After half a second and three states in the new frame it filters again, about the
    // winch's new place: 9 m south of the new origin is 11 m north of the winch, so the outward
    // push is braked (read about the old place it would be 9 m south, and pass).
    for _ in 0..4 {
        ap.send(&state_at(-9.0, next_ms())).unwrap();
        std::thread::sleep(Duration::from_millis(150));
    }
    let (sp, _) = push(-9.0);
    assert!(sp.afx < 0.0, "filtered about the winch's new place: {sp:?}");

    // An estimator reset (ODOMETRY's reset_counter): held, then filtered again.
    let odometry_at = |reset: u8| {
        let mut d = odometry_reset(MavFrame::MAV_FRAME_LOCAL_NED, reset);
        d.extend(tether_frames(11.5, 3.0));
        d
    };
    let odometry_push = |reset: u8| push_with(&rig, &odometry_at(reset));
    // ODOMETRY's x is 11 m north of the local origin: 31 m from the winch, outside. First
    // without a reset (the daemon's outside-envelope answer is a hold too), so move the origin
    // back to the winch first.
    ap.send(&origin_frame(lat0, lon0)).unwrap();
    for _ in 0..4 {
        ap.send(&odometry_at(0)).unwrap();
        std::thread::sleep(Duration::from_millis(150));
    }
    let (sp, _) = odometry_push(0);
    assert!(sp.afx < 0.0, "filtered: {sp:?}");
    let (sp, told) = odometry_push(1);
    assert_hold(&sp);
    assert!(
        texts_contain(&told, "estimator reset"),
        "{:?}",
        statustexts(&told)
    );

    // A state older than the last is refused and counted.
    let t = next_ms();
    ap.send(&state_at(11.0, t)).unwrap();
    ap.send(&state_at(0.0, t - 1)).unwrap();

    // Five setpoints in one datagram make one daemon call: the last is flown.
    for _ in 0..4 {
        ap.send(&odometry_at(1)).unwrap();
        std::thread::sleep(Duration::from_millis(150));
    }
    ap.send(&odometry_at(1)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    let five: Vec<u8> = (0..5).flat_map(|_| outward_setpoint(1)).collect();
    app.send(&five).unwrap();
    let out = messages(&recv_all(ap, Duration::from_millis(300)));
    let setpoints: Vec<_> = out
        .iter()
        .filter_map(|m| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s),
            _ => None,
        })
        .collect();
    assert_eq!(setpoints.len(), 1, "{setpoints:?}");
    assert!(setpoints[0].afx < 0.0, "{:?}", setpoints[0]);

    let c = rig.counters();
    assert_eq!(
        counter(&c, "frame_changes"),
        3,
        "two origin changes, one reset: {c}"
    );
    assert_eq!(counter(&c, "out_of_order"), 1, "{c}");
    assert_eq!(counter(&c, "coalesced"), 4, "{c}");
}

#[test]
fn a_global_winch_waits_for_the_origin() {
    // The winch 11 m south of the origin at its height.
    let (lat0, lon0): (f64, f64) = (47.397_741_8, 8.545_593_8);
    let winch = format!("{},{lon0},500", lat0 - (11.0f64 / 6_371_000.0).to_degrees());
    let rig = Rig::start("wglobal", &["--winch-global", &winch]);
    let ap = &rig.ap;
    rig.introduce_app();
    ap.send(&heartbeat(AP)).unwrap();
    let push = |n_m: f32| push_with(&rig, &state_at(n_m, next_ms()));
    // No origin yet: held, and told why.
    let (sp, told) = push(0.0);
    assert_hold(&sp);
    assert!(
        texts_contain(&told, "no GPS_GLOBAL_ORIGIN"),
        "{:?}",
        statustexts(&told)
    );
    // With it, the vehicle at the origin is 11 m north of the winch: braked.
    ap.send(&origin_frame(
        (lat0 * 1e7).round() as i32,
        (lon0 * 1e7).round() as i32,
    ))
    .unwrap();
    let (sp, told) = push(0.0);
    assert!(
        sp.afx < 0.0,
        "filtered about the placed winch: {sp:?} {:?} {}",
        statustexts(&told),
        rig.counters()
    );
}

#[test]
fn a_signed_link_is_checked_and_signed_end_to_end() {
    use leash_mavlink::frame::Signer;
    let key = [7u8; 32];
    let path = std::env::temp_dir().join(format!("leash-mavlink-key-{}", std::process::id()));
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::write(&path, format!("{hex}\n")).unwrap();
    let rig = Rig::start("signed", &["--signing-key-file", path.to_str().unwrap()]);
    let (app, ap) = (&rig.app, &rig.ap);
    let (signed, check) = (Signer::new(key, 1), Signer::new(key, 9));
    let hb = || MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    app.send(&signed.encode(APP, &hb())).unwrap();
    ap.send(&heartbeat(AP)).unwrap(); // the autopilot's unsigned frames are taken
    std::thread::sleep(Duration::from_millis(50));
    // A signed frame of the application reaches the autopilot byte for byte, signature and all.
    let app_hb = signed.encode(APP, &hb());
    app.send(&app_hb).unwrap();
    assert!(recv_all(ap, Duration::from_millis(200)).contains(&app_hb));

    // A signed push near the limit comes out as a signed brake.
    ap.send(&state_frames(11.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    let push = signed.encode(APP, &outward_message(1));
    app.send(&push).unwrap();
    let out = recv_all(ap, Duration::from_millis(300));
    let frames: Vec<_> = out.iter().flat_map(|d| split(d).unwrap()).collect();
    let brake = frames
        .iter()
        .find(|f| {
            matches!(
                f.message,
                Some(MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))
            )
        })
        .expect("a setpoint");
    assert!(
        brake.signed && check.verify(brake),
        "the bridge signs what it sends"
    );
    let Some(MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)) = &brake.message else {
        unreachable!()
    };
    assert!(sp.afx < 0.0, "filtered: {sp:?}");

    // Unsigned, signed with another key, or replayed: nothing reaches the autopilot.
    let forged = Signer::new([8u8; 32], 1).encode(APP, &outward_message(1));
    for (what, frame) in [
        ("unsigned", outward_setpoint(1)),
        ("forged", forged),
        ("replayed", push),
    ] {
        ap.send(&state_frames(11.0, 1.0)).unwrap();
        std::thread::sleep(Duration::from_millis(10));
        app.send(&frame).unwrap();
        let out = recv_all(ap, Duration::from_millis(200));
        assert!(first_setpoint(&out).is_none(), "{what}: {out:?}");
    }
    // The refusal of the unsigned one is told, and signed.
    let told: Vec<_> = recv_all(app, Duration::from_millis(100));
    let text = told.iter().flat_map(|d| split(d).unwrap()).find(|f| {
        matches!(&f.message, Some(MavMessage::STATUSTEXT(t))
            if t.text.to_str().unwrap_or("").contains("unsigned"))
    });
    let text = text.expect("the refusal is told");
    assert!(text.signed && check.verify(&text), "and signed");
    let c = rig.counters();
    assert_eq!(counter(&c, "unsigned"), 1, "{c}");
    assert_eq!(counter(&c, "bad_signature"), 2, "{c}");
    assert_eq!(counter(&c, "filtered"), 1, "{c}");
    let _ = std::fs::remove_file(path);
}

#[test]
fn an_autopilot_that_signs_stops_a_bridge_without_a_key() {
    use leash_mavlink::frame::Signer;
    let mut rig = Rig::start("nokey", &[]);
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    rig.ap
        .send(&Signer::new([7u8; 32], 0).encode(AP, &hb))
        .unwrap();
    let end = Instant::now() + Duration::from_secs(3);
    let status = loop {
        if let Some(s) = rig._bridge.0.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < end, "the bridge kept running");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!status.success());
    let log = std::fs::read_to_string(&rig.log).unwrap();
    assert!(log.contains("--signing-key-file"), "{log}");
}
