//! Where decoded messages go: JSON lines on stdout or to a UDP peer, a STATUSTEXT and a
//! NAMED_VALUE_INT to the autopilot or GCS, an MCAP recording (with the frames and poses that led
//! to them), and (for the demo and tests) a channel.
//!
//! NAMED_VALUE_INT `kineme` = class id × 100 + size level × 10 + direction code (right 0,
//! left 1, up 2, down 3, toward 4, away 5), so a GCS script can act on one integer; the value is
//! -1 when the codebook could not name the message. Neighbour 0 (a source with one transmitter)
//! is `kineme`, neighbour N `kineme<N>` (tag ids fit the field's 10 characters), and its
//! STATUSTEXT names it: `kineme 7: orbit L2 up`.

use std::net::SocketAddr;
use std::sync::Mutex;

use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::live::NeighbourId;
use super::recording::{Recorder, RecordingError};
use crate::decoder::Message;
use crate::kineme::codebook::{CodebookMessage, Direction};
use crate::mav::dialect::{MavSeverity, NAMED_VALUE_INT_DATA};
use crate::mav::link::Link;
use crate::mav::{statustext, MavMessage};

/// A decoded message as reported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Who sent it (a tag id, a UDP sender's `"id"`; 0 for a source of one transmitter).
    pub neighbour: NeighbourId,
    /// What the model decoded.
    #[serde(flatten)]
    pub message: Message,
    /// The codebook's reading of it (word, level, direction), if any.
    pub meaning: Option<CodebookMessage>,
    /// Stream time of the newest sample when it was decoded (s): `decoded_at_s - end_s` is the
    /// decoding latency on the stream clock.
    pub decoded_at_s: f64,
}

impl Report {
    /// The NAMED_VALUE_INT value (see the module docs).
    pub fn code(&self) -> i32 {
        match &self.meaning {
            Some(m) => {
                let d = Direction::ALL
                    .iter()
                    .position(|d| *d == m.direction)
                    .expect("listed") as i32;
                i32::from(self.message.class_id) * 100 + (m.level as i32) * 10 + d
            }
            None => -1,
        }
    }

    /// One human line: `orbit L2 up (circle p=0.93)`.
    pub fn summary(&self) -> String {
        match &self.meaning {
            Some(m) => format!(
                "{} L{} {} ({} p={:.2})",
                m.word,
                m.level,
                m.direction.name(),
                self.message.class_name,
                self.message.probability
            ),
            None => format!(
                "{} p={:.2}",
                self.message.class_name, self.message.probability
            ),
        }
    }
}

/// The outputs of a listener.
#[derive(Debug, Default)]
pub struct Sinks {
    /// JSON lines on stdout.
    pub stdout: bool,
    /// JSON lines to this UDP peer.
    pub udp: Option<(UdpSocket, SocketAddr)>,
    /// STATUSTEXT + NAMED_VALUE_INT on this link.
    pub mavlink: Option<Link>,
    /// Every report, for whoever runs the listener in-process.
    pub channel: Option<mpsc::UnboundedSender<Report>>,
    /// Start of the listener (NAMED_VALUE_INT `time_boot_ms`).
    pub started: Option<Instant>,
    /// What was seen and decoded, recorded as MCAP ([`super::recording`]); a failed write is
    /// logged and ends the recording, never the listener.
    pub recording: Mutex<Option<Recorder>>,
    /// Every pose given to the decoder (after the receiver's own motion is taken out), as the
    /// JSON lines `listen --replay` reads; a failed write is logged and ends it.
    pub poses: Mutex<Option<std::io::BufWriter<std::fs::File>>>,
}

impl Sinks {
    /// A UDP output: binds an ephemeral local port towards `peer`.
    pub async fn udp_to(peer: SocketAddr) -> std::io::Result<(UdpSocket, SocketAddr)> {
        let bind = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        Ok((UdpSocket::bind(bind).await?, peer))
    }

    /// Sends a report everywhere configured. Output failures are logged, never fatal: the
    /// listener keeps decoding.
    pub async fn emit(&self, r: &Report) {
        let line = serde_json::to_string(r).expect("serialisable");
        if self.stdout {
            println!("{line}");
        }
        if let Some((sock, peer)) = &self.udp {
            if let Err(e) = sock.send_to(format!("{line}\n").as_bytes(), peer).await {
                tracing::warn!("message output to udp {peer}: {e}");
            }
        }
        if let Some(link) = &self.mavlink {
            let ms = self.started.map_or(0, |s| s.elapsed().as_millis() as u32);
            let (label, who) = match r.neighbour {
                0 => ("kineme".to_string(), String::new()),
                n => (format!("kineme{n}"), format!(" {n}:")),
            };
            let mut name = [0u8; 10];
            let len = label.len().min(name.len());
            name[..len].copy_from_slice(&label.as_bytes()[..len]);
            let msgs = [
                statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("kineme{who} {}", r.summary()),
                ),
                MavMessage::NAMED_VALUE_INT(NAMED_VALUE_INT_DATA {
                    time_boot_ms: ms,
                    value: r.code(),
                    name: name.into(),
                }),
            ];
            for m in msgs {
                if let Err(e) = link.send(m).await {
                    tracing::warn!("message output to MAVLink: {e}");
                }
            }
        }
        if let Some(tx) = &self.channel {
            let _ = tx.send(r.clone());
        }
        self.record(|rec| rec.report(r));
    }

    /// Writes to the recording, if there is one; the first failure ends it (logged).
    pub fn record(&self, write: impl FnOnce(&mut Recorder) -> Result<(), RecordingError>) {
        let mut slot = self.recording.lock().expect("recording lock");
        if let Some(rec) = slot.as_mut() {
            if let Err(e) = write(rec) {
                tracing::warn!("{e}; recording stopped");
                *slot = None;
            }
        }
    }

    /// Appends a decoded pose to [`Sinks::poses`], if it is kept.
    pub fn keep_pose(&self, neighbour: NeighbourId, s: &crate::decoder::PoseSample) {
        use std::io::Write as _;
        let mut slot = self.poses.lock().expect("poses lock");
        if let Some(file) = slot.as_mut() {
            let mut line = serde_json::json!({"t": s.t_s, "p": s.position_m, "q": s.quat_wxyz});
            if neighbour != 0 {
                line["id"] = neighbour.into();
            }
            if let Err(e) = writeln!(file, "{line}") {
                tracing::warn!("writing the decoded poses: {e}; no more are kept");
                *slot = None;
            }
        }
    }

    /// Closes the recording (its index and summary) and the kept poses, if there are any.
    pub fn finish_recording(&self) {
        use std::io::Write as _;
        if let Some(Err(e)) = self
            .poses
            .lock()
            .expect("poses lock")
            .take()
            .map(|mut f| f.flush())
        {
            tracing::warn!("writing the decoded poses: {e}");
        }
        let taken = self.recording.lock().expect("recording lock").take();
        if let Some(Err(e)) = taken.map(Recorder::finish) {
            tracing::warn!("{e}");
        }
    }
}
