//! The real-time service around the filter: iceoryx2 ports, the event loop, the watchdog,
//! latency histograms and diagnostics.
//!
//! Threading: one thread serves every vehicle of the daemon. Each vehicle has its own ports and
//! its own `SafetyFilter` (its own Clarabel workspace), so vehicles share no state; their ticks
//! are serialised, which bounds one vehicle's extra latency by the others' solve times (each
//! bounded by `solver.time-limit-us`). On a 2-core companion computer this keeps one core free
//! for the autopilot; run one daemon per vehicle (the systemd template unit) to isolate vehicles.

pub mod config;
pub mod housekeeping;
pub mod latency;
pub mod realtime;
pub mod runner;
pub mod vehicle;
pub mod wait;

pub use config::{DaemonClock, DaemonConfig, DaemonParams, WaitMode, WaitParams};
pub use runner::{Daemon, LoopMode, RunOptions, RunningDaemon, StopHandle, spawn};
pub use vehicle::VehicleWorker;
