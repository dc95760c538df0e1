//! The bridge between a fake offboard application and a fake autopilot (both UDP sockets of
//! this test, speaking MAVLink 2 as PX4 SITL does) with a real daemon behind it: frames pass
//! through byte for byte, a setpoint pushing out of the tether sphere reaches the autopilot
//! as a braking acceleration setpoint, malformed input is dropped and counted, and without
//! the daemon the autopilot gets the failsafe and the application a STATUSTEXT.

use leash_mavlink::frame::{encode, split};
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

fn recv_all(sock: &UdpSocket, within: Duration) -> Vec<Vec<u8>> {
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

fn state_frames(n_m: f32, vn: f32) -> Vec<u8> {
    let mut d = encode(
        AP,
        &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: n_m,
            z: -2.0,
            vx: vn,
            ..LOCAL_POSITION_NED_DATA::default()
        }),
    );
    d.extend(encode(
        AP,
        &MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            name: "TETH_LEN".into(),
            value: n_m + 0.5,
            ..NAMED_VALUE_FLOAT_DATA::default()
        }),
    ));
    d
}

fn outward_setpoint(target: u8) -> Vec<u8> {
    use PositionTargetTypemask as T;
    encode(
        APP,
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            target_system: target,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: T::POSITION_TARGET_TYPEMASK_X_IGNORE
                | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | T::POSITION_TARGET_TYPEMASK_Z_IGNORE
                | T::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE
                | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            afx: 4.0, // 4 m/s² north, outward
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        }),
    )
}

#[test]
fn the_bridge_filters_setpoints_and_passes_everything_else() {
    let vehicle = format!("mav{}", std::process::id());
    let dir = std::env::temp_dir().join(format!("leash-mavlink-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("daemon.toml");
    std::fs::write(
        &config,
        format!("[daemon]\nvehicles = [\"{vehicle}\"]\n[filter.solver]\ntime-limit-us = 1000000\n"),
    )
    .unwrap();
    let mut daemon = Kill(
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
    let bridge_log = dir.join("bridge.log");
    let _bridge = Kill(
        Command::new(env!("CARGO_BIN_EXE_leash-mavlink"))
            .args(["--vehicle", &vehicle, "--duration-s", "30"])
            .args(["--app-listen", &format!("127.0.0.1:{app_port}")])
            .args(["--autopilot-listen", &format!("127.0.0.1:{ap_port}")])
            .stderr(std::fs::File::create(&bridge_log).unwrap())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(300)); // the bridge binds
    let app = UdpSocket::bind("127.0.0.1:0").unwrap();
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    for s in [&app, &ap] {
        s.set_read_timeout(Some(Duration::from_millis(5))).unwrap();
    }
    app.connect(("127.0.0.1", app_port)).unwrap();
    ap.connect(("127.0.0.1", ap_port)).unwrap();

    // Both sides introduce themselves; the autopilot's heartbeat and state reach the app as sent.
    let hb = encode(AP, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    app.send(&encode(
        APP,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    ))
    .unwrap();
    std::thread::sleep(Duration::from_millis(50));
    ap.send(&hb).unwrap();
    // 12 m north of the winch, 2 m up, 1 m/s outward: close to the 13 m tether limit.
    let state = state_frames(12.0, 1.0);
    ap.send(&state).unwrap();
    let got = recv_all(&app, Duration::from_millis(200));
    assert!(got.contains(&hb), "the heartbeat reaches the app unchanged");
    let joined: Vec<u8> = got.concat();
    assert!(
        joined.windows(state.len()).any(|w| w == state.as_slice()),
        "the state frames pass"
    );
    // The app's heartbeat reaches the autopilot now that the bridge knows where it is.
    let app_hb = encode(APP, &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    app.send(&app_hb).unwrap();
    assert!(recv_all(&ap, Duration::from_millis(200)).contains(&app_hb));

    // An outward acceleration setpoint comes out as a braking one, acceleration only. (The
    // autopilot streams its state; the bridge filters only with a state under 100 ms old.)
    ap.send(&state_frames(12.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(10));
    app.send(&outward_setpoint(1)).unwrap();
    let out = messages(&recv_all(&ap, Duration::from_millis(300)));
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
    assert!(recv_all(&ap, Duration::from_millis(200)).contains(&params));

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
        recv_all(&ap, Duration::from_millis(300)).is_empty(),
        "nothing bad is forwarded"
    );

    // Without the daemon: the failsafe brake reaches the autopilot, a STATUSTEXT the app.
    let _ = daemon.0.kill();
    let _ = daemon.0.wait();
    ap.send(&state_frames(12.0, 1.0)).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let _ = recv_all(&app, Duration::from_millis(50));
    app.send(&outward_setpoint(1)).unwrap();
    let out = messages(&recv_all(&ap, Duration::from_millis(400)));
    let sp = out
        .iter()
        .find_map(|m| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s.clone()),
            _ => None,
        })
        .expect("the failsafe reaches the autopilot");
    assert!(sp.afx < 0.0, "a brake against the outward velocity: {sp:?}");
    let told = messages(&recv_all(&app, Duration::from_millis(300)));
    assert!(
        told.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(_))),
        "{told:?}"
    );

    std::thread::sleep(Duration::from_millis(1100));
    let log = std::fs::read_to_string(&bridge_log).unwrap();
    let counters = log.lines().last().unwrap_or_default();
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
