//! `plant-sim mavlink`'s PX4-like behaviour, from a UDP socket of the test: heartbeats and
//! state stream out, offboard is refused without a setpoint stream and taken with one,
//! acceleration setpoints are flown, losing them falls back to hold with a STATUSTEXT, and the
//! parameter protocol answers.

use leash_mavlink::frame::{encode, position_and_velocity_ignored, split};
use mavlink::MavHeader;
use mavlink::dialects::common::*;
use plant_sim::scenario::Scenario;
use plant_sim::sitl::{SitlConfig, run};
use std::net::UdpSocket;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

const GCS: MavHeader = MavHeader {
    system_id: 255,
    component_id: 190,
    sequence: 0,
};

fn received(sock: &UdpSocket, within: Duration) -> Vec<MavMessage> {
    let end = Instant::now() + within;
    let mut buf = [0u8; 2048];
    let mut out = Vec::new();
    while Instant::now() < end {
        if let Ok(n) = sock.recv(&mut buf) {
            out.extend(
                split(&buf[..n])
                    .unwrap()
                    .into_iter()
                    .filter_map(|f| f.message),
            );
        }
    }
    out
}

fn ack(msgs: &[MavMessage]) -> Option<MavResult> {
    msgs.iter().find_map(|m| match m {
        MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_SET_MODE => Some(a.result),
        _ => None,
    })
}

fn set_offboard() -> Vec<u8> {
    encode(
        GCS,
        &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 1,
            param1: 1.0,
            param2: 6.0,
            ..COMMAND_LONG_DATA::default()
        }),
    )
}

fn climb() -> Vec<u8> {
    use PositionTargetTypemask as T;
    encode(
        GCS,
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: position_and_velocity_ignored()
                | T::POSITION_TARGET_TYPEMASK_YAW_IGNORE
                | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
            afz: -1.0, // 1 m/s² up
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        }),
    )
}

#[test]
fn the_simulated_vehicle_behaves_like_px4_offboard() {
    let scenario: Scenario = toml::from_str(
        "name = \"sitl-test\"\nduration-s = 10.0\n[initial]\nposition-m = [0.0, 0.0, 3.0]\n\
         [reference]\nkind = \"setpoint\"\ntarget-m = [0.0, 0.0, 3.0]\n",
    )
    .unwrap();
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(5)))
        .unwrap();
    let listen = {
        let probe = UdpSocket::bind("127.0.0.1:0").unwrap();
        probe.local_addr().unwrap()
    };
    let cfg = SitlConfig {
        listen,
        remote: gcs.local_addr().unwrap(),
        telemetry_hz: 50.0,
        odometry: false,
        winch_ned: [0.0; 3],
        duration_s: 6.0,
    };
    let sim = std::thread::spawn(move || run(&scenario, &cfg, &AtomicBool::new(false)).unwrap());
    gcs.connect(listen).unwrap();

    // It streams, unasked: heartbeats (PX4, hold), the state, the attitude and the tether.
    let first = received(&gcs, Duration::from_millis(1200));
    let hb = first
        .iter()
        .find_map(|m| match m {
            MavMessage::HEARTBEAT(h) => Some(h.clone()),
            _ => None,
        })
        .expect("a heartbeat");
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    assert_eq!((hb.custom_mode >> 16) & 0xFF, 4, "AUTO (hold) at first");
    let z0 = first
        .iter()
        .rev()
        .find_map(|m| match m {
            MavMessage::LOCAL_POSITION_NED(p) => Some(p.z),
            _ => None,
        })
        .expect("LOCAL_POSITION_NED");
    assert!((z0 + 3.0).abs() < 0.2, "hovering 3 m up: z = {z0}");
    for name in ["TETH_LEN", "TETH_TEN"] {
        assert!(
            first
                .iter()
                .any(|m| matches!(m, MavMessage::NAMED_VALUE_FLOAT(v)
            if v.name.to_str().unwrap_or("").trim_end_matches('\0') == name))
        );
    }
    assert!(first.iter().any(|m| matches!(m, MavMessage::ATTITUDE(_))));

    // Offboard without a setpoint stream is refused, as PX4 refuses it.
    gcs.send(&set_offboard()).unwrap();
    assert_eq!(
        ack(&received(&gcs, Duration::from_millis(200))),
        Some(MavResult::MAV_RESULT_DENIED)
    );

    // The parameter protocol: the whole list, then one by name after a PARAM_SET.
    gcs.send(&encode(
        GCS,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    ))
    .unwrap();
    let values: Vec<_> = received(&gcs, Duration::from_millis(200))
        .into_iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(p) => Some(p),
            _ => None,
        })
        .collect();
    assert!(!values.is_empty() && values.len() == usize::from(values[0].param_count));
    gcs.send(&encode(
        GCS,
        &MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 0.5,
            target_system: 1,
            target_component: 1,
            param_id: "COM_OF_LOSS_T".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    ))
    .unwrap();
    let echoed = received(&gcs, Duration::from_millis(200));
    assert!(
        echoed.iter().any(|m| matches!(m, MavMessage::PARAM_VALUE(p)
        if p.param_id.to_str().unwrap_or("").starts_with("COM_OF_LOSS_T") && p.param_value == 0.5))
    );

    // With setpoints streaming, offboard is taken, and 1 m/s² up for a second climbs.
    let start = Instant::now();
    let mut msgs = Vec::new();
    let mut sent_mode = false;
    while start.elapsed() < Duration::from_millis(1500) {
        gcs.send(&climb()).unwrap();
        if !sent_mode && start.elapsed() > Duration::from_millis(200) {
            gcs.send(&set_offboard()).unwrap();
            sent_mode = true;
        }
        msgs.extend(received(&gcs, Duration::from_millis(20)));
    }
    assert_eq!(ack(&msgs), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert!(msgs.iter().any(|m| matches!(m, MavMessage::HEARTBEAT(h)
        if (h.custom_mode >> 16) & 0xFF == 6)));
    let z1 = msgs
        .iter()
        .rev()
        .find_map(|m| match m {
            MavMessage::LOCAL_POSITION_NED(p) => Some(p.z),
            _ => None,
        })
        .unwrap();
    assert!(z1 < z0 - 0.2, "climbed: z from {z0} to {z1}");

    // The setpoints stop: after COM_OF_LOSS_T (now 0.5 s) it holds and says so.
    let after = received(&gcs, Duration::from_millis(1500));
    assert!(after.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(t)
        if t.text.to_str().unwrap_or("").contains("Offboard signal lost"))));
    let summary = sim.join().unwrap();
    assert_eq!(summary.offboard_losses, 1, "{summary:?}");
    assert!(summary.accel_setpoints > 20, "{summary:?}");
    assert_eq!(summary.refused_setpoints, 0, "{summary:?}");
}
