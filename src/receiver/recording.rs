//! What a receiver saw and decoded, as an MCAP file (`listen --mcap FILE`): Foxglove and other
//! robotics viewers open it as it is.
//!
//! Frames, tags and poses are Foxglove's own schemas in protobuf (their descriptors in
//! `foxglove/`, written by tools/interop/foxglove_descriptors.py), the encoding both Foxglove
//! and Rerun (whose MCAP importer reads Foxglove's schemas in protobuf only) turn into images and
//! poses; the decoded messages are JSON with a JSON Schema:
//!
//! | topic | schema | what |
//! | --- | --- | --- |
//! | `/camera/image` | `foxglove.CompressedImage` (JPEG) | each camera frame (frame sources), grey |
//! | `/camera/tags` | `foxglove.ImageAnnotations` | each tag found: its outline and id |
//! | `/neighbours/<id>/pose` | `foxglove.PoseInFrame` | each pose given to the decoder (frame `camera`) |
//! | `/messages` | `swarmsign.Report` (JSON) | each decoded message: neighbour, word, level, direction, its segment's times |
//!
//! Frames are JPEG at quality [`JPEG_QUALITY`], about a tenth of their raw size (JSON's base64
//! of the raw grey frame was 410 kB a frame, 12 MB/s at 30 frames/s); `--record DIR` keeps the
//! exact frames where they matter.
//!
//! Times: the stream's own (a frame's exposure, a pose's sample time, a report's decode time) in
//! nanoseconds; times before 0 s are written as 0.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use super::live::NeighbourId;
use super::protobuf::{timestamp, Message};
use super::sinks::Report;
use crate::camera::GrayImage;
use crate::decoder::PoseSample;

/// The recorded frames' JPEG quality.
pub const JPEG_QUALITY: u8 = 90;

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

/// A channel's schema: its name, encoding and data, and its messages' encoding.
struct Schema {
    name: &'static str,
    encoding: &'static str,
    data: &'static [u8],
    message_encoding: &'static str,
}

/// One of Foxglove's schemas, in protobuf.
const fn foxglove(name: &'static str, descriptors: &'static [u8]) -> Schema {
    Schema {
        name,
        encoding: "protobuf",
        data: descriptors,
        message_encoding: "protobuf",
    }
}

const IMAGE: Schema = foxglove(
    "foxglove.CompressedImage",
    include_bytes!("foxglove/CompressedImage.fds"),
);
const TAGS: Schema = foxglove(
    "foxglove.ImageAnnotations",
    include_bytes!("foxglove/ImageAnnotations.fds"),
);
const POSE: Schema = foxglove(
    "foxglove.PoseInFrame",
    include_bytes!("foxglove/PoseInFrame.fds"),
);
const REPORT: Schema = Schema {
    name: "swarmsign.Report",
    encoding: "jsonschema",
    data: REPORT_SCHEMA.as_bytes(),
    message_encoding: "json",
};

const REPORT_SCHEMA: &str = r#"{"title":"swarmsign.Report","type":"object","properties":{
"neighbour":{"type":"integer"},"class_name":{"type":"string"},"probability":{"type":"number"},
"size_m":{"type":"number"},"normal":{"type":"array","items":{"type":"number"}},
"start_s":{"type":"number"},"end_s":{"type":"number"},"decoded_at_s":{"type":"number"},
"meaning":{"type":["object","null"]}}}"#;

/// `foxglove.PointsAnnotation.Type.LINE_LOOP`.
const LINE_LOOP: u64 = 2;

/// Nanoseconds of a stream time (s), clamped at 0.
fn nanos(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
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
        schema: &Schema,
        t_s: f64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let channel = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let schema_id = self
                    .writer
                    .add_schema(schema.name, schema.encoding, schema.data)
                    .map_err(|e| self.err(e))?;
                let id = self
                    .writer
                    .add_channel(schema_id, topic, schema.message_encoding, &BTreeMap::new())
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
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))
    }

    /// A camera frame exposed at `t_s` and the tags found in it.
    pub fn frame(
        &mut self,
        t_s: f64,
        image: &GrayImage,
        tags: &[TagOutline],
    ) -> Result<(), RecordingError> {
        let jpeg =
            crate::camera::jpeg::encode_grey(image, JPEG_QUALITY).map_err(|e| self.err(e))?;
        let stamp = timestamp(nanos(t_s));
        let compressed = Message::new()
            .message(1, &stamp)
            .string(4, "camera")
            .bytes(2, &jpeg)
            .string(3, "jpeg");
        self.write("/camera/image", &IMAGE, t_s, &compressed.into_bytes())?;
        let green = Message::new()
            .double(1, 0.1)
            .double(2, 0.9)
            .double(3, 0.2)
            .double(4, 1.0);
        let mut annotations = Message::new().message(5, &stamp);
        for t in tags {
            let mut outline = Message::new().message(1, &stamp).varint(2, LINE_LOOP);
            for c in &t.corners {
                outline = outline.message(3, &Message::new().double(1, c[0]).double(2, c[1]));
            }
            annotations = annotations.message(2, &outline.message(4, &green).double(7, 2.0));
        }
        for t in tags {
            let top = t.corners.iter().map(|c| c[1]).fold(f64::MAX, f64::min);
            let left = t.corners.iter().map(|c| c[0]).fold(f64::MAX, f64::min);
            let label = Message::new()
                .message(1, &stamp)
                .message(2, &Message::new().double(1, left).double(2, top - 4.0))
                .string(3, &format!("tag {}", t.id))
                .double(4, 12.0)
                .message(5, &green);
            annotations = annotations.message(3, &label);
        }
        self.write("/camera/tags", &TAGS, t_s, &annotations.into_bytes())
    }

    /// A pose of `neighbour` given to the decoder (camera frame).
    pub fn pose(&mut self, neighbour: NeighbourId, s: &PoseSample) -> Result<(), RecordingError> {
        let [x, y, z] = s.position_m;
        let [qw, qx, qy, qz] = s.quat_wxyz;
        let position = Message::new().double(1, x).double(2, y).double(3, z);
        let orientation = Message::new()
            .double(1, qx)
            .double(2, qy)
            .double(3, qz)
            .double(4, qw);
        let pose = Message::new()
            .message(1, &timestamp(nanos(s.t_s)))
            .string(2, "camera")
            .message(
                3,
                &Message::new()
                    .message(1, &position)
                    .message(2, &orientation),
            );
        let topic = format!("/neighbours/{neighbour}/pose");
        self.write(&topic, &POSE, s.t_s, &pose.into_bytes())
    }

    /// A decoded message.
    pub fn report(&mut self, r: &Report) -> Result<(), RecordingError> {
        let data = serde_json::to_vec(r).expect("serialisable");
        self.write("/messages", &REPORT, r.decoded_at_s, &data)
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
    fn stream_times_become_nanoseconds() {
        assert_eq!(nanos(1.5), 1_500_000_000);
        assert_eq!(nanos(-2.0), 0);
    }
}
