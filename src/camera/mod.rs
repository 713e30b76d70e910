//! The receiver's eyes (issue 28): camera frames of a transmitter → its pose stream.
//!
//! The transmitter carries an AprilTag 36h11 on its rear face ([`tag`]); the receiver's
//! calibrated camera ([`intrinsics`]) takes grey frames ([`image`]; [`jpeg`] for MJPEG cameras
//! and JPEG files), and [`estimate`] finds the tag in each and solves its 6-DoF pose, which the
//! mount turns into the transmitter's body pose: the [`PoseSample`](crate::decoder::PoseSample)
//! stream every later stage already takes (camera frame, the frame's exposure time); [`track`]
//! follows the transmitters in view through a sequence, a neighbour per tag id ([`sequence`]: a
//! folder of frames and their times).
//! [`render`] draws such frames from known poses, and [`film`] a whole pose stream, for tests,
//! for measuring the estimator, and for the demo; [`v4l2`] takes live frames from a Linux camera.

pub mod estimate;
pub mod film;
pub mod image;
pub mod intrinsics;
pub mod jpeg;
#[cfg(feature = "kornia")]
pub mod kornia;
pub mod measure;
pub mod render;
pub mod sequence;
pub mod tag;
pub mod track;
pub mod v4l2;

pub use estimate::{Detector, TagDetection, TagEstimator};
pub use image::GrayImage;
pub use intrinsics::{CameraModel, Distortion};
pub use render::{RenderSettings, Renderer, Subject};
pub use tag::{TagBitmap, TagMount, TagPose};
pub use track::{FrameReading, Sighting, TagTracker};
