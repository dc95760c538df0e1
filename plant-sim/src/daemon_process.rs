//! A `filter-daemon` child process for one scenario, and where to find its binary.

use crate::scenario::Scenario;
use crate::sim::filter_config;
use anyhow::{Context, bail};
use client_sdk::VehicleId;
use filter_daemon::daemon::DaemonConfig;
use iceoryx2::prelude::PortFactory as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Finds the daemon binary next to the running executable (or, for tests, in the target
/// directory above it); under cargo (`cargo run`, `cargo test`) builds it if it is missing.
pub fn daemon_binary(explicit: &Option<PathBuf>) -> anyhow::Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.clone());
    }
    let exe = std::env::current_exe()?;
    let mut here = exe.with_file_name("filter-daemon");
    // Integration tests run from target/<profile>/deps.
    let deps = exe
        .parent()
        .filter(|p| p.file_name().is_some_and(|n| n == "deps"));
    if let Some(profile_dir) = deps.and_then(|d| d.parent())
        && !here.exists()
    {
        here = profile_dir.join("filter-daemon");
    }
    if let Ok(cargo) = std::env::var("CARGO")
        && !here.exists()
    {
        eprintln!("plant-sim: building filter-daemon ...");
        let profile = if cfg!(debug_assertions) {
            vec![]
        } else {
            vec!["--release"]
        };
        let status = Command::new(cargo)
            .args(["build", "-q", "-p", "filter-daemon"])
            .args(profile)
            .status()?;
        if !status.success() {
            bail!("building filter-daemon failed");
        }
    }
    if !here.exists() {
        bail!(
            "filter-daemon not found at {}; build it (cargo build --release -p filter-daemon) or pass --daemon",
            here.display()
        );
    }
    Ok(here)
}

/// A filter-daemon child process serving one vehicle with the scenario's filter configuration;
/// killed when dropped, stopped cleanly (SIGTERM, exit 0 checked) by [`DaemonChild::stop`].
#[derive(Debug)]
pub struct DaemonChild {
    child: Child,
    log: PathBuf,
}

impl DaemonChild {
    pub fn start(
        binary: &Path,
        scenario: &Scenario,
        vehicle: &str,
        dir: &Path,
    ) -> anyhow::Result<Self> {
        let mut cfg = DaemonConfig::default();
        cfg.daemon.vehicles = vec![vehicle.to_owned()];
        cfg.filter = filter_config(scenario);
        cfg.daemon.clock = filter_daemon::daemon::DaemonClock::Stamps;
        // Lockstep runs faster than real time, so state age is measured in wall time: keep the
        // default; the loop publishes the state right before each command.
        let config_path = dir.join(format!("{}-daemon.toml", scenario.name));
        std::fs::write(&config_path, toml::to_string(&cfg)?)?;
        let log = dir.join(format!("{}-daemon.log", scenario.name));
        let child = Command::new(binary)
            .args(["run", "--config"])
            .arg(&config_path)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log)?)
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        let mut me = Self { child, log };
        me.wait_ready(vehicle)?;
        Ok(me)
    }

    fn wait_ready(&mut self, vehicle: &str) -> anyhow::Result<()> {
        let node = iceoryx2::prelude::NodeBuilder::new()
            .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
            .create::<iceoryx2::prelude::ipc::Service>()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let id = VehicleId::new(vehicle)?;
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait()? {
                let log = std::fs::read_to_string(&self.log).unwrap_or_default();
                bail!("filter-daemon exited at start ({status}):\n{log}");
            }
            let svc = client_sdk::transport::VehicleServices::open_or_create(&node, &id)?;
            if svc.filtered.dynamic_config().number_of_publishers() > 0 {
                return Ok(());
            }
            if start.elapsed() > Duration::from_secs(20) {
                bail!(
                    "filter-daemon did not come up within 20 s (log: {})",
                    self.log.display()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The daemon's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// `kill -9`: the daemon dies without any clean-up, as in a crash.
    pub fn kill_hard(mut self) -> anyhow::Result<()> {
        self.child.kill()?;
        self.child.wait()?;
        Ok(())
    }

    pub fn stop(mut self) -> anyhow::Result<()> {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let status = self.child.wait()?;
        if !status.success() {
            bail!("filter-daemon did not stop cleanly: {status}");
        }
        Ok(())
    }
}

impl Drop for DaemonChild {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
