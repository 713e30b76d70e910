//! Online decoding of every neighbour in view: poses pushed one at a time, each neighbour's
//! newest 12 s decoded every stride, and the windows of all the neighbours due at one instant
//! run through the model in one batch.
//!
//! Per neighbour (a [`Stream`]): the last window of samples (plus one stride and the gap limit,
//! so that the oldest grid point is always bracketed), resampled at each decode onto the model's
//! grid with the offline decoder's code ([`crate::decoder::window`]); the newest full window
//! (when all its grid points are valid) goes to the model, and its outputs to the neighbour's
//! own [`MessageTracker`]: a kineme is reported once, at the first window that sees it complete.
//!
//! Batching: the decode instants lie on one grid for everybody (multiples of the stride on the
//! stream clock), so neighbours seen in the same camera frames come due together. A neighbour
//! reaching an instant *answers* it, with a window or without one (a gap in its grid). A batch
//! holds the answers to one instant; it runs when every neighbour of the previous batch has
//! answered, or when an answer to a later instant comes (the others are late, or gone). So one
//! neighbour is decoded at once, as before, and a neighbour that appears or leaves delays one
//! batch by at most a stride.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use crate::decoder::window::resample;
use crate::decoder::{DecodeConfig, Decoder, DecoderError, Message, MessageTracker, PoseSample};

/// Which transmitter a pose belongs to: a tag id, a UDP sender's `"id"` (0 where a source has
/// one transmitter).
pub type NeighbourId = u32;

/// One neighbour's samples and messages.
struct Stream {
    buffer: VecDeque<PoseSample>,
    tracker: MessageTracker,
    next_due_s: Option<f64>,
}

/// The online decoder of every neighbour.
pub struct LiveDecoder {
    decoder: Decoder,
    cfg: DecodeConfig,
    streams: BTreeMap<NeighbourId, Stream>,
    /// The instant (in strides) the batch being gathered answers, the neighbours that
    /// answered it ...
    instant: Option<i64>,
    answered: BTreeSet<NeighbourId>,
    /// ... those of them with a window (and its start), in the order of `features` ...
    batch: Vec<(NeighbourId, f64)>,
    /// ... and the windows' model input, `[batch, window, 9]`.
    features: Vec<f32>,
    /// Who answered the last batch run: the next one waits for them.
    expected: BTreeSet<NeighbourId>,
    windows: u64,
    batches: u64,
}

impl LiveDecoder {
    /// A live decoder around a loaded model.
    pub fn new(decoder: Decoder, cfg: DecodeConfig) -> Self {
        Self {
            decoder,
            cfg,
            streams: BTreeMap::new(),
            instant: None,
            answered: BTreeSet::new(),
            batch: Vec::new(),
            features: Vec::new(),
            expected: BTreeSet::new(),
            windows: 0,
            batches: 0,
        }
    }

    /// The model.
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    /// Windows decoded so far (all neighbours).
    pub fn windows(&self) -> u64 {
        self.windows
    }

    /// Inference calls so far: fewer than windows where neighbours were batched.
    pub fn batches(&self) -> u64 {
        self.batches
    }

    /// The neighbours seen so far.
    pub fn neighbours(&self) -> impl Iterator<Item = NeighbourId> + '_ {
        self.streams.keys().copied()
    }

    fn window_s(&self) -> f64 {
        let info = self.decoder.info();
        (info.window as f64 - 1.0) / info.rate_hz
    }

    /// Adds a sample of `neighbour` (in time order for that neighbour: the
    /// [`Gate`](super::input::Gate) sees to that) and returns the messages, of any neighbour,
    /// that became complete.
    pub fn push(
        &mut self,
        neighbour: NeighbourId,
        s: PoseSample,
    ) -> Result<Vec<(NeighbourId, Message)>, DecoderError> {
        let (window_s, stride) = (self.window_s(), self.cfg.window.stride_s);
        let keep = window_s + stride + self.cfg.window.gaps.max_gap_s;
        let rate_hz = self.decoder.info().rate_hz;
        let stream = self.streams.entry(neighbour).or_insert_with(|| Stream {
            buffer: VecDeque::new(),
            tracker: MessageTracker::new(self.cfg.messages.clone(), rate_hz),
            next_due_s: None,
        });
        let t = s.t_s;
        stream.buffer.push_back(s);
        while stream.buffer.front().is_some_and(|f| f.t_s < t - keep) {
            stream.buffer.pop_front();
        }
        let first = stream.buffer.front().map_or(t, |f| f.t_s);
        if t - first < window_s || stream.next_due_s.is_some_and(|due| t < due) {
            return Ok(Vec::new());
        }
        // the instant answered, and the next one of the shared grid
        let (instant, next_due_s) = if stride > 0.0 {
            let k = (t / stride).floor();
            (k as i64, (k + 1.0) * stride)
        } else {
            (0, t)
        };
        stream.next_due_s = Some(next_due_s);
        let mut out = Vec::new();
        if self.instant.is_some_and(|i| i != instant) {
            self.run_batch(&mut out)?;
        }
        self.instant = Some(instant);
        self.answered.insert(neighbour);
        if let Some(start) = newest_window(
            &self.streams[&neighbour].buffer,
            &self.decoder,
            &self.cfg,
            &mut self.features,
        ) {
            self.batch.push((neighbour, start));
        }
        if self.expected.is_subset(&self.answered) {
            self.run_batch(&mut out)?;
        }
        Ok(out)
    }

    /// Runs the batch being gathered and hands each window's outputs to its neighbour's
    /// tracker; the messages that became complete go to `out`.
    fn run_batch(&mut self, out: &mut Vec<(NeighbourId, Message)>) -> Result<(), DecoderError> {
        self.instant = None;
        self.expected = std::mem::take(&mut self.answered);
        if self.batch.is_empty() {
            return Ok(());
        }
        let outputs = self.decoder.infer(&self.features)?;
        self.batches += 1;
        self.windows += self.batch.len() as u64;
        let per = self.features.len() / self.batch.len();
        for (i, (n, start)) in std::mem::take(&mut self.batch).into_iter().enumerate() {
            let tracker = &mut self.streams.get_mut(&n).expect("a batched stream").tracker;
            let poses = &self.features[i * per..(i + 1) * per];
            tracker.push(start, &outputs, i, Some(poses));
            out.extend(tracker.take_new().into_iter().map(|m| (n, m)));
        }
        self.features.clear();
        Ok(())
    }

    /// The streams ended: runs the batch being gathered, then reports every message still held
    /// back for a surer sighting.
    pub fn finish(&mut self) -> Result<Vec<(NeighbourId, Message)>, DecoderError> {
        let mut out = Vec::new();
        self.run_batch(&mut out)?;
        for (n, stream) in &mut self.streams {
            out.extend(stream.tracker.report_held().map(|m| (*n, m)));
        }
        Ok(out)
    }
}

/// Appends the model input of the newest full window of `buffer` to `features` and returns its
/// start time; `None` (nothing appended) when the grid is short or has a gap there.
fn newest_window(
    buffer: &VecDeque<PoseSample>,
    decoder: &Decoder,
    cfg: &DecodeConfig,
    features: &mut Vec<f32>,
) -> Option<f64> {
    let info = decoder.info();
    let samples: Vec<PoseSample> = buffer.iter().copied().collect();
    let grid = resample(&samples, info.rate_hz, &cfg.window.gaps);
    let start = grid.len().checked_sub(info.window)?;
    if !grid.valid[start..].iter().all(|v| *v) {
        return None;
    }
    grid.window_features(start, info.window, features);
    Some(grid.time(start))
}
