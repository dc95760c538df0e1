//! A `filter-daemon` child process: find the binary, start it with a configuration, and wait
//! until it serves every vehicle. The one helper the simulator, the benchmarks and the tests use.
//!
//! ```no_run
//! use filter_daemon::daemon::DaemonConfig;
//! use filter_daemon::process::{DaemonLaunch, daemon_binary};
//! # fn main() -> anyhow::Result<()> {
//! let mut cfg = DaemonConfig::default();
//! cfg.daemon.vehicles = vec!["uav1".into()];
//! let daemon = DaemonLaunch::new(daemon_binary(None)?, cfg, "/tmp/uav1-daemon.toml")
//!     .log("/tmp/uav1-daemon.log")
//!     .spawn()?; // returns once leash/uav1/filtered has the daemon's publisher
//! daemon.stop()?; // SIGTERM, then checks the exit status
//! # Ok(())
//! # }
//! ```

use crate::daemon::DaemonConfig;
use anyhow::{Context, bail};
use iceoryx2::prelude::*;
use leash_contract::VehicleId;
use leash_transport::transport::VehicleServices;
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Finds the `filter-daemon` binary: `explicit` when given; else next to the running executable
/// (installed binaries sit side by side), or in the profile directory above `deps/` (integration
/// tests and benches). Under cargo (`CARGO` set) it builds a missing binary in the caller's
/// profile first.
pub fn daemon_binary(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(p) = explicit {
        if !p.exists() {
            bail!("filter-daemon binary {} does not exist", p.display());
        }
        return Ok(p.to_owned());
    }
    let exe = std::env::current_exe()?;
    let mut here = exe.with_file_name("filter-daemon");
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
        eprintln!("building filter-daemon ...");
        let mut build = Command::new(cargo);
        build.args(["build", "-q", "-p", "filter-daemon"]);
        if !cfg!(debug_assertions) {
            build.arg("--release");
        }
        if !build.status()?.success() {
            bail!("building filter-daemon failed");
        }
    }
    if !here.exists() {
        bail!(
            "filter-daemon not found at {}; build it (cargo build --release -p filter-daemon) or pass its path",
            here.display()
        );
    }
    Ok(here)
}

/// How to start a daemon: the binary, its configuration (written to `config_path`), extra
/// arguments, where its log goes and how long it may take to come up.
#[derive(Debug, Clone)]
pub struct DaemonLaunch {
    binary: PathBuf,
    /// The configuration to write to `config_path`; `None`: the file is there already.
    config: Option<DaemonConfig>,
    config_path: PathBuf,
    args: Vec<OsString>,
    env: Vec<(OsString, OsString)>,
    log: Option<PathBuf>,
    ready_within: Duration,
}

impl DaemonLaunch {
    /// A daemon serving `config.daemon.vehicles` with `config`, written to `config_path`.
    pub fn new(
        binary: impl Into<PathBuf>,
        config: DaemonConfig,
        config_path: impl Into<PathBuf>,
    ) -> Self {
        Self {
            binary: binary.into(),
            config: Some(config),
            config_path: config_path.into(),
            args: Vec::new(),
            env: vec![("RUST_LOG".into(), "info".into())],
            log: None,
            ready_within: Duration::from_secs(20),
        }
    }

    /// A daemon started with an existing configuration file, left as it is.
    pub fn with_config_file(binary: impl Into<PathBuf>, config_path: impl Into<PathBuf>) -> Self {
        let mut me = Self::new(binary, DaemonConfig::default(), config_path);
        me.config = None;
        me
    }

    /// One more command-line argument after `run --config FILE` (`--spin`, `--rt`, ...).
    pub fn arg(mut self, arg: impl Into<OsString>) -> Self {
        self.args.push(arg.into());
        self
    }

    /// An environment variable for the child.
    pub fn env(mut self, key: impl Into<OsString>, value: impl Into<OsString>) -> Self {
        self.env.push((key.into(), value.into()));
        self
    }

    /// The daemon's stderr (its log) goes to this file; without it, nowhere.
    pub fn log(mut self, path: impl Into<PathBuf>) -> Self {
        self.log = Some(path.into());
        self
    }

    /// How long [`DaemonLaunch::spawn`] waits for the daemon to serve (20 s by default).
    pub fn ready_within(mut self, within: Duration) -> Self {
        self.ready_within = within;
        self
    }

    /// Writes the configuration, starts the daemon and returns once every configured vehicle's
    /// `filtered` service has the daemon's publisher. Fails with the daemon's log when it exits
    /// first, and after [`DaemonLaunch::ready_within`].
    pub fn spawn(self) -> anyhow::Result<DaemonProcess> {
        let config = match &self.config {
            Some(cfg) => {
                std::fs::write(&self.config_path, toml::to_string(cfg)?)
                    .with_context(|| format!("cannot write {}", self.config_path.display()))?;
                cfg.clone()
            }
            // Read here only to learn the vehicles; the daemon reads it again and owns errors.
            None => DaemonConfig::from_file(&self.config_path)?,
        };
        let vehicles = config
            .daemon
            .vehicles
            .iter()
            .map(|v| VehicleId::new(v).with_context(|| format!("vehicle {v:?}")))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let stderr = match &self.log {
            Some(p) => Stdio::from(
                std::fs::File::create(p)
                    .with_context(|| format!("cannot create {}", p.display()))?,
            ),
            None => Stdio::null(),
        };
        let mut command = Command::new(&self.binary);
        command
            .arg("run")
            .arg("--config")
            .arg(&self.config_path)
            .args(&self.args)
            .envs(self.env.iter().map(|(k, v)| (k, v)))
            .stdout(Stdio::null())
            .stderr(stderr);
        let child = command
            .spawn()
            .with_context(|| format!("cannot start {}", self.binary.display()))?;
        let mut process = DaemonProcess {
            child,
            log: self.log,
        };
        process.wait_serving(&vehicles, self.ready_within)?;
        Ok(process)
    }
}

/// A running daemon child: killed when dropped, stopped cleanly by [`DaemonProcess::stop`].
#[derive(Debug)]
pub struct DaemonProcess {
    child: Child,
    log: Option<PathBuf>,
}

impl DaemonProcess {
    fn wait_serving(&mut self, vehicles: &[VehicleId], within: Duration) -> anyhow::Result<()> {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
        let start = Instant::now();
        let mut pending: Vec<&VehicleId> = vehicles.iter().collect();
        while !pending.is_empty() {
            if let Some(status) = self.child.try_wait()? {
                bail!(
                    "filter-daemon exited at start ({status}):\n{}",
                    self.log_text()
                );
            }
            let mut still = Vec::with_capacity(pending.len());
            for id in pending {
                let svc = VehicleServices::open_or_create(&node, id)?;
                if svc.filtered.dynamic_config().number_of_publishers() == 0 {
                    still.push(id);
                }
            }
            pending = still;
            if !pending.is_empty() {
                if start.elapsed() > within {
                    bail!(
                        "filter-daemon did not serve {} within {within:?}:\n{}",
                        pending[0],
                        self.log_text()
                    );
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        Ok(())
    }

    /// The daemon's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// What the daemon has logged so far (empty without [`DaemonLaunch::log`]).
    pub fn log_text(&self) -> String {
        self.log
            .as_ref()
            .and_then(|p| std::fs::read_to_string(p).ok())
            .unwrap_or_default()
    }

    /// The exit status when the daemon has exited, without waiting.
    pub fn try_wait(&mut self) -> anyhow::Result<Option<ExitStatus>> {
        Ok(self.child.try_wait()?)
    }

    /// Sends `signal` (`libc::SIGTERM`, ...) to the daemon.
    pub fn signal(&self, signal: i32) {
        // SAFETY: signalling our own child process.
        unsafe { libc::kill(self.child.id() as i32, signal) };
    }

    /// Waits for the daemon to exit, at most `within`.
    pub fn wait_exit(&mut self, within: Duration) -> anyhow::Result<ExitStatus> {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status);
            }
            if start.elapsed() > within {
                bail!("filter-daemon did not exit within {within:?}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// `kill -9`: the daemon dies without any clean-up, as in a crash.
    pub fn kill_hard(mut self) -> anyhow::Result<()> {
        self.child.kill()?;
        self.child.wait()?;
        Ok(())
    }

    /// SIGTERM, then a check that the daemon exited with status 0 within 10 s.
    pub fn stop(mut self) -> anyhow::Result<()> {
        self.signal(libc::SIGTERM);
        let status = self.wait_exit(Duration::from_secs(10))?;
        if !status.success() {
            bail!(
                "filter-daemon did not stop cleanly: {status}\n{}",
                self.log_text()
            );
        }
        Ok(())
    }
}

impl Drop for DaemonProcess {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            // A clean stop first (so the daemon removes its iceoryx2 resources), then the hard way.
            self.signal(libc::SIGTERM);
            if self.wait_exit(Duration::from_secs(5)).is_err() {
                let _ = self.child.kill();
                let _ = self.child.wait();
            }
        }
    }
}
