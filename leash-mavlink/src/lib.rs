//! `leash-mavlink`: a MAVLink bridge between an offboard application (or a ground station) and
//! PX4 or ArduPilot that filters the application's local setpoints through the Leash daemon.
//! Frames and conventions: [`convert`]; the bridge: [`bridge`]; what it does with each
//! message: [`policy`]; who is who on the autopilot's side: [`peer`].

pub mod bridge;
pub mod convert;
pub mod frame;
pub mod identify;
pub mod peer;
pub mod policy;
