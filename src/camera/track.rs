//! Frames → the pose stream of one transmitter: its tag found in each frame, its pose solved,
//! and the mount turning it into the transmitter's body pose (the decoder's sample).
//!
//! Which transmitter: the tag id asked for, or, when none is, the first id seen, kept from then
//! on (another neighbour's tag later in view does not switch the stream).
//!
//! Which pose: a small tag seen nearly square on has two poses that reproject almost equally
//! well (its normal mirrored about the line of sight, tens of degrees apart). Where the mirror's
//! corner error is within [`AMBIGUOUS_PX`] of the best's, the tracker keeps the one nearer the
//! last pose it reported: an airframe does not flip its attitude between two frames.
//!
//! Where: once found, the tag is searched first in a window around its last corners, at full
//! resolution (the farthest range, at a fraction of a whole frame's cost); only when it is not
//! there is the whole frame searched.

use super::estimate::TagEstimator;
use super::image::GrayImage;
use super::tag::{TagMount, TagPose};
use crate::decoder::PoseSample;

/// Two poses whose RMS corner errors differ by less than this (pixels) are told apart by the
/// pose history, not by the error: the detector's corners are noisier than that.
pub const AMBIGUOUS_PX: f64 = 0.3;

/// What one frame gave.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameReading {
    /// The transmitter's body pose at the frame's time.
    Pose(PoseSample),
    /// The frame was read, but the transmitter's tag is not in it.
    NoTag,
    /// The frame could not be used: why.
    Bad(String),
}

/// Follows one transmitter's tag through frames.
#[derive(Debug)]
pub struct TagTracker {
    estimator: TagEstimator,
    mount: TagMount,
    tag_id: Option<u32>,
    last: Option<TagPose>,
    last_corners: Option<[[f64; 2]; 4]>,
}

/// The search window around a tag's last corners: their box grown by its own size, at least
/// 24 px, on every side.
fn window(corners: &[[f64; 2]; 4]) -> [u32; 4] {
    let (u0, u1) = corners.iter().fold((f64::MAX, f64::MIN), |(a, b), c| (a.min(c[0]), b.max(c[0])));
    let (v0, v1) = corners.iter().fold((f64::MAX, f64::MIN), |(a, b), c| (a.min(c[1]), b.max(c[1])));
    let grow = (u1 - u0).max(v1 - v0).max(24.0);
    let at = |x: f64| x.max(0.0) as u32;
    [at(u0 - grow), at(v0 - grow), at(u1 + grow), at(v1 + grow)]
}

impl TagTracker {
    /// A tracker of tag `tag_id` (`None`: the first seen) on a transmitter mounted as `mount`.
    pub fn new(estimator: TagEstimator, mount: TagMount, tag_id: Option<u32>) -> Self {
        Self {
            estimator,
            mount,
            tag_id,
            last: None,
            last_corners: None,
        }
    }

    /// The tag followed, once known.
    pub fn tag_id(&self) -> Option<u32> {
        self.tag_id
    }

    /// Reads one frame exposed at `t_s` (or the reason it could not be loaded).
    pub fn read(&mut self, t_s: f64, frame: Result<GrayImage, String>) -> FrameReading {
        let frame = match frame {
            Ok(f) => f,
            Err(why) => return FrameReading::Bad(why),
        };
        let near = match (self.last_corners, self.tag_id) {
            (Some(c), Some(id)) => match self.estimator.detect_in(&frame, window(&c)) {
                Ok(found) => found.into_iter().filter(|d| d.id == id).collect(),
                Err(e) => return FrameReading::Bad(e.to_string()),
            },
            _ => Vec::new(),
        };
        let found = if near.is_empty() {
            match self.estimator.detect(&frame) {
                Ok(found) => found,
                Err(e) => return FrameReading::Bad(e.to_string()),
            }
        } else {
            near
        };
        if self.tag_id.is_none() {
            self.tag_id = found.first().map(|d| d.id);
        }
        match self.tag_id.and_then(|id| found.iter().find(|d| d.id == id)) {
            Some(d) => {
                let pose = match (&d.mirror, &self.last) {
                    (Some((mirror, err)), Some(last)) if *err - d.reprojection_px < AMBIGUOUS_PX => {
                        let turn = |p: &TagPose| (last.rotation.inverse() * p.rotation).angle();
                        if turn(mirror) < turn(&d.pose) { *mirror } else { d.pose }
                    }
                    _ => d.pose,
                };
                self.last = Some(pose);
                self.last_corners = Some(d.corners);
                FrameReading::Pose(self.mount.body_pose(t_s, &pose))
            }
            None => {
                self.last_corners = None;
                FrameReading::NoTag
            }
        }
    }
}
