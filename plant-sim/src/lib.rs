//! `plant-sim`: the tethered UAV of the paper (6-DOF rigid body, taut-only tether, winch) flown
//! by the paper's backstepping autopilot, closing the loop through Leash in-process or through a
//! real `filter-daemon`. The model and its deviations from the paper are in MODEL.md; the
//! scenario format in SCENARIOS.md.

pub mod controller;
pub mod daemon_process;
pub mod data;
pub mod output;
pub mod palette;
pub mod plant;
pub mod scenario;
pub mod sim;
pub mod sitl;
pub mod sweep;
pub mod sweep_report;
