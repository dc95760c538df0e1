//! `leash-mavlink`: the bridge binary. Prints its counters to stderr once a second.

use clap::Parser;
use leash_mavlink::bridge::{Bridge, BridgeConfig, Failsafe, TetherSource};
use leash_mavlink::convert::{OuterLoop, WinchArg};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(
    name = "leash-mavlink",
    version,
    about = "Filters offboard MAVLink setpoints through Leash",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    bridge: BridgeArgs,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Fly small acceleration steps in GUIDED or OFFBOARD and fit the autopilot's acceleration
    /// path (dead time, lag, gain): prints the [filter.barrier] keys to fly with.
    Identify(IdentifyArgs),
    /// Print what the bridge does with each message and command an application sends (the
    /// table in leash-mavlink/README.md).
    Table,
}

#[derive(clap::Args, Debug)]
struct IdentifyArgs {
    /// Where the autopilot sends its MAVLink stream to.
    #[arg(long, default_value = "127.0.0.1:14560")]
    listen: SocketAddr,
    /// The autopilot's system id.
    #[arg(long, default_value_t = 1)]
    target_system: u8,
    /// The autopilot's component id.
    #[arg(long, default_value_t = 1)]
    target_component: u8,
    /// Step size, m/s².
    #[arg(long, default_value_t = 1.0)]
    accel_mps2: f64,
    /// Length of each step, s.
    #[arg(long, default_value_t = 2.0)]
    step_s: f64,
    /// Out-and-back step pairs, alternating direction.
    #[arg(long, default_value_t = 2)]
    repeats: u32,
    /// Direction of the steps, degrees from north.
    #[arg(long, default_value_t = 0.0)]
    bearing_deg: f64,
    /// Refuse to fly below this height above the local origin, m.
    #[arg(long, default_value_t = 3.0)]
    min_alt_m: f64,
    /// How long to wait for the vehicle to be airborne in GUIDED or OFFBOARD, s.
    #[arg(long, default_value_t = 20.0)]
    wait_s: f64,
    /// Also write the samples (t, commanded acceleration, velocity) to this CSV.
    #[arg(long)]
    csv: Option<std::path::PathBuf>,
}

#[derive(clap::Args, Debug)]
struct BridgeArgs {
    /// Where the offboard application or ground station sends to. (The defaults are ports no
    /// ground station or SITL uses: 14550 is theirs, 14540 PX4 SITL's offboard link.)
    #[arg(long, default_value = "127.0.0.1:14650")]
    app_listen: SocketAddr,
    /// Where the autopilot sends its MAVLink stream to.
    #[arg(long, default_value = "127.0.0.1:14651")]
    autopilot_listen: SocketAddr,
    /// The autopilot, `SYS/COMP[@HOST:PORT]`: the vehicle state is taken only from it and
    /// setpoints go only to it. Without an address, the first one it is heard from is kept;
    /// its ids from anywhere else are a spoof, dropped and counted.
    #[arg(long, default_value = "1/1", value_parser = leash_mavlink::peer::parse_peer)]
    autopilot: leash_mavlink::peer::Peer,
    /// The tether station, `SYS[/COMP][@HOST:PORT]`: the paid-out length and tension are taken
    /// only from it (default: any component of the autopilot's system).
    #[arg(long, value_parser = leash_mavlink::peer::parse_peer)]
    tether_station: Option<leash_mavlink::peer::Peer>,
    /// The winch drum as `LAT,LON,ALT` (degrees, and metres above mean sea level), placed in
    /// the local frame through the autopilot's GPS_GLOBAL_ORIGIN; the vehicle is held until
    /// the origin is known, and through an origin change.
    #[arg(long, value_name = "LAT,LON,ALT", value_parser = parse_global,
          allow_hyphen_values = true, conflicts_with = "winch_ned")]
    winch_global: Option<[f64; 3]>,
    /// Vehicle id the daemon serves.
    #[arg(long, default_value = "uav1")]
    vehicle: String,
    #[command(flatten)]
    winch: WinchArg,
    /// Which messages carry the tether station's paid-out length and tension.
    #[arg(long, value_enum, default_value_t = TetherMessages::NamedValueFloat)]
    tether_source: TetherMessages,
    /// NAMED_VALUE_FLOAT name of the paid-out tether length, m.
    #[arg(long, default_value = "TETH_LEN")]
    length_name: String,
    /// NAMED_VALUE_FLOAT name of the tether tension, N.
    #[arg(long, default_value = "TETH_TEN")]
    tension_name: String,
    /// DEBUG_VECT name whose x is the paid-out length (m) and y the tension (N).
    #[arg(long, default_value = "TETHER")]
    debug_vect_name: String,
    /// Oldest tether length and tension filtered with, ms.
    #[arg(long, default_value_t = 500)]
    max_tether_age_ms: u64,
    /// How long the failsafe hold (zero velocity, current yaw) lasts before the bridge falls
    /// silent and the autopilot's own failsafe takes over (GUID_TIMEOUT, COM_OF_LOSS_T), s.
    #[arg(long, default_value_t = 2.0)]
    failsafe_hold_s: f64,
    /// Largest acceleration the outer loop asks for, m/s².
    #[arg(long, default_value_t = OuterLoop::default().max_accel)]
    outer_max_accel_mps2: f64,
    /// Largest rate of change of the outer loop's acceleration, m/s³ (below the autopilot's own
    /// jerk limit: ArduCopter's PSC_JERK_XY is 5).
    #[arg(long, default_value_t = OuterLoop::default().max_jerk)]
    outer_max_jerk_mps3: f64,
    /// Rate the bridge asks the autopilot to stream LOCAL_POSITION_NED and ATTITUDE at, Hz.
    #[arg(long, default_value_t = 50.0)]
    telemetry_hz: f64,
    /// Pass a message or command the table refuses (`MANUAL_CONTROL`, `MAV_CMD_DO_REPOSITION`,
    /// or a message id outside the common dialect). Repeatable. Each one is a way around the
    /// filter; README.md's table says what it moves.
    #[arg(long = "allow", value_name = "NAME")]
    allow: Vec<String>,
    /// Highest takeoff an application may ask for, m above home.
    #[arg(long, default_value_t = 5.0)]
    max_takeoff_m: f64,
    /// The daemon's configuration file: its [filter] table gives the sphere the daemon keeps
    /// (L_eff), and a takeoff whose top, straight up from the vehicle, is outside it is refused.
    #[arg(long, value_name = "PATH")]
    daemon_config: Option<std::path::PathBuf>,
    /// Oldest vehicle state filtered with, ms.
    #[arg(long, default_value_t = 100)]
    max_state_age_ms: u64,
    /// Daemon round-trip deadline, ms.
    #[arg(long, default_value_t = 20)]
    deadline_ms: u64,
    /// Datagrams per second accepted from each side.
    #[arg(long, default_value_t = 2000)]
    max_rate_hz: u32,
    /// Setpoints per second accepted from the application (each flies the latest).
    #[arg(long, default_value_t = 200)]
    max_setpoint_hz: u32,
    /// Commands and mode changes per second accepted from the application.
    #[arg(long, default_value_t = 20)]
    max_command_hz: u32,
    /// The link's MAVLink 2 signing key (64 hexadecimal digits, or 32 bytes): the
    /// application's frames must be signed with it, and the bridge signs what it sends.
    /// Without it, an autopilot that signs its frames stops the bridge at start.
    #[arg(long, value_name = "PATH")]
    signing_key_file: Option<std::path::PathBuf>,
    /// Stop after this long, s (default: run until killed).
    #[arg(long)]
    duration_s: Option<f64>,
}

/// See [`TetherSource`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum TetherMessages {
    /// Two NAMED_VALUE_FLOATs (--length-name, --tension-name).
    NamedValueFloat,
    /// One DEBUG_VECT (--debug-vect-name).
    DebugVect,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Identify(a)) => identify(&a),
        Some(Command::Table) => {
            print!("{}", leash_mavlink::policy::markdown());
            Ok(())
        }
        None => bridge(cli.bridge),
    }
}

fn identify(a: &IdentifyArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.accel_mps2.is_finite() && (0.1..=3.0).contains(&a.accel_mps2),
        "--accel-mps2 {}: 0.1 to 3",
        a.accel_mps2
    );
    anyhow::ensure!(
        a.step_s.is_finite() && (0.5..=5.0).contains(&a.step_s),
        "--step-s {}: 0.5 to 5",
        a.step_s
    );
    let cfg = leash_mavlink::identify::IdentifyConfig {
        listen: a.listen,
        target: (a.target_system, a.target_component),
        accel_mps2: a.accel_mps2,
        step_s: a.step_s,
        repeats: a.repeats.max(1),
        bearing_deg: a.bearing_deg,
        min_alt_m: a.min_alt_m,
        wait_s: a.wait_s,
    };
    let (fit, samples) = leash_mavlink::identify::run(&cfg)?;
    if let Some(path) = &a.csv {
        let mut text = String::from("t_s,cmd_mps2,vel_mps\n");
        for s in &samples {
            text += &format!("{:.4},{:.3},{:.4}\n", s.t, s.cmd, s.vel);
        }
        std::fs::write(path, text)?;
    }
    eprintln!(
        "leash-mavlink identify: {} samples; dead time {:.3} s, lag {:.3} s, gain {:.2}, peak jerk {:.1} m/s³, rms {:.3} m/s",
        samples.len(),
        fit.dead_time_s,
        fit.lag_s,
        fit.gain,
        fit.peak_jerk_mps3,
        fit.rms_mps
    );
    print!("{}", fit.keys());
    Ok(())
}

/// The radius the daemon keeps the vehicle within, L_eff, from the `[filter]` table of its
/// configuration file (the shipped defaults where it has none).
fn sphere_of(path: &std::path::Path) -> anyhow::Result<f64> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("--daemon-config {}: {e}", path.display()))?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| anyhow::anyhow!("--daemon-config {}: {e}", path.display()))?;
    let filter = table
        .get("filter")
        .cloned()
        .unwrap_or(toml::Value::Table(toml::Table::new()));
    let cfg: leash_filter::FilterConfig = filter
        .try_into()
        .map_err(|e| anyhow::anyhow!("--daemon-config {}: [filter]: {e}", path.display()))?;
    let valid = leash_filter::validated::Validated::new(cfg)
        .map_err(|e| anyhow::anyhow!("--daemon-config {}: [filter]: {e}", path.display()))?;
    Ok(valid.gains().l_eff_m)
}

/// `LAT,LON,ALT`: a latitude and longitude in degrees, an altitude above mean sea level in m.
fn parse_global(text: &str) -> Result<[f64; 3], String> {
    let [lat, lon, alt] = leash_mavlink::convert::parse_ned(text)
        .map_err(|_| format!("{text:?}: three comma-separated numbers LAT,LON,ALT"))?;
    if lat.abs() > 90.0 || lon.abs() > 180.0 {
        return Err(format!(
            "{text:?}: latitude within ±90°, longitude within ±180°"
        ));
    }
    Ok([lat, lon, alt])
}

fn bridge(cli: BridgeArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        cli.autopilot.component.is_some(),
        "--autopilot {}: give its component too, SYS/COMP (1/1 for most autopilots)",
        cli.autopilot
    );
    anyhow::ensure!(
        cli.outer_max_accel_mps2.is_finite() && cli.outer_max_accel_mps2 > 0.0,
        "--outer-max-accel-mps2 {}: a positive number",
        cli.outer_max_accel_mps2
    );
    anyhow::ensure!(
        cli.outer_max_jerk_mps3 > 0.0,
        "--outer-max-jerk-mps3 {}: a positive number",
        cli.outer_max_jerk_mps3
    );
    let cfg = BridgeConfig {
        app_listen: cli.app_listen,
        autopilot_listen: cli.autopilot_listen,
        vehicle: cli.vehicle.clone(),
        frames: cli.winch.frames(),
        winch_global: cli.winch_global,
        tether: match cli.tether_source {
            TetherMessages::NamedValueFloat => TetherSource::NamedValueFloat {
                length: cli.length_name,
                tension: cli.tension_name,
            },
            TetherMessages::DebugVect => TetherSource::DebugVect {
                name: cli.debug_vect_name,
            },
        },
        max_tether_age: Duration::from_millis(cli.max_tether_age_ms),
        autopilot: cli.autopilot,
        station: cli.tether_station.unwrap_or(leash_mavlink::peer::Peer {
            system: cli.autopilot.system,
            component: None,
            address: None,
        }),
        outer: OuterLoop {
            max_accel: cli.outer_max_accel_mps2,
            max_jerk: cli.outer_max_jerk_mps3,
            ..OuterLoop::default()
        },
        failsafe: Failsafe {
            hold_for: Duration::try_from_secs_f64(cli.failsafe_hold_s)
                .map_err(|e| anyhow::anyhow!("--failsafe-hold-s {}: {e}", cli.failsafe_hold_s))?,
        },
        max_state_age: Duration::from_millis(cli.max_state_age_ms),
        deadline: Duration::from_millis(cli.deadline_ms),
        max_rate_hz: cli.max_rate_hz,
        max_setpoint_hz: cli.max_setpoint_hz,
        max_command_hz: cli.max_command_hz,
        telemetry_hz: cli.telemetry_hz,
        allow: leash_mavlink::policy::Allow::new(&cli.allow).map_err(anyhow::Error::msg)?,
        max_takeoff_m: cli.max_takeoff_m,
        sphere_m: cli.daemon_config.as_deref().map(sphere_of).transpose()?,
        signing_key: cli
            .signing_key_file
            .as_deref()
            .map(leash_mavlink::frame::Signer::key_from_file)
            .transpose()
            .map_err(|e| anyhow::anyhow!("--signing-key-file {e}"))?,
    };
    let mut bridge = Bridge::new(cfg)?;
    // Both sockets are bound and the daemon's client is made: frames are read from here on.
    eprintln!(
        "leash-mavlink: serving vehicle {}: applications on {}, the autopilot on {}",
        cli.vehicle, cli.app_listen, cli.autopilot_listen
    );
    let start = Instant::now();
    let mut printed = Instant::now();
    loop {
        bridge.poll()?;
        if printed.elapsed() >= Duration::from_secs(1) {
            eprintln!("leash-mavlink: {}", bridge.counters());
            printed = Instant::now();
        }
        if cli
            .duration_s
            .is_some_and(|d| start.elapsed().as_secs_f64() >= d)
        {
            eprintln!("leash-mavlink: {}", bridge.counters());
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::sphere_of;

    #[test]
    fn the_sphere_comes_from_the_daemons_filter_table_and_a_bad_one_is_named() {
        let dir = std::env::temp_dir().join(format!("leash-sphere-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let at = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            sphere_of(&p)
        };
        let l13 = at("13.toml", "[daemon]\nvehicles = [\"a\"]\n").unwrap();
        let l30 = at("30.toml", "[filter.barrier]\nl-max-m = 30.0\n").unwrap();
        assert!(12.0 < l13 && l13 < 13.0, "L_eff {l13} of the default 13 m");
        assert!(29.0 < l30 && l30 < 30.0, "L_eff {l30} of 30 m");
        let bad = at("bad.toml", "[filter.barrier]\nl-max-m = -1.0\n").unwrap_err();
        assert!(bad.to_string().contains("barrier.l-max-m"), "{bad}");
        let unknown = at("unknown.toml", "[filter.barrier]\nno-such-key = 1\n").unwrap_err();
        assert!(unknown.to_string().contains("no-such-key"), "{unknown}");
        assert!(sphere_of(&dir.join("missing.toml")).is_err());
        let _ = std::fs::remove_dir_all(dir);
    }
}
