//! The receiver (`swarmsign listen`): neighbour poses in, decoded messages out.
//!
//! ```text
//! source task (MAVLink ODOMETRY | UDP JSON lines | replay file | camera frames)
//!     -> SourceEvent channel (each pose with its neighbour: a tag id, a UDP sender's "id")
//!     -> Gate per neighbour (bad input counted, logged once per kind, skipped)
//!     -> LiveDecoder (each neighbour's newest 12 s on the 30 Hz grid, every stride; the
//!        neighbours due together in one inference batch) -> MessageTracker per neighbour
//!     -> Report (neighbour, codebook meaning) -> Sinks (stdout / UDP JSON lines, STATUSTEXT +
//!        NAMED_VALUE_INT)
//! ```
//!
//! Pieces: [`sources`] (the inputs), [`input`] (what is refused and counted), [`live`] (online
//! decoding), [`sinks`] (the outputs). [`listen`] runs them until the source ends or `stop` is
//! raised.

pub mod attitude;
pub mod ego;
pub mod input;
pub mod live;
mod protobuf;
pub mod recording;
pub mod sinks;
pub mod sources;

use std::collections::BTreeMap;

use tokio::sync::{mpsc, watch};

use crate::decoder::{DecodeConfig, Decoder, DecoderError};
use crate::kineme::codebook::Codebook;
use input::{Gate, InputStats};
use live::LiveDecoder;
pub use live::NeighbourId;
pub use sinks::{Report, Sinks};
pub use sources::{EstimatorId, Source, SourceEvent};

/// Settings of a listener.
#[derive(Debug, Clone)]
pub struct ListenConfig {
    /// Windowing and message extraction.
    pub decode: DecodeConfig,
    /// Live samples arriving later than this (s) are stale. Default 1.
    pub max_delay_s: f64,
    /// Names the decoded kinemes.
    pub codebook: Codebook,
    /// The camera's attitude: world-frame codebooks need it to name directions, and from a
    /// receiving drone's telemetry it takes the drone's own motion out of the poses.
    pub camera: Option<attitude::CameraAttitude>,
    /// What of the receiving drone's own motion is taken out of live poses, with a
    /// [`attitude::CameraAttitude::Vehicle`] camera (default: attitude and position).
    pub ego_motion: ego::EgoMotion,
    /// How long after its capture a live pose reaches the listener (s): the receiver's attitude
    /// is looked up at the capture. Default 0.05 (a camera pipeline's 30-80 ms).
    pub pose_latency_s: f64,
}

/// Seconds between two live windows: a kineme is reported within a stride or so of the moment
/// the model can see it ended (measured on recorded demos, tools/train/demo_eval.py: at 0.5 s the
/// median report came 0.2 s later than at 0.25 s).
pub const LIVE_STRIDE_S: f64 = 0.25;

/// Share of the codebook's kineme duration below which a segment is a kineme seen in part.
/// The windows that see a kineme begin see its first seconds, and the model reads those poorly:
/// in a recorded demo (tools/train/demo_eval.py), segments of 3 to 6 s of an 8 s kineme were
/// misread or reported before the kineme ended, while whole kinemes' segments covered 7.6 s or
/// more.
pub const MIN_SEGMENT_SHARE: f64 = 0.8;

impl ListenConfig {
    /// The live settings for `codebook`: windows every [`LIVE_STRIDE_S`], segments of at least
    /// [`MIN_SEGMENT_SHARE`] of the codebook's kineme duration and of its smallest kineme's size
    /// ([`Codebook::smallest_kineme_m`]), stale after 1 s.
    pub fn new(codebook: Codebook) -> Self {
        let mut decode = DecodeConfig::default();
        decode.window.stride_s = LIVE_STRIDE_S;
        decode.messages.min_segment_s = MIN_SEGMENT_SHARE * codebook.duration_s;
        decode.messages.min_size_m = codebook.smallest_kineme_m();
        Self {
            decode,
            max_delay_s: 1.0,
            codebook,
            camera: None,
            ego_motion: ego::EgoMotion::default(),
            pose_latency_s: 0.05,
        }
    }
}

/// What a listener did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ListenSummary {
    /// Input counters.
    pub input: InputStats,
    /// Windows decoded (all neighbours).
    pub windows: u64,
    /// Inference calls: the windows of neighbours due together go in one.
    pub batches: u64,
    /// The neighbours seen (tag ids, UDP senders' ids).
    pub neighbours: Vec<NeighbourId>,
    /// Every report, in order.
    pub reports: Vec<Report>,
}

#[allow(clippy::too_many_arguments)]
async fn report(
    neighbour: NeighbourId,
    message: crate::decoder::Message,
    decoded_at_s: f64,
    cfg: &ListenConfig,
    stabiliser: Option<&ego::Stabiliser>,
    sinks: &Sinks,
    summary: &mut ListenSummary,
) {
    // Stabilised poses are in the stabiliser's reference frame; otherwise the camera's
    // attitude when the kineme is reported (receivers hover while they watch).
    let camera = match stabiliser {
        Some(s) => s.camera_to_ned(),
        None => cfg
            .camera
            .as_ref()
            .and_then(attitude::CameraAttitude::camera_to_ned),
    };
    let meaning = match cfg.codebook.decode_message(&message, camera.as_ref()) {
        Ok(m) => Some(m),
        Err(e @ crate::kineme::codebook::CodebookError::NeedsAttitude) => {
            tracing::warn!("{} read without a direction: {e}", message.class_name);
            None
        }
        Err(_) => None,
    };
    let r = Report {
        neighbour,
        message,
        meaning,
        decoded_at_s,
    };
    sinks.emit(&r).await;
    summary.reports.push(r);
}

/// Runs a listener on the events of a source until it ends, its channel closes, or `stop` is
/// raised. Fails only if inference fails. The recording, if any, is closed either way.
pub async fn listen(
    decoder: Decoder,
    events: mpsc::Receiver<SourceEvent>,
    sinks: &Sinks,
    cfg: &ListenConfig,
    stop: watch::Receiver<bool>,
) -> Result<ListenSummary, DecoderError> {
    let result = decode_events(decoder, events, sinks, cfg, stop).await;
    sinks.finish_recording();
    result
}

async fn decode_events(
    decoder: Decoder,
    mut events: mpsc::Receiver<SourceEvent>,
    sinks: &Sinks,
    cfg: &ListenConfig,
    mut stop: watch::Receiver<bool>,
) -> Result<ListenSummary, DecoderError> {
    let mut live = LiveDecoder::new(decoder, cfg.decode.clone());
    // each neighbour's stream is ordered and fresh on its own
    let mut gates: BTreeMap<NeighbourId, Gate> = BTreeMap::new();
    let mut summary = ListenSummary::default();
    let mut stabiliser = match &cfg.camera {
        Some(attitude::CameraAttitude::Vehicle { state, mount }) => {
            ego::Stabiliser::new(state.clone(), *mount, cfg.ego_motion, cfg.pose_latency_s)
        }
        _ => None,
    };
    let mut last_t = f64::NAN;
    loop {
        let ev = tokio::select! {
            biased; // fixed order: a lockstep run is repeatable
            ev = events.recv() => ev,
            _ = stop.wait_for(|s| *s) => None,
        };
        if let Some(s) = stabiliser.as_mut() {
            s.observe_telemetry();
        }
        let (neighbour, sample, received_s) = match ev {
            None | Some(SourceEvent::End) => break,
            Some(SourceEvent::Bad(kind, why)) => {
                summary.input.skip(kind, &why);
                continue;
            }
            Some(SourceEvent::Frame { t_s, image, tags }) => {
                sinks.record(|rec| rec.frame(t_s, &image, &tags));
                continue;
            }
            Some(SourceEvent::Pose {
                neighbour,
                sample,
                received_s,
            }) => (neighbour, sample, received_s),
        };
        let gate = gates
            .entry(neighbour)
            .or_insert_with(|| Gate::new(cfg.max_delay_s));
        if let Err((kind, why)) = gate.check(&sample, received_s) {
            summary.input.skip(kind, &why);
            continue;
        }
        // A live pose is taken into the stabiliser's frame; a replay is decoded as recorded.
        let sample = match (stabiliser.as_mut(), received_s) {
            (Some(s), Some(_)) => match s.stabilise(&sample, tokio::time::Instant::now()) {
                Ok(steady) => steady,
                Err(why) => {
                    summary.input.skip(input::BadInput::NoOwnPose, &why);
                    continue;
                }
            },
            _ => sample,
        };
        summary.input.accepted += 1;
        sinks.record(|rec| rec.pose(neighbour, &sample));
        sinks.keep_pose(neighbour, &sample);
        for (n, message) in live.push(neighbour, sample)? {
            report(
                n,
                message,
                sample.t_s,
                cfg,
                stabiliser.as_ref(),
                sinks,
                &mut summary,
            )
            .await;
        }
        last_t = sample.t_s;
    }
    for (n, message) in live.finish()? {
        report(
            n,
            message,
            last_t,
            cfg,
            stabiliser.as_ref(),
            sinks,
            &mut summary,
        )
        .await;
    }

    summary.windows = live.windows();
    summary.batches = live.batches();
    summary.neighbours = live.neighbours().collect();
    Ok(summary)
}
