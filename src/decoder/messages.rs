//! From per-window model outputs to messages, each kineme reported once.
//!
//! Per decoded window:
//! 1. the class is the arg-max of `softmax(class_logits)`; class 0 (non-communicative) or a
//!    probability under `min_probability` (default 0.5) gives nothing;
//! 2. the per-pose segmentation is the arg-max of `seg_logits`; runs of the predicted class
//!    separated by holes of at most `merge_gap_s` (default 0.2 s) are merged, and the longest run is
//!    the kineme's segment; it must last at least `min_segment_s` (default 2 s; the shortest kineme
//!    is 3 s);
//! 3. the segment is *complete* when it starts at least `edge_margin_s` (default 0.3 s) after the
//!    window's first pose and ends as long before its last: non-kineme poses are seen on both sides.
//!    Only a complete segment is reported, with the window's class, probability and size; start
//!    and end are the times of the segment's first and last poses;
//! 4. the size is, by default ([`SizeSource::Segment`]), measured on the segment's positions and
//!    the `edge_margin_s` of poses either side ([`super::size`]); the head's size is kept as
//!    `model_size_m`;
//! 5. the normal is, by default ([`NormalSource::Segment`]), the PCA normal of the positions in the
//!    segment, signed by the traversal (or facing the camera for the sign-free shapes), as
//!    [`crate::eval::pca`] computes it: on the operating-domain test set that is measured far more
//!    accurate than the shipped model's normal head (models/trajdecoder.md). The head's normal is
//!    kept in the message as `model_normal`, and is the normal when no poses are given;
//! 6. overlapping windows see the same kineme many times: a segment that overlaps another by
//!    more than `overlap_fraction` (default 0.5) of the shorter of the two is the same kineme
//!    (one motion carries one message), reported once. By default (`hold_s = 0`) the first
//!    complete sighting is reported at once. With `hold_s > 0` it is held until `hold_s` of
//!    stream after its segment's end: a later sighting of the same kineme replaces it when its
//!    segment ends more than `extend_s` (default 0.3 s) later (it saw more of the kineme, which
//!    the held one saw in part), or else when its class probability is higher; and a window whose
//!    segment runs into its last poses while overlapping the held one (the kineme goes on: the
//!    held segment ended early) keeps it held one more `hold_s`, up to `max_hold_s` (default 4 s)
//!    after its end. Measured on recorded demos (tools/train/demo_eval.py), waiting for 0.3 s of
//!    stillness after the segment (`edge_margin_s`) and reading segments of at least 80 % of the
//!    codebook's duration (`receiver::MIN_SEGMENT_SHARE`) made the first sighting as right as a
//!    held one, 0.2 s sooner: a hold shorter than `edge_margin_s` never holds anything.
//!
//! A kineme longer than the window minus both margins can never be complete, and is not reported.

use serde::Serialize;

use nalgebra::Vector3;

use super::model::{NUM_CLASSES, POSE_DIM};
use super::size::segment_size;
use super::Outputs;
use crate::eval::pca::pca_normal;
use crate::kineme::CLASS_NAMES;

/// Message extraction settings.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageConfig {
    /// Smallest class probability reported. Default 0.5.
    pub min_probability: f32,
    /// Shortest segment reported (s). Default 2.0.
    pub min_segment_s: f64,
    /// Holes in the segmentation bridged when finding the segment (s). Default 0.2.
    pub merge_gap_s: f64,
    /// Non-kineme time required at both ends of the window for a complete segment (s). Default 0.3.
    pub edge_margin_s: f64,
    /// Overlap (fraction of the shorter segment) above which two sightings are one kineme. Default 0.5.
    pub overlap_fraction: f64,
    /// Where the reported normal comes from. Default [`NormalSource::Segment`].
    pub normal_from: NormalSource,
    /// Where the reported size comes from. Default [`SizeSource::Segment`].
    pub size_from: SizeSource,
    /// Stream time after a sighting's segment end during which a surer sighting replaces it (s).
    /// Default 0: report the first complete sighting (see the module docs).
    pub hold_s: f64,
    /// A sighting of the held kineme that ends this much later replaces it (s). Default 0.3.
    pub extend_s: f64,
    /// Longest hold after the held segment's end, however long the kineme seems to go on (s).
    /// Default 4.0.
    pub max_hold_s: f64,
    /// A sighting smaller than this (m) is no kineme: a vehicle's wander in a hover, seen as a
    /// small shape. Default 0 (any size); the listener takes it from its codebook
    /// ([`crate::kineme::codebook::Codebook::smallest_kineme_m`]).
    pub min_size_m: f64,
}

/// Where a message's size comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SizeSource {
    /// Measured on the segmented positions ([`super::size::segment_size`]).
    Segment,
    /// The model's size head.
    Model,
}

/// Where a message's plane normal comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormalSource {
    /// The PCA normal of the segmented poses, signed by the traversal (see the module docs).
    Segment,
    /// The model's normal head.
    Model,
}

impl Default for MessageConfig {
    fn default() -> Self {
        Self {
            min_probability: 0.5,
            min_segment_s: 2.0,
            merge_gap_s: 0.2,
            edge_margin_s: 0.3,
            overlap_fraction: 0.5,
            normal_from: NormalSource::Segment,
            size_from: SizeSource::Segment,
            hold_s: 0.0,
            extend_s: 0.3,
            max_hold_s: 4.0,
            min_size_m: 0.0,
        }
    }
}

/// A decoded kineme.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Message {
    /// Class id (1..=9).
    pub class_id: u8,
    /// Class name.
    pub class_name: String,
    /// Class probability (softmax of the class logits).
    pub probability: f32,
    /// Size (the kineme spec's size; m), see [`SizeSource`].
    pub size_m: f32,
    /// The model's size head (m).
    pub model_size_m: f32,
    /// Unit plane normal, observer frame (see [`NormalSource`]).
    pub normal: [f32; 3],
    /// The model's normal head, observer frame.
    pub model_normal: [f32; 3],
    /// Time of the segment's first pose (s, stream clock).
    pub start_s: f64,
    /// Time of the segment's last pose (s).
    pub end_s: f64,
    /// Start of the window that reported it (s).
    pub window_start_s: f64,
}

impl Message {
    /// One JSON object on one line.
    pub fn to_json_line(&self) -> String {
        serde_json::to_string(self).expect("serialisable")
    }
}

/// A table for people, one message a line.
pub fn format_table(messages: &[Message]) -> String {
    let mut s = format!(
        "{:>9} {:>9}  {:<11} {:>5} {:>7}  {:<24}\n",
        "start_s", "end_s", "class", "prob", "size_m", "normal"
    );
    for m in messages {
        s.push_str(&format!(
            "{:>9.2} {:>9.2}  {:<11} {:>5.2} {:>7.3}  [{:+.2}, {:+.2}, {:+.2}]\n",
            m.start_s,
            m.end_s,
            m.class_name,
            m.probability,
            m.size_m,
            m.normal[0],
            m.normal[1],
            m.normal[2]
        ));
    }
    s
}

/// Numerically stable softmax.
pub fn softmax(logits: &[f32]) -> Vec<f32> {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = logits.iter().map(|x| (x - m).exp()).collect();
    let z: f32 = e.iter().sum();
    e.into_iter().map(|x| x / z).collect()
}

/// Index of the largest value (first on ties).
pub fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

/// The longest run of `class` in `labels` after bridging holes of at most `merge_gap` samples,
/// as inclusive `(first, last)` indices.
pub fn longest_run(labels: &[u8], class: u8, merge_gap: usize) -> Option<(usize, usize)> {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for (i, &l) in labels.iter().enumerate() {
        if l != class {
            continue;
        }
        match runs.last_mut() {
            Some(r) if i - r.1 <= merge_gap + 1 => r.1 = i,
            _ => runs.push((i, i)),
        }
    }
    runs.into_iter()
        .max_by_key(|r| (r.1 - r.0, usize::MAX - r.0))
}

/// The positions of poses `a..=b` (features of 9 per pose, position first).
fn segment_positions(poses: &[f32], a: usize, b: usize) -> Vec<Vector3<f64>> {
    poses
        .chunks_exact(POSE_DIM)
        .skip(a)
        .take(b + 1 - a)
        .map(|f| Vector3::new(f64::from(f[0]), f64::from(f[1]), f64::from(f[2])))
        .collect()
}

/// Turns window outputs, pushed in time order, into messages (online: call [`push`] as windows
/// are decoded, and [`take_new`] to collect what became complete).
///
/// [`push`]: MessageTracker::push
/// [`take_new`]: MessageTracker::take_new
#[derive(Debug, Clone)]
pub struct MessageTracker {
    cfg: MessageConfig,
    rate_hz: f64,
    reported: Vec<Message>,
    new_from: usize,
    held: Option<Held>,
}

/// The sighting waiting for a surer one, and the stream time it is reported at.
#[derive(Debug, Clone)]
struct Held {
    message: Message,
    due_s: f64,
}

/// What one window shows.
enum Sighting {
    /// A kineme with non-kineme poses on both sides.
    Complete(Message),
    /// A kineme that runs into the window's last poses: `(start_s, end_s)` of its segment.
    Ongoing(f64, f64),
}

impl MessageTracker {
    /// A tracker for windows sampled at `rate_hz`.
    pub fn new(cfg: MessageConfig, rate_hz: f64) -> Self {
        Self {
            cfg,
            rate_hz,
            reported: Vec::new(),
            new_from: 0,
            held: None,
        }
    }

    fn same_span(&self, a: (f64, f64), b: (f64, f64)) -> bool {
        let overlap = a.1.min(b.1) - a.0.max(b.0);
        let shorter = (a.1 - a.0).min(b.1 - b.0);
        overlap > self.cfg.overlap_fraction * shorter
    }

    fn same_kineme(&self, a: &Message, b: &Message) -> bool {
        self.same_span((a.start_s, a.end_s), (b.start_s, b.end_s))
    }

    /// Reports the sighting still held, if any (the stream ended).
    pub fn report_held(&mut self) -> Option<Message> {
        let m = self.held.take()?.message;
        self.reported.push(m.clone());
        Some(m)
    }

    fn hold(&self, message: Message) -> Held {
        Held {
            due_s: message.end_s + self.cfg.hold_s,
            message,
        }
    }

    /// The held sighting after a later complete sighting `m` of the same kineme.
    fn merge(&self, held: Held, m: Message) -> Held {
        if m.end_s > held.message.end_s + self.cfg.extend_s {
            self.hold(m)
        } else if m.probability > held.message.probability {
            Held {
                message: m,
                due_s: held.due_s,
            }
        } else {
            held
        }
    }

    /// What window `i` of `out`, starting at `window_start_s`, shows: a complete, new kineme, or
    /// nothing. `poses` are the window's model input (`window × 9` features, position first), for
    /// the segment's normal; without them the model's normal is used. Returns the message if one
    /// was reported.
    pub fn push(
        &mut self,
        window_start_s: f64,
        out: &Outputs,
        i: usize,
        poses: Option<&[f32]>,
    ) -> Option<Message> {
        let window_end_s = window_start_s + (out.window as f64 - 1.0) / self.rate_hz;
        let mut done = None;
        match self.sighting(window_start_s, out, i, poses) {
            Some(Sighting::Complete(m)) => {
                // a kineme already reported is dropped; the held one stays held
                let seen = self.reported.iter().any(|r| self.same_kineme(r, &m));
                match self.held.take() {
                    held if seen => self.held = held,
                    Some(h) if self.same_kineme(&h.message, &m) => {
                        self.held = Some(self.merge(h, m));
                    }
                    Some(h) => {
                        // another kineme: the held one is over
                        self.held = Some(h);
                        done = self.report_held();
                        self.held = Some(self.hold(m));
                    }
                    None => self.held = Some(self.hold(m)),
                }
            }
            Some(Sighting::Ongoing(start_s, end_s)) => {
                let (hold, max_hold) = (self.cfg.hold_s, self.cfg.max_hold_s);
                let goes_on = self.held.as_ref().is_some_and(|h| {
                    end_s > h.message.end_s
                        && self.same_span((h.message.start_s, h.message.end_s), (start_s, end_s))
                });
                if let (true, Some(h)) = (goes_on, self.held.as_mut()) {
                    h.due_s = h
                        .due_s
                        .max(window_end_s + hold)
                        .min(h.message.end_s + max_hold.max(hold));
                }
            }
            None => {}
        }
        if self.held.as_ref().is_some_and(|h| window_end_s >= h.due_s) {
            // at most one message per window: a replaced-and-due pair cannot both be due
            done = done.or_else(|| self.report_held());
        }
        done
    }

    fn sighting(
        &self,
        window_start_s: f64,
        out: &Outputs,
        i: usize,
        poses: Option<&[f32]>,
    ) -> Option<Sighting> {
        let probs = softmax(out.class_logits(i));
        let c = argmax(&probs);
        if c == 0 || probs[c] < self.cfg.min_probability {
            return None;
        }
        let labels: Vec<u8> = out
            .seg_logits(i)
            .chunks_exact(NUM_CLASSES)
            .map(|row| argmax(row) as u8)
            .collect();
        let samples = |s: f64| (s * self.rate_hz).round() as usize;
        let (a, b) = longest_run(&labels, c as u8, samples(self.cfg.merge_gap_s))?;
        if b - a + 1 < samples(self.cfg.min_segment_s).max(1) {
            return None;
        }
        let margin = samples(self.cfg.edge_margin_s).max(1);
        let time = |k: usize| window_start_s + k as f64 / self.rate_hz;
        if a < margin {
            return None;
        }
        if b + margin >= labels.len() {
            return Some(Sighting::Ongoing(time(a), time(b)));
        }
        let model_normal = out.normal(i);
        let model_size_m = out.size[i];
        let segment = poses.map(|p| segment_positions(p, a, b));
        let normal = match (self.cfg.normal_from, &segment) {
            (NormalSource::Segment, Some(pts)) => {
                pca_normal(pts, c as u8, self.rate_hz).map(|n| n.map(|v| v as f32))
            }
            _ => None,
        }
        .unwrap_or(model_normal);
        let size_m = match (self.cfg.size_from, poses) {
            (SizeSource::Segment, Some(p)) => {
                let padded = segment_positions(p, a - margin, b + margin);
                segment_size(&padded, margin, c as u8, self.rate_hz).map(|s| s as f32)
            }
            _ => None,
        }
        .unwrap_or(model_size_m);
        if f64::from(size_m) < self.cfg.min_size_m {
            return None;
        }
        Some(Sighting::Complete(Message {
            class_id: c as u8,
            class_name: CLASS_NAMES[c].to_string(),
            probability: probs[c],
            size_m,
            model_size_m,
            normal,
            model_normal,
            start_s: time(a),
            end_s: time(b),
            window_start_s,
        }))
    }

    /// Messages reported since the last call.
    pub fn take_new(&mut self) -> Vec<Message> {
        let v = self.reported[self.new_from..].to_vec();
        self.new_from = self.reported.len();
        v
    }

    /// All messages reported, in order of end time, the one still held included (the stream
    /// ended).
    pub fn into_messages(mut self) -> Vec<Message> {
        self.report_held();
        self.reported.sort_by(|a, b| a.end_s.total_cmp(&b.end_s));
        self.reported
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_merge_small_holes() {
        let l = [0, 3, 3, 0, 3, 3, 3, 0, 0, 0, 3];
        assert_eq!(longest_run(&l, 3, 1), Some((1, 6)));
        assert_eq!(longest_run(&l, 3, 0), Some((4, 6)));
        assert_eq!(longest_run(&l, 5, 0), None);
    }

    #[test]
    fn softmax_sums_to_one() {
        let p = softmax(&[1000.0, 0.0, 1000.0]);
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(argmax(&p), 0);
    }

    /// A window whose poses 100 to 299 trace a circle of `radius` in the plane x = 1,
    /// counter-clockwise about +x, segmented and classified as a circle (class 2); the model's
    /// heads say 0.45 m and -y.
    fn circle_window(radius: f32) -> (Outputs, Vec<f32>) {
        let mut seg = vec![0f32; 360 * NUM_CLASSES];
        let mut poses = vec![0f32; 360 * POSE_DIM];
        for k in 0..360 {
            let on = (100..300).contains(&k);
            seg[k * NUM_CLASSES + if on { 2 } else { 0 }] = 5.0;
            let th = (k as f32 - 100.0) / 200.0 * std::f32::consts::TAU;
            let p = if on {
                [1.0, radius * th.cos(), 3.0 + radius * th.sin()]
            } else {
                [1.0, radius, 3.0]
            };
            poses[k * POSE_DIM..k * POSE_DIM + 3].copy_from_slice(&p);
        }
        let mut class_logits = vec![0f32; NUM_CLASSES];
        class_logits[2] = 10.0;
        let out = Outputs {
            batch: 1,
            window: 360,
            class_logits,
            seg_logits: seg,
            size: vec![0.45],
            normal: vec![0.0, -1.0, 0.0],
        };
        (out, poses)
    }

    /// A segment the size of a hovering vehicle's wander (a 0.2 m circle) is no kineme when the
    /// codebook's smallest is larger; a 0.6 m one is reported.
    #[test]
    fn a_sighting_smaller_than_the_smallest_kineme_is_not_reported() {
        let cfg = MessageConfig {
            min_size_m: 0.3,
            ..MessageConfig::default()
        };
        let (small, poses) = circle_window(0.1);
        let seen = MessageTracker::new(cfg.clone(), 30.0).push(0.0, &small, 0, Some(&poses));
        assert!(seen.is_none(), "{seen:?}");
        let (large, poses) = circle_window(0.3);
        let seen = MessageTracker::new(cfg, 30.0).push(0.0, &large, 0, Some(&poses));
        assert!(seen.is_some_and(|m| (m.size_m - 0.6).abs() < 0.03));
    }

    #[test]
    fn normal_and_size_come_from_the_segmented_poses() {
        // a 0.3 m-radius circle in the plane x = 1, counter-clockwise about +x; the head says -y
        let (out, poses) = circle_window(0.3);
        let m = MessageTracker::new(MessageConfig::default(), 30.0)
            .push(0.0, &out, 0, Some(&poses))
            .unwrap();
        assert!((m.normal[0] - 1.0).abs() < 1e-4, "{m:?}");
        assert_eq!(m.model_normal, [0.0, -1.0, 0.0]);
        // the size too: a circle 0.6 m across (the head says 0.45)
        assert!((m.size_m - 0.6).abs() < 0.03, "{m:?}");
        assert_eq!(m.model_size_m, 0.45);
        // without poses, or asked for the head's: the model's normal and size
        let m = MessageTracker::new(MessageConfig::default(), 30.0)
            .push(0.0, &out, 0, None)
            .unwrap();
        assert_eq!(m.normal, [0.0, -1.0, 0.0]);
        assert_eq!(m.size_m, 0.45);
        let cfg = MessageConfig {
            normal_from: NormalSource::Model,
            size_from: SizeSource::Model,
            ..MessageConfig::default()
        };
        let m = MessageTracker::new(cfg, 30.0)
            .push(0.0, &out, 0, Some(&poses))
            .unwrap();
        assert_eq!(m.normal, [0.0, -1.0, 0.0]);
        assert_eq!(m.size_m, 0.45);
    }
}
