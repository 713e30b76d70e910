//! Frames → the pose streams of the transmitters in view: their tags found in each frame, their
//! poses solved, and the mount turning each into its transmitter's body pose (the decoder's
//! sample). A tag id is a neighbour.
//!
//! Which transmitters: the tag ids asked for, or, when none are, every tag36h11 tag seen.
//!
//! Which pose: a small tag seen nearly square on has two poses that reproject almost equally
//! well (its normal mirrored about the line of sight, tens of degrees apart). Where the mirror's
//! corner error is within [`AMBIGUOUS_PX`] of the best's, the tracker keeps the one nearer the
//! last pose it reported for that tag: an airframe does not flip its attitude between two frames.
//!
//! Where: once found, a tag is searched first in a window around its last corners, at full
//! resolution (the farthest range, at a fraction of a whole frame's cost). The whole frame is
//! searched when a tag asked for is not where it was, and, when every tag is wanted, every
//! [`DISCOVER_EVERY`] frames too, for transmitters that came into view.

use std::collections::{BTreeMap, BTreeSet};

use super::estimate::{TagDetection, TagEstimator};
use super::image::GrayImage;
use super::tag::{TagMount, TagPose};
use crate::decoder::PoseSample;

/// Two poses whose RMS corner errors differ by less than this (pixels) are told apart by the
/// pose history, not by the error: the detector's corners are noisier than that.
pub const AMBIGUOUS_PX: f64 = 0.3;

/// With every tag wanted, the whole frame is searched for new ones this often (frames): half a
/// second at 30 frames/s, against the decoder's 12 s window.
pub const DISCOVER_EVERY: u64 = 15;

/// A transmitter found in a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Sighting {
    /// Its tag id: which neighbour.
    pub id: u32,
    /// Its body pose at the frame's time.
    pub sample: PoseSample,
    /// Its tag's corners (pixels of the undistorted frame).
    pub corners: [[f64; 2]; 4],
}

/// What one frame gave.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameReading {
    /// The transmitters found, by tag id.
    Poses(Vec<Sighting>),
    /// The frame was read, but none of the tags wanted is in it.
    NoTag,
    /// The frame could not be used: why.
    Bad(String),
}

/// What the tracker remembers of one tag.
#[derive(Debug, Clone, Default)]
struct Track {
    last: Option<TagPose>,
    /// Its corners in the last frame it was found in; `None` once lost.
    corners: Option<[[f64; 2]; 4]>,
}

/// Follows the transmitters' tags through frames.
#[derive(Debug)]
pub struct TagTracker {
    estimator: TagEstimator,
    mount: TagMount,
    /// The ids wanted; empty: all.
    wanted: BTreeSet<u32>,
    tracks: BTreeMap<u32, Track>,
    frames: u64,
}

/// The search window around a tag's last corners: their box grown by its own size, at least
/// 24 px, on every side.
fn window(corners: &[[f64; 2]; 4]) -> [u32; 4] {
    let (u0, u1) = corners
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), c| (a.min(c[0]), b.max(c[0])));
    let (v0, v1) = corners
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), c| (a.min(c[1]), b.max(c[1])));
    let grow = (u1 - u0).max(v1 - v0).max(24.0);
    let at = |x: f64| x.max(0.0) as u32;
    [at(u0 - grow), at(v0 - grow), at(u1 + grow), at(v1 + grow)]
}

impl TagTracker {
    /// A tracker of the tags `tag_ids` (empty: every tag seen) on transmitters mounted as
    /// `mount`.
    pub fn new(estimator: TagEstimator, mount: TagMount, tag_ids: &[u32]) -> Self {
        Self {
            estimator,
            mount,
            wanted: tag_ids.iter().copied().collect(),
            tracks: BTreeMap::new(),
            frames: 0,
        }
    }

    /// The tags seen so far.
    pub fn seen(&self) -> impl Iterator<Item = u32> + '_ {
        self.tracks.keys().copied()
    }

    fn wants(&self, id: u32) -> bool {
        self.wanted.is_empty() || self.wanted.contains(&id)
    }

    /// Reads one frame exposed at `t_s` (or the reason it could not be loaded).
    pub fn read(&mut self, t_s: f64, frame: Result<GrayImage, String>) -> FrameReading {
        let frame = match frame {
            Ok(f) => f,
            Err(why) => return FrameReading::Bad(why),
        };
        let frame_index = self.frames;
        self.frames += 1;
        let mut found: BTreeMap<u32, TagDetection> = BTreeMap::new();
        let windows: Vec<(u32, [u32; 4])> = self
            .tracks
            .iter()
            .filter_map(|(id, t)| t.corners.map(|c| (*id, window(&c))))
            .collect();
        for (id, roi) in windows {
            match self.estimator.detect_in(&frame, roi) {
                Ok(near) => found.extend(near.into_iter().filter(|d| d.id == id).map(|d| (id, d))),
                Err(e) => return FrameReading::Bad(e.to_string()),
            }
        }
        let missing = if self.wanted.is_empty() {
            self.tracks
                .iter()
                .any(|(id, t)| t.corners.is_some() && !found.contains_key(id))
                || found.is_empty()
                || frame_index.is_multiple_of(DISCOVER_EVERY)
        } else {
            self.wanted.iter().any(|id| !found.contains_key(id))
        };
        if missing {
            match self.estimator.detect(&frame) {
                Ok(all) => {
                    for d in all.into_iter().filter(|d| self.wants(d.id)) {
                        found.entry(d.id).or_insert(d);
                    }
                }
                Err(e) => return FrameReading::Bad(e.to_string()),
            }
        }
        for track in self.tracks.values_mut() {
            track.corners = None; // lost, unless found again below
        }
        if found.is_empty() {
            return FrameReading::NoTag;
        }
        let poses = found
            .into_values()
            .map(|d| {
                let track = self.tracks.entry(d.id).or_default();
                let pose = disambiguate(&d, track.last.as_ref());
                track.last = Some(pose);
                track.corners = Some(d.corners);
                Sighting {
                    id: d.id,
                    sample: self.mount.body_pose(t_s, &pose),
                    corners: d.corners,
                }
            })
            .collect();
        FrameReading::Poses(poses)
    }
}

/// The detection's pose, or its mirror where the two fit the corners about equally well and the
/// mirror is nearer the tag's last pose.
fn disambiguate(d: &TagDetection, last: Option<&TagPose>) -> TagPose {
    match (&d.mirror, last) {
        (Some((mirror, err)), Some(last)) if *err - d.reprojection_px < AMBIGUOUS_PX => {
            let turn = |p: &TagPose| (last.rotation.inverse() * p.rotation).angle();
            if turn(mirror) < turn(&d.pose) {
                *mirror
            } else {
                d.pose
            }
        }
        _ => d.pose,
    }
}
