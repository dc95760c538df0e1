//! The benchmarks' workload, shared by every measurement: the loop modes, the inputs (random
//! envelope states, a flown scenario), how they are stamped, and how a tick is paced.

use client_sdk::prelude::*;
use leash_filter::envelope::{
    Rng, commanded_drum, commanded_envelope_state, envelope_state, nominal_command,
};
use leash_filter::{FilterConfig, SafetyFilter};
use std::time::{Duration, Instant};

/// Loop mode of the daemon and the client.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Event wake-ups on both sides (daemon `wait.mode = "event"`, client `WaitMode::Event`).
    Event,
    /// The defaults: the daemon's hybrid wait and the client's hybrid wait.
    Hybrid,
    /// Busy polling on both sides (`run --spin`, `WaitMode::Spin`).
    Spin,
}

impl Mode {
    /// Name in the report.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Event => "event",
            Self::Hybrid => "hybrid",
            Self::Spin => "spin",
        }
    }

    /// The client's wait in this mode.
    pub fn client_wait(self) -> WaitMode {
        match self {
            Self::Event => WaitMode::Event,
            Self::Hybrid => WaitMode::default(),
            Self::Spin => WaitMode::Spin,
        }
    }

    /// The daemon's `[daemon.wait]` mode (spin is the `--spin` loop instead).
    pub fn daemon_wait(self) -> filter_daemon::daemon::WaitMode {
        match self {
            Self::Event => filter_daemon::daemon::WaitMode::Event,
            Self::Hybrid | Self::Spin => filter_daemon::daemon::WaitMode::Hybrid,
        }
    }
}

/// The benchmark inputs: random envelope states, nominal commands up to 30 m/s².
pub fn envelope_inputs(n: usize) -> Vec<(VehicleState, NominalCommand)> {
    let filter = SafetyFilter::new(FilterConfig::default()).expect("default config is valid");
    let mut rng = Rng::new(2024);
    (0..n)
        .map(|_| (envelope_state(&filter, &mut rng), nominal_command(&mut rng)))
        .collect()
}

/// The benchmark inputs with the tether's rows: a drum Leash commands
/// ([`commanded_drum`]: 30 N working load, 8 N slack floor, 1 m/s, 5 N·m), states of its
/// envelope (taut up to the working load or slack, the drum at any speed it sustains),
/// nominal commands up to 30 m/s² with a nominal torque up to the drum's limit. Returns the
/// configuration with them.
pub fn commanded_envelope_inputs(n: usize) -> (FilterConfig, Vec<(VehicleState, NominalCommand)>) {
    let config = commanded_drum(FilterConfig::default());
    let filter = SafetyFilter::new(config.clone()).expect("the commanded drum's config is valid");
    let mut rng = Rng::new(2025);
    let inputs = (0..n)
        .map(|_| {
            let s = commanded_envelope_state(&filter, &mut rng, 30.0);
            let mut c = nominal_command(&mut rng);
            c.winch_torque_nm = rng.range(-5.0, 5.0);
            (s, c)
        })
        .collect();
    (config, inputs)
}

/// A flight: the states and nominal commands of the `gusty-boundary` scenario flown in process
/// (full plant, 2 m/s gusts, a 10 % mass error, a biased tension sensor, 30 s at the boundary),
/// in order. The stamps are left 0: a client stamps them as it sends (monotonic time), and the
/// in-process loop restamps them 1 ms apart, so that the observer works as it does in the air.
pub fn flight_inputs() -> anyhow::Result<Vec<(VehicleState, NominalCommand)>> {
    let path = plant_sim::data::data_file("scenarios", "gusty-boundary.toml")?;
    let scenario = plant_sim::scenario::Scenario::from_file(&path)?;
    let filter = SafetyFilter::new(scenario.filter_config())?;
    let mut link = plant_sim::sim::FilterLink::InProcess(Box::new(filter));
    let (_, samples) = plant_sim::sim::run(&scenario, &mut link, 1)?;
    Ok(samples
        .iter()
        .map(|x| {
            let state = VehicleState {
                position_m: x.p,
                velocity_mps: x.v,
                attitude_rad: x.euler,
                tether_length_m: x.tether_length_m,
                tether_tension_n: x.tension_n,
                ..VehicleState::default()
            };
            let nominal = NominalCommand {
                accel_mps2: x.u_nom,
                ..NominalCommand::default()
            };
            (state, nominal)
        })
        .collect())
}

/// Input `k` of a benchmark stream: with `restamp`, stamped 1 ms apart in call order (as an
/// autopilot calls the filter), so that the observer updates on every tick.
pub fn stamped(
    k: usize,
    (s, n): &(VehicleState, NominalCommand),
    restamp: bool,
) -> (VehicleState, NominalCommand) {
    if !restamp {
        return (*s, *n);
    }
    let stamp_ns = 1_000_000_000 + k as u64 * 1_000_000;
    let seq = k as u64 + 1;
    (
        VehicleState {
            stamp_ns,
            seq,
            ..*s
        },
        NominalCommand {
            stamp_ns,
            seq,
            ..*n
        },
    )
}

/// Waits for the next tick of `period` (none: returns at once) as an autopilot does: asleep
/// until just before it, then spinning to it.
pub fn pace(next: &mut Instant, period: Option<Duration>) {
    if let Some(p) = period {
        // Sleep to just before the tick, then spin to it: an autopilot sleeps between ticks.
        *next += p;
        let early = next.checked_sub(Duration::from_micros(80)).unwrap_or(*next);
        std::thread::sleep(early.saturating_duration_since(Instant::now()));
        while Instant::now() < *next {
            std::hint::spin_loop();
        }
    }
}
