//! What a receiver saw and decoded, as an MCAP file (`listen --mcap FILE`): Foxglove and other
//! robotics viewers open it as it is.
//!
//! Every message is JSON with a JSON Schema, named after Foxglove's own schemas where one fits,
//! so that its panels know what to draw:
//!
//! | topic | schema | what |
//! | --- | --- | --- |
//! | `/camera/image` | `foxglove.RawImage` (mono8) | each camera frame (frame sources) |
//! | `/camera/tags` | `foxglove.ImageAnnotations` | each tag found: its outline and id |
//! | `/neighbours/<id>/pose` | `foxglove.PoseInFrame` | each pose given to the decoder (frame `camera`) |
//! | `/messages` | `swarmsign.Report` | each decoded message: neighbour, word, level, direction, its segment's times |
//!
//! Times: the stream's own (a frame's exposure, a pose's sample time, a report's decode time) in
//! nanoseconds; times before 0 s are written as 0.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use serde_json::json;

use super::live::NeighbourId;
use super::sinks::Report;
use crate::camera::GrayImage;
use crate::decoder::PoseSample;

/// Why a recording failed.
#[derive(Debug, thiserror::Error)]
#[error("MCAP recording {path}: {message}")]
pub struct RecordingError {
    /// The file.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// A tag found in a frame, as drawn over it.
#[derive(Debug, Clone, PartialEq)]
pub struct TagOutline {
    /// Its id: the neighbour.
    pub id: u32,
    /// Its corners (pixels).
    pub corners: [[f64; 2]; 4],
}

/// An MCAP file being written.
pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    path: String,
    /// topic → channel id
    channels: BTreeMap<String, u16>,
    sequence: u32,
}

const IMAGE_SCHEMA: &str = r#"{"title":"foxglove.RawImage","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_id":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},
"encoding":{"type":"string"},"step":{"type":"integer"},
"data":{"type":"string","contentEncoding":"base64"}}}"#;

const TAGS_SCHEMA: &str = r#"{"title":"foxglove.ImageAnnotations","type":"object","properties":{
"points":{"type":"array","items":{"type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"type":{"type":"integer"},"points":{"type":"array","items":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}}},
"outline_color":{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}},
"thickness":{"type":"number"}}}},
"texts":{"type":"array","items":{"type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}},
"text":{"type":"string"},"font_size":{"type":"number"},
"text_color":{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}}}}}}"#;

const POSE_SCHEMA: &str = r#"{"title":"foxglove.PoseInFrame","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_id":{"type":"string"},
"pose":{"type":"object","properties":{
"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},
"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}"#;

const REPORT_SCHEMA: &str = r#"{"title":"swarmsign.Report","type":"object","properties":{
"neighbour":{"type":"integer"},"class_name":{"type":"string"},"probability":{"type":"number"},
"size_m":{"type":"number"},"normal":{"type":"array","items":{"type":"number"}},
"start_s":{"type":"number"},"end_s":{"type":"number"},"decoded_at_s":{"type":"number"},
"meaning":{"type":["object","null"]}}}"#;

/// Nanoseconds of a stream time (s), clamped at 0.
fn nanos(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

/// A Foxglove `time` of a stream time (s).
fn stamp(t_s: f64) -> serde_json::Value {
    let ns = nanos(t_s);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// Standard base64 (RFC 4648, with padding): how JSON carries a RawImage's bytes.
fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Recorder({})", self.path)
    }
}

impl Recorder {
    /// Creates (or replaces) the file.
    pub fn create(path: &Path) -> Result<Self, RecordingError> {
        let err = |message: String| RecordingError {
            path: path.display().to_string(),
            message,
        };
        let file = File::create(path).map_err(|e| err(e.to_string()))?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .create(BufWriter::new(file))
            .map_err(|e| err(e.to_string()))?;
        Ok(Self {
            writer,
            path: path.display().to_string(),
            channels: BTreeMap::new(),
            sequence: 0,
        })
    }

    fn err(&self, e: impl std::fmt::Display) -> RecordingError {
        RecordingError {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn write(
        &mut self,
        topic: &str,
        schema: (&str, &str),
        t_s: f64,
        msg: &serde_json::Value,
    ) -> Result<(), RecordingError> {
        let channel = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let schema_id = self
                    .writer
                    .add_schema(schema.0, "jsonschema", schema.1.as_bytes())
                    .map_err(|e| self.err(e))?;
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "json", &BTreeMap::new())
                    .map_err(|e| self.err(e))?;
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: nanos(t_s),
            publish_time: nanos(t_s),
        };
        let data = serde_json::to_vec(msg).expect("serialisable");
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| self.err(e))
    }

    /// A camera frame exposed at `t_s` and the tags found in it.
    pub fn frame(
        &mut self,
        t_s: f64,
        image: &GrayImage,
        tags: &[TagOutline],
    ) -> Result<(), RecordingError> {
        let raw = json!({
            "timestamp": stamp(t_s),
            "frame_id": "camera",
            "width": image.width,
            "height": image.height,
            "encoding": "mono8",
            "step": image.width,
            "data": base64(&image.pixels),
        });
        self.write(
            "/camera/image",
            ("foxglove.RawImage", IMAGE_SCHEMA),
            t_s,
            &raw,
        )?;
        let green = json!({"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0});
        let outlines: Vec<serde_json::Value> = tags
            .iter()
            .map(|t| {
                json!({
                    "timestamp": stamp(t_s),
                    "type": 2, // LINE_LOOP
                    "points": t.corners.iter().map(|c| json!({"x": c[0], "y": c[1]})).collect::<Vec<_>>(),
                    "outline_color": green,
                    "thickness": 2.0,
                })
            })
            .collect();
        let labels: Vec<serde_json::Value> = tags
            .iter()
            .map(|t| {
                let top = t.corners.iter().map(|c| c[1]).fold(f64::MAX, f64::min);
                let left = t.corners.iter().map(|c| c[0]).fold(f64::MAX, f64::min);
                json!({
                    "timestamp": stamp(t_s),
                    "position": {"x": left, "y": top - 4.0},
                    "text": format!("tag {}", t.id),
                    "font_size": 12.0,
                    "text_color": green,
                })
            })
            .collect();
        let annotations = json!({"points": outlines, "texts": labels});
        self.write(
            "/camera/tags",
            ("foxglove.ImageAnnotations", TAGS_SCHEMA),
            t_s,
            &annotations,
        )
    }

    /// A pose of `neighbour` given to the decoder (camera frame).
    pub fn pose(&mut self, neighbour: NeighbourId, s: &PoseSample) -> Result<(), RecordingError> {
        let [x, y, z] = s.position_m;
        let [qw, qx, qy, qz] = s.quat_wxyz;
        let msg = json!({
            "timestamp": stamp(s.t_s),
            "frame_id": "camera",
            "pose": {
                "position": {"x": x, "y": y, "z": z},
                "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
            },
        });
        let topic = format!("/neighbours/{neighbour}/pose");
        self.write(&topic, ("foxglove.PoseInFrame", POSE_SCHEMA), s.t_s, &msg)
    }

    /// A decoded message.
    pub fn report(&mut self, r: &Report) -> Result<(), RecordingError> {
        let msg = serde_json::to_value(r).expect("serialisable");
        self.write(
            "/messages",
            ("swarmsign.Report", REPORT_SCHEMA),
            r.decoded_at_s,
            &msg,
        )
    }

    /// Writes the summary and index and closes the file.
    pub fn finish(mut self) -> Result<(), RecordingError> {
        self.writer.finish().map(drop).map_err(|e| self.err(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_the_rfc_vectors() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded, "{plain:?}");
        }
        assert_eq!(base64(&[0xff, 0xfe, 0x00]), "//4A");
    }

    #[test]
    fn stream_times_become_nanoseconds() {
        assert_eq!(nanos(1.5), 1_500_000_000);
        assert_eq!(nanos(-2.0), 0);
        assert_eq!(stamp(3.25), json!({"sec": 3, "nsec": 250_000_000}));
    }
}
