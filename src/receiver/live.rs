//! Online decoding: poses pushed one at a time, the model run on the newest 12 s every stride.
//!
//! The live decoder keeps the last window of samples (plus one stride and the gap limit, so that
//! the oldest grid point is always bracketed), and each time the stream has advanced by a stride
//! it resamples that buffer onto the model's grid with the same code the offline decoder uses
//! ([`crate::decoder::window`]), decodes the newest full window (when all its grid points are
//! valid), and hands the outputs to a [`MessageTracker`]: a kineme is reported once, at the first
//! window that sees it complete.

use std::collections::VecDeque;

use crate::decoder::window::resample;
use crate::decoder::{DecodeConfig, Decoder, DecoderError, Message, MessageTracker, PoseSample};

/// The online decoder.
pub struct LiveDecoder {
    decoder: Decoder,
    cfg: DecodeConfig,
    buffer: VecDeque<PoseSample>,
    tracker: MessageTracker,
    next_decode_s: Option<f64>,
    windows: u64,
    features: Vec<f32>,
}

impl LiveDecoder {
    /// A live decoder around a loaded model.
    pub fn new(decoder: Decoder, cfg: DecodeConfig) -> Self {
        let tracker = MessageTracker::new(cfg.messages.clone(), decoder.info().rate_hz);
        Self {
            decoder,
            cfg,
            buffer: VecDeque::new(),
            tracker,
            next_decode_s: None,
            windows: 0,
            features: Vec::new(),
        }
    }

    /// The model.
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    /// Windows decoded so far.
    pub fn windows(&self) -> u64 {
        self.windows
    }

    fn window_s(&self) -> f64 {
        let info = self.decoder.info();
        (info.window as f64 - 1.0) / info.rate_hz
    }

    /// Adds a sample (in time order: the [`Gate`](super::input::Gate) sees to that) and returns
    /// the messages that became complete.
    pub fn push(&mut self, s: PoseSample) -> Result<Vec<Message>, DecoderError> {
        let t = s.t_s;
        self.buffer.push_back(s);
        let keep = self.window_s() + self.cfg.window.stride_s + self.cfg.window.gaps.max_gap_s;
        while self.buffer.front().is_some_and(|f| f.t_s < t - keep) {
            self.buffer.pop_front();
        }
        let first = self.buffer.front().map_or(t, |f| f.t_s);
        if t - first < self.window_s() {
            return Ok(Vec::new());
        }
        if self.next_decode_s.is_some_and(|next| t < next) {
            return Ok(Vec::new());
        }
        self.next_decode_s = Some(t + self.cfg.window.stride_s);
        self.decode_newest()?;
        Ok(self.tracker.take_new())
    }

    /// The message still held back for a surer sighting, reported now (the stream ended).
    pub fn finish(&mut self) -> Option<Message> {
        self.tracker.report_held()
    }

    fn decode_newest(&mut self) -> Result<(), DecoderError> {
        let info = self.decoder.info();
        let (rate, window) = (info.rate_hz, info.window);
        let samples: Vec<PoseSample> = self.buffer.iter().copied().collect();
        let grid = resample(&samples, rate, &self.cfg.window.gaps);
        if grid.len() < window {
            return Ok(());
        }
        let start = grid.len() - window;
        if !grid.valid[start..].iter().all(|v| *v) {
            return Ok(());
        }
        self.features.clear();
        grid.window_features(start, window, &mut self.features);
        let out = self.decoder.infer(&self.features)?;
        self.windows += 1;
        self.tracker
            .push(grid.time(start), &out, 0, Some(&self.features));
        Ok(())
    }
}
