//! What the bridge does with each message an application sends toward the autopilot: deny by
//! default. A message passes only when it cannot move the vehicle (or is one of the operator's
//! safety actions), is converted and filtered when it is a setpoint the bridge turns into a
//! filtered acceleration, is checked against the sphere or the modes the filter covers, and is
//! refused otherwise, with its reason. A deployment may pass more with `--allow NAME`; what
//! that costs is the reason the table gives.
//!
//! `leash-mavlink/README.md` carries the same table, rendered by [`markdown`]; a test reads one
//! against the other.

use mavlink::Message;
use mavlink::dialects::common::{MavAutopilot, MavCmd, MavMessage};

/// One row's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    /// Reaches the autopilot unchanged: it cannot move the vehicle, or it is one of the
    /// operator's safety actions (land, hold, disarm on the ground, terminate).
    Passes,
    /// Converted into the filtered acceleration setpoint.
    Filtered,
    /// Passes when a check of its content holds (the mode, the takeoff's altitude, the stream),
    /// and is refused otherwise.
    Checked,
    /// Refused with a `STATUSTEXT` (and a `COMMAND_ACK` `DENIED` for a command) naming it.
    Refused,
}

impl Class {
    /// The word the README's table uses.
    pub fn word(self) -> &'static str {
        match self {
            Self::Passes => "passes",
            Self::Filtered => "filtered",
            Self::Checked => "checked",
            Self::Refused => "refused",
        }
    }
}

/// A verdict and its reason (short: it goes into a 50-character `STATUSTEXT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rule {
    /// What happens to it.
    pub class: Class,
    /// Why, in a few words.
    pub why: &'static str,
}

const fn rule(class: Class, why: &'static str) -> Rule {
    Rule { class, why }
}

/// Why a message that is not in the table is refused.
pub const NOT_IN_TABLE: &str = "not in Leash's table";

/// The rule for a message of the common dialect, by name. `COMMAND_LONG` and `COMMAND_INT`
/// are `Checked`: each command has its own rule ([`command`]).
pub fn message(name: &str) -> Rule {
    use Class::*;
    match name {
        // Moving the vehicle through the filter.
        "SET_POSITION_TARGET_LOCAL_NED" => rule(Filtered, "the four local frames"),
        // Checked: what they carry decides.
        "COMMAND_LONG" | "COMMAND_INT" => rule(Checked, "by command"),
        "SET_MODE" => rule(Checked, "filtered or safety modes"),
        // Moving the vehicle around the filter, until they are converted.
        "SET_POSITION_TARGET_GLOBAL_INT" => rule(Filtered, "about GPS_GLOBAL_ORIGIN"),
        "SET_ATTITUDE_TARGET" => rule(Refused, "attitude unfiltered"),
        "SET_ACTUATOR_CONTROL_TARGET" => rule(Refused, "actuators unfiltered"),
        "MANUAL_CONTROL" | "MANUAL_SETPOINT" => rule(Refused, "manual control"),
        "RC_CHANNELS_OVERRIDE" => rule(Refused, "RC override"),
        "FOLLOW_TARGET" => rule(Refused, "follow unfiltered"),
        "LANDING_TARGET" => rule(Refused, "precision target"),
        "TRAJECTORY_REPRESENTATION_WAYPOINTS" | "TRAJECTORY_REPRESENTATION_BEZIER" => {
            rule(Refused, "trajectory unfiltered")
        }
        // Missions, fences and the frame the sphere lives in.
        // A guided go-to is flown as DO_REPOSITION is; any other item is a mission upload.
        "MISSION_ITEM" | "MISSION_ITEM_INT" => rule(Checked, "guided go-to only (current 2)"),
        "MISSION_COUNT"
        | "MISSION_CLEAR_ALL"
        | "MISSION_WRITE_PARTIAL_LIST"
        | "MISSION_SET_CURRENT" => rule(Refused, "mission upload"),
        "SAFETY_SET_ALLOWED_AREA" => rule(Refused, "fence upload"),
        "SET_GPS_GLOBAL_ORIGIN" | "SET_HOME_POSITION" => rule(Refused, "origin or home change"),
        // Writes.
        "PARAM_SET" | "PARAM_EXT_SET" | "PARAM_MAP_RC" => rule(Refused, "parameter write"),
        // Estimates and sensors the autopilot would fuse.
        "VISION_POSITION_ESTIMATE"
        | "VISION_SPEED_ESTIMATE"
        | "GLOBAL_VISION_POSITION_ESTIMATE"
        | "VICON_POSITION_ESTIMATE"
        | "ATT_POS_MOCAP"
        | "ODOMETRY"
        | "GPS_INPUT"
        | "GPS_RTCM_DATA"
        | "GPS_INJECT_DATA"
        | "GLOBAL_POSITION_SENSOR"
        | "DISTANCE_SENSOR"
        | "OPTICAL_FLOW"
        | "OPTICAL_FLOW_RAD"
        | "OBSTACLE_DISTANCE"
        | "ADSB_VEHICLE"
        | "AIRSPEED"
        | "WHEEL_DISTANCE"
        | "TERRAIN_DATA"
        | "HIL_STATE"
        | "HIL_STATE_QUATERNION"
        | "HIL_SENSOR"
        | "HIL_GPS"
        | "HIL_OPTICAL_FLOW"
        | "HIL_CONTROLS"
        | "HIL_RC_INPUTS_RAW"
        | "HIL_ACTUATOR_CONTROLS" => rule(Refused, "external estimate"),
        // Shells, files, buses, links and keys.
        "SERIAL_CONTROL" | "FILE_TRANSFER_PROTOCOL" | "TUNNEL" | "V2_EXTENSION" => {
            rule(Refused, "shell or file transfer")
        }
        "CAN_FRAME" | "CANFD_FRAME" | "CAN_FILTER_MODIFY" => rule(Refused, "raw bus access"),
        "SETUP_SIGNING" | "AUTH_KEY" | "CHANGE_OPERATOR_CONTROL" => rule(Refused, "link keys"),
        "WIFI_CONFIG_AP" | "CELLULAR_CONFIG" => rule(Refused, "link configuration"),
        "REQUEST_DATA_STREAM" => rule(Refused, "use SET_MESSAGE_INTERVAL"),
        "BUTTON_CHANGE" => rule(Refused, "mapped to actions"),
        // Reads, requests, time and the app's own status.
        "HEARTBEAT"
        | "SYSTEM_TIME"
        | "PING"
        | "TIMESYNC"
        | "PARAM_REQUEST_READ"
        | "PARAM_REQUEST_LIST"
        | "PARAM_EXT_REQUEST_READ"
        | "PARAM_EXT_REQUEST_LIST"
        | "MISSION_REQUEST_LIST"
        | "MISSION_REQUEST"
        | "MISSION_REQUEST_INT"
        | "MISSION_REQUEST_PARTIAL_LIST"
        | "MISSION_ACK"
        | "LOG_REQUEST_LIST"
        | "LOG_REQUEST_DATA"
        | "LOG_REQUEST_END"
        | "LOG_ERASE"
        | "LOGGING_ACK"
        | "TERRAIN_REQUEST"
        | "TERRAIN_CHECK"
        | "REQUEST_EVENT"
        | "RESPONSE_EVENT_ERROR"
        | "COMMAND_ACK"
        | "COMMAND_CANCEL"
        | "STATUSTEXT"
        | "NAMED_VALUE_FLOAT"
        | "NAMED_VALUE_INT"
        | "DEBUG"
        | "DEBUG_VECT"
        | "DEBUG_FLOAT_ARRAY"
        | "MEMORY_VECT"
        | "RADIO_STATUS"
        | "LINK_NODE_STATUS"
        | "ONBOARD_COMPUTER_STATUS"
        | "PLAY_TUNE"
        | "PLAY_TUNE_V2"
        | "DATA_TRANSMISSION_HANDSHAKE"
        | "ENCAPSULATED_DATA"
        | "OPEN_DRONE_ID_BASIC_ID"
        | "OPEN_DRONE_ID_LOCATION"
        | "OPEN_DRONE_ID_AUTHENTICATION"
        | "OPEN_DRONE_ID_SELF_ID"
        | "OPEN_DRONE_ID_SYSTEM"
        | "OPEN_DRONE_ID_OPERATOR_ID"
        | "OPEN_DRONE_ID_MESSAGE_PACK"
        | "OPEN_DRONE_ID_SYSTEM_UPDATE" => rule(Passes, "read, time or status"),
        // A camera or a gimbal points; the vehicle does not move for it (a yaw at most, which
        // the tether does not constrain).
        "GIMBAL_MANAGER_SET_ATTITUDE"
        | "GIMBAL_MANAGER_SET_PITCHYAW"
        | "GIMBAL_MANAGER_SET_MANUAL_CONTROL"
        | "GIMBAL_DEVICE_SET_ATTITUDE"
        | "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE" => rule(Passes, "payload pointing"),
        _ => rule(Refused, NOT_IN_TABLE),
    }
}

/// What a command's content must satisfy to pass ([`Class::Checked`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Check {
    /// A mode the filter covers (GUIDED, OFFBOARD) or a safety mode (land, brake, hold).
    Mode,
    /// Arming, or disarming without force.
    Arming,
    /// A takeoff no higher than the bridge's `--max-takeoff-m` above home.
    Takeoff,
    /// A pause (hold), not a continue.
    Pause,
    /// Not one of the state streams the bridge relies on.
    Interval,
    /// Where the vehicle is, not at a point (a land or a loiter at a point is a go-to).
    Here,
}

/// The rule for a command (`COMMAND_LONG` or `COMMAND_INT`), and its check when it is
/// [`Class::Checked`]. Deprecated commands are in it: applications still send them.
#[allow(deprecated)]
pub fn command(cmd: MavCmd) -> (Rule, Option<Check>) {
    use Class::*;
    use MavCmd::*;
    let checked = |why, check| (rule(Checked, why), Some(check));
    let plain = |class, why| (rule(class, why), None);
    match cmd {
        MAV_CMD_DO_SET_MODE => checked("filtered or safety modes", Check::Mode),
        MAV_CMD_COMPONENT_ARM_DISARM => checked("arm, or disarm unforced", Check::Arming),
        MAV_CMD_NAV_TAKEOFF => checked("takeoff inside the sphere", Check::Takeoff),
        MAV_CMD_DO_PAUSE_CONTINUE => checked("pause (hold) only", Check::Pause),
        MAV_CMD_SET_MESSAGE_INTERVAL => checked("not the state streams", Check::Interval),
        // The operator's safety actions.
        MAV_CMD_NAV_LAND | MAV_CMD_NAV_LOITER_UNLIM => checked("here, not at a point", Check::Here),
        MAV_CMD_DO_FLIGHTTERMINATION => plain(Passes, "safety action"),
        // Requests and reads.
        MAV_CMD_REQUEST_MESSAGE
        | MAV_CMD_GET_MESSAGE_INTERVAL
        | MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
        | MAV_CMD_REQUEST_PROTOCOL_VERSION
        | MAV_CMD_GET_HOME_POSITION
        | MAV_CMD_REQUEST_CAMERA_INFORMATION
        | MAV_CMD_REQUEST_CAMERA_SETTINGS
        | MAV_CMD_REQUEST_STORAGE_INFORMATION
        | MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS
        | MAV_CMD_REQUEST_FLIGHT_INFORMATION
        | MAV_CMD_REQUEST_VIDEO_STREAM_INFORMATION
        | MAV_CMD_REQUEST_VIDEO_STREAM_STATUS => plain(Passes, "request or read"),
        // Payload and heading: nothing the sphere constrains.
        MAV_CMD_CONDITION_YAW
        | MAV_CMD_DO_SET_ROI
        | MAV_CMD_DO_SET_ROI_LOCATION
        | MAV_CMD_DO_SET_ROI_NONE
        | MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET
        | MAV_CMD_DO_SET_ROI_SYSID
        | MAV_CMD_DO_MOUNT_CONTROL
        | MAV_CMD_DO_MOUNT_CONFIGURE
        | MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
        | MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE
        | MAV_CMD_DO_DIGICAM_CONTROL
        | MAV_CMD_DO_DIGICAM_CONFIGURE
        | MAV_CMD_DO_SET_CAM_TRIGG_DIST
        | MAV_CMD_DO_TRIGGER_CONTROL
        | MAV_CMD_IMAGE_START_CAPTURE
        | MAV_CMD_IMAGE_STOP_CAPTURE
        | MAV_CMD_VIDEO_START_CAPTURE
        | MAV_CMD_VIDEO_STOP_CAPTURE
        | MAV_CMD_SET_CAMERA_MODE
        | MAV_CMD_SET_CAMERA_ZOOM
        | MAV_CMD_SET_CAMERA_FOCUS => plain(Passes, "payload or heading"),
        // Moving the vehicle around the filter, until they are converted.
        MAV_CMD_DO_REPOSITION => plain(Filtered, "a filtered go-to stream"),
        MAV_CMD_NAV_WAYPOINT | MAV_CMD_DO_ORBIT => plain(Refused, "go-to unfiltered"),
        MAV_CMD_NAV_RETURN_TO_LAUNCH => plain(Refused, "return unfiltered"),
        MAV_CMD_MISSION_START | MAV_CMD_DO_SET_MISSION_CURRENT | MAV_CMD_DO_JUMP => {
            plain(Refused, "mission")
        }
        MAV_CMD_DO_SET_HOME => plain(Refused, "origin or home change"),
        MAV_CMD_DO_FENCE_ENABLE => plain(Refused, "the fence is the backstop"),
        MAV_CMD_DO_MOTOR_TEST => plain(Refused, "motor test"),
        MAV_CMD_DO_WINCH
        | MAV_CMD_DO_SET_SERVO
        | MAV_CMD_DO_REPEAT_SERVO
        | MAV_CMD_DO_SET_RELAY
        | MAV_CMD_DO_REPEAT_RELAY => plain(Refused, "actuator or winch"),
        MAV_CMD_PREFLIGHT_STORAGE | MAV_CMD_DO_SET_PARAMETER => plain(Refused, "parameter write"),
        MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN | MAV_CMD_PREFLIGHT_CALIBRATION => {
            plain(Refused, "reboot or calibration")
        }
        _ => plain(Refused, NOT_IN_TABLE),
    }
}

/// ArduCopter's custom modes the bridge lets an application switch into: GUIDED (filtered),
/// and the safety modes LAND, BRAKE and LOITER (hold in place).
const ARDUCOPTER_MODES: [(u32, &str); 4] =
    [(4, "GUIDED"), (9, "LAND"), (17, "BRAKE"), (5, "LOITER")];
/// PX4's: OFFBOARD (main mode 6), and AUTO (4) with the sub-modes LOITER (hold, 3), LAND (6)
/// and PRECLAND (9), as `(main, sub)`.
const PX4_MODES: [((u32, u32), &str); 4] = [
    ((6, 0), "OFFBOARD"),
    ((4, 3), "AUTO.LOITER"),
    ((4, 6), "AUTO.LAND"),
    ((4, 9), "AUTO.PRECLAND"),
];

/// Whether an application may switch `autopilot` into `custom_mode` (as `HEARTBEAT` and
/// `SET_MODE` carry it: ArduPilot's mode number; PX4's main mode in bits 16..24 and its sub
/// mode in bits 24..32). `Err` says why not.
pub fn mode(
    autopilot: Option<MavAutopilot>,
    custom_mode: u32,
) -> Result<&'static str, &'static str> {
    match autopilot {
        Some(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA) => ARDUCOPTER_MODES
            .iter()
            .find(|(m, _)| *m == custom_mode)
            .map(|(_, name)| *name)
            .ok_or("mode not filtered"),
        Some(MavAutopilot::MAV_AUTOPILOT_PX4) => {
            let main = (custom_mode >> 16) & 0xFF;
            let sub = if main == 6 { 0 } else { custom_mode >> 24 };
            PX4_MODES
                .iter()
                .find(|(m, _)| *m == (main, sub))
                .map(|(_, name)| *name)
                .ok_or("mode not filtered")
        }
        _ => Err("autopilot not yet known"),
    }
}

/// `DO_SET_MODE`'s parameters as the `custom_mode` of [`mode`]: ArduPilot reads `param2` as
/// its mode, PX4 `param2` as the main mode and `param3` as the sub mode.
pub fn do_set_mode_custom(autopilot: Option<MavAutopilot>, param2: f32, param3: f32) -> u32 {
    let as_u32 = |x: f32| {
        if x.is_finite() && x >= 0.0 {
            x as u32
        } else {
            u32::MAX
        }
    };
    match autopilot {
        Some(MavAutopilot::MAV_AUTOPILOT_PX4) => {
            ((as_u32(param2) & 0xFF) << 16) | ((as_u32(param3) & 0xFF) << 24)
        }
        _ => as_u32(param2),
    }
}

/// What `--allow` passes on top of the table, by message or command name (or a message id
/// outside the common dialect).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Allow {
    names: Vec<String>,
}

impl Allow {
    /// From `--allow` values; a name that is neither a common message, a command nor a number
    /// is an error that names it.
    pub fn new(names: &[String]) -> Result<Self, String> {
        for n in names {
            let known = MavMessage::message_id_from_name(n).is_some()
                || command_named(n).is_some()
                || n.parse::<u32>().is_ok();
            if !known {
                return Err(format!(
                    "--allow {n}: not a message or command of the common dialect, nor a message id"
                ));
            }
        }
        Ok(Self {
            names: names.to_vec(),
        })
    }

    /// Whether `name` (a message, a `MAV_CMD_…`, or a message id as a number) is allowed.
    pub fn allows(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }
}

fn command_named(name: &str) -> Option<MavCmd> {
    all_commands().find(|c| format!("{c:?}") == name)
}

fn all_commands() -> impl Iterator<Item = MavCmd> {
    (0..=u16::MAX as u32).filter_map(<MavCmd as num_traits::FromPrimitive>::from_u32)
}

/// Every message of the common dialect, as (id, name), by id.
pub fn all_messages() -> Vec<(u32, &'static str)> {
    (0..=u16::MAX as u32)
        .filter_map(|id| MavMessage::default_message_from_id(id).map(|m| (id, m.message_name())))
        .collect()
}

/// The table, as `leash-mavlink/README.md` carries it between its markers.
pub fn markdown() -> String {
    let mut out = String::from("| id | message | app → autopilot | why |\n|---|---|---|---|\n");
    for (id, name) in all_messages() {
        let r = message(name);
        out += &format!("| {id} | `{name}` | {} | {} |\n", r.class.word(), r.why);
    }
    out += "\n| command | in `COMMAND_LONG` / `COMMAND_INT` | why |\n|---|---|---|\n";
    for c in all_commands() {
        let (r, _) = command(c);
        if r.why != NOT_IN_TABLE {
            out += &format!("| `{c:?}` | {} | {} |\n", r.class.word(), r.why);
        }
    }
    out += &format!("| every other command | refused | {NOT_IN_TABLE} |\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_message_that_moves_a_vehicle_passes() {
        let all = all_messages();
        assert!(all.len() > 200, "{} messages", all.len());
        // (`tests/bridge.rs` judges what reaches the autopilot by its own list of movers.)
        for name in [
            "SET_POSITION_TARGET_GLOBAL_INT",
            "SET_ATTITUDE_TARGET",
            "MANUAL_CONTROL",
            "RC_CHANNELS_OVERRIDE",
            "MISSION_ITEM_INT",
            "PARAM_SET",
            "SET_GPS_GLOBAL_ORIGIN",
            "ODOMETRY",
        ] {
            assert!(
                all.iter().any(|(_, n)| *n == name),
                "{name} is in the dialect"
            );
            assert_ne!(message(name).class, Class::Passes, "{name}");
        }
        // Deny by default: a name the table does not know is refused.
        assert_eq!(message("NOT_A_MESSAGE").class, Class::Refused);
        assert_eq!(message("NOT_A_MESSAGE").why, NOT_IN_TABLE);
    }

    #[test]
    fn moving_commands_are_refused_and_safety_actions_pass() {
        use MavCmd::*;
        assert_eq!(command(MAV_CMD_DO_REPOSITION).0.class, Class::Filtered);
        for c in [
            MAV_CMD_NAV_WAYPOINT,
            MAV_CMD_NAV_RETURN_TO_LAUNCH,
            MAV_CMD_MISSION_START,
            MAV_CMD_DO_SET_HOME,
            MAV_CMD_DO_MOTOR_TEST,
            MAV_CMD_DO_WINCH,
            MAV_CMD_DO_FENCE_ENABLE,
            MAV_CMD_NAV_VTOL_TAKEOFF,
        ] {
            assert_eq!(command(c).0.class, Class::Refused, "{c:?}");
        }
        assert_eq!(command(MAV_CMD_NAV_LAND).1, Some(Check::Here));
        assert_eq!(command(MAV_CMD_NAV_LOITER_UNLIM).1, Some(Check::Here));
        for c in [MAV_CMD_DO_FLIGHTTERMINATION, MAV_CMD_REQUEST_MESSAGE] {
            assert_eq!(command(c).0.class, Class::Passes, "{c:?}");
        }
        assert_eq!(command(MAV_CMD_NAV_TAKEOFF).1, Some(Check::Takeoff));
        assert_eq!(command(MAV_CMD_DO_SET_MODE).1, Some(Check::Mode));
    }

    #[test]
    fn only_the_filtered_and_the_safety_modes_are_allowed() {
        let ap = Some(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
        assert_eq!(mode(ap, 4), Ok("GUIDED"));
        assert_eq!(mode(ap, 9), Ok("LAND"));
        for refused in [0, 2, 3, 6, 16, 20, 21] {
            // STABILIZE, ALT_HOLD, AUTO, RTL, POSHOLD, GUIDED_NOGPS, SMART_RTL
            assert!(mode(ap, refused).is_err(), "{refused}");
        }
        let px4 = Some(MavAutopilot::MAV_AUTOPILOT_PX4);
        let custom = |main: u32, sub: u32| (main << 16) | (sub << 24);
        assert_eq!(mode(px4, custom(6, 0)), Ok("OFFBOARD"));
        assert_eq!(mode(px4, custom(4, 3)), Ok("AUTO.LOITER"));
        for (main, sub) in [(4, 4), (4, 5), (4, 2), (1, 0), (2, 0), (3, 0), (8, 0)] {
            // MISSION, RTL, TAKEOFF, MANUAL, ALTCTL, POSCTL, STABILIZED
            assert!(mode(px4, custom(main, sub)).is_err(), "{main}.{sub}");
        }
        assert_eq!(do_set_mode_custom(px4, 4.0, 3.0), custom(4, 3));
        assert_eq!(do_set_mode_custom(ap, 4.0, 0.0), 4);
        assert!(mode(None, 4).is_err(), "an autopilot not yet heard");
        assert!(mode(ap, do_set_mode_custom(ap, f32::NAN, 0.0)).is_err());
    }

    #[test]
    fn allow_names_messages_commands_or_ids_and_refuses_the_rest() {
        let a = Allow::new(&[
            "MANUAL_CONTROL".into(),
            "MAV_CMD_DO_REPOSITION".into(),
            "11000".into(),
        ])
        .unwrap();
        assert!(
            a.allows("MANUAL_CONTROL") && a.allows("MAV_CMD_DO_REPOSITION") && a.allows("11000")
        );
        assert!(!a.allows("PARAM_SET"));
        let err = Allow::new(&["MANUAL_CONTROLL".into()]).unwrap_err();
        assert!(err.contains("MANUAL_CONTROLL"), "{err}");
    }

    /// The README's table is this one: `leash-mavlink table` prints it.
    #[test]
    fn the_readme_carries_the_table() {
        let readme = include_str!("../README.md");
        let (begin, end) = (
            "<!-- policy table: begin -->\n",
            "<!-- policy table: end -->",
        );
        let from = readme.find(begin).expect("the begin marker") + begin.len();
        let to = readme.find(end).expect("the end marker");
        assert!(
            readme[from..to] == markdown(),
            "README.md's table differs from `leash-mavlink table`'s: regenerate it"
        );
    }
}
