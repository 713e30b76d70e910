//! swarmsign: drones that talk by flying.
//!
//! A transmitter flies a small planar gesture (a *kineme*) whose shape, size and plane normal carry a
//! message; a receiver watches its pose and decodes it. This crate holds every piece of that chain;
//! the `swarmsign` binary only parses arguments and calls it.
//!
//! ```
//! use swarmsign::kineme::{KinemeSpec, Shape};
//! use swarmsign::traj::plan_kineme;
//! use nalgebra::{Point3, Vector3};
//!
//! let spec = KinemeSpec::new(Shape::Star, 0.8, Vector3::y(), 0.0, 6.0, Point3::new(0.0, 0.0, -1.5)).unwrap();
//! let traj = plan_kineme(&spec).unwrap();
//! assert!((traj.duration() - 6.0).abs() < 1e-9);
//! ```
#![deny(missing_docs)]

pub mod bench;
pub mod camera;
pub mod dataset;
pub mod decoder;
pub mod demo;
pub mod eval;
pub mod fence;
pub mod flight;
pub mod frames;
pub mod kineme;
pub mod mav;
pub mod mocap;
pub mod plan;
pub mod plot;
pub mod receiver;
pub mod sim;
pub mod traj;
