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
    about = "Filters offboard MAVLink setpoints through Leash"
)]
struct Cli {
    /// Where the offboard application or ground station sends to.
    #[arg(long, default_value = "127.0.0.1:14550")]
    app_listen: SocketAddr,
    /// Where the autopilot sends its MAVLink stream to (PX4 SITL's offboard link: 14540).
    #[arg(long, default_value = "127.0.0.1:14540")]
    autopilot_listen: SocketAddr,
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
    /// The autopilot's system id.
    #[arg(long, default_value_t = 1)]
    target_system: u8,
    /// The autopilot's component id.
    #[arg(long, default_value_t = 1)]
    target_component: u8,
    /// How long the failsafe hold (zero velocity, current yaw) lasts before the bridge falls
    /// silent and the autopilot's own failsafe takes over (GUID_TIMEOUT, COM_OF_LOSS_T), s.
    #[arg(long, default_value_t = 2.0)]
    failsafe_hold_s: f64,
    /// Rate the bridge asks the autopilot to stream LOCAL_POSITION_NED and ATTITUDE at, Hz.
    #[arg(long, default_value_t = 50.0)]
    telemetry_hz: f64,
    /// Oldest vehicle state filtered with, ms.
    #[arg(long, default_value_t = 100)]
    max_state_age_ms: u64,
    /// Daemon round-trip deadline, ms.
    #[arg(long, default_value_t = 20)]
    deadline_ms: u64,
    /// Datagrams per second accepted from each side.
    #[arg(long, default_value_t = 2000)]
    max_rate_hz: u32,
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
    let cfg = BridgeConfig {
        app_listen: cli.app_listen,
        autopilot_listen: cli.autopilot_listen,
        vehicle: cli.vehicle,
        frames: cli.winch.frames(),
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
        target: (cli.target_system, cli.target_component),
        outer: OuterLoop::default(),
        failsafe: Failsafe {
            hold_for: Duration::try_from_secs_f64(cli.failsafe_hold_s)
                .map_err(|e| anyhow::anyhow!("--failsafe-hold-s {}: {e}", cli.failsafe_hold_s))?,
        },
        max_state_age: Duration::from_millis(cli.max_state_age_ms),
        deadline: Duration::from_millis(cli.deadline_ms),
        max_rate_hz: cli.max_rate_hz,
        telemetry_hz: cli.telemetry_hz,
    };
    let mut bridge = Bridge::new(cfg)?;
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
