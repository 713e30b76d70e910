//! swarmsign: drones that talk by flying.
//!
//! This worktree holds the MAVLink side: [`mav`] (links, telemetry, commands, parameters, autopilot
//! adapters) and [`sim`] (a simulated PX4 / ArduPilot autopilot speaking MAVLink over UDP).
#![deny(missing_docs)]

pub mod mav;
pub mod sim;
