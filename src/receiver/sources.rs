//! Where neighbour poses come from: MAVLink ODOMETRY, UDP JSON lines, or a replay file.
//!
//! Each source runs as a task and sends [`SourceEvent`]s down one channel: a sample (with its
//! local receive time for live sources), a piece of bad input (what and why), or the end.
//!
//! - **MAVLink**: ODOMETRY from the pose-estimator component `system_id/component_id` (other
//!   senders' traffic on the link is ignored), in `MAV_FRAME_BODY_FRD` of the receiver: the
//!   neighbour's position and attitude relative to our body (x forward, y right, z down). It is
//!   turned into the camera frame of the decoder (x right, y down, z forward) for a camera that
//!   looks along the body x axis, and the attitude into the decoder's body FLU → camera. Another `frame_id` is bad input. Time: `time_usec`.
//! - **UDP**: datagrams of JSON lines `{"t":..,"p":[x,y,z],"q":[w,x,y,z]}`, camera frame; an
//!   estimator that tracks several transmitters adds `"id": N` (a neighbour per id, 0 if absent).
//! - **Replay**: a CSV (`t,x,y,z,qw,qx,qy,qz`), JSON-lines or `.tlog` file (its ODOMETRY
//!   frames, filtered as for MAVLink), as fast as it can be read or at its own pace.
//! - **Frames**: a folder of camera frames and their times ([`crate::camera::sequence`]); the
//!   transmitters' tags are found in each and their poses solved ([`crate::camera::TagTracker`])
//!   on a blocking thread, a neighbour per tag id. A frame without a tag, or one that cannot be
//!   read, is bad input.
//! - **Camera**: the same, from a live V4L2 camera ([`crate::camera::v4l2`]); after
//!   [`MAX_CAMERA_FAILURES`] failed frames in a row (an unplugged camera) the source ends.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::input::BadInput;
use super::live::NeighbourId;
use super::recording::TagOutline;
use crate::camera::sequence::read_index;
use crate::camera::tag::TAG36H11_IDS;
use crate::camera::v4l2;
use crate::camera::{CameraModel, FrameReading, GrayImage, TagEstimator, TagMount, TagTracker};
use crate::decoder::window::{parse_csv_line, parse_json_line, PoseFormat};
use crate::decoder::PoseSample;
use crate::frames::{camera_from_body, flu_to_frd};
use crate::mav::dialect::{MavFrame, ODOMETRY_DATA};
use crate::mav::frame::Decoder as FrameDecoder;
use crate::mav::link::{Link, LinkAddress, LinkConfig, LinkError};
use crate::mav::tlog::read_tlog;
use crate::mav::MavMessage;

/// What a source delivers.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceEvent {
    /// A parsed sample; `received_s` is the local receive time (s since the listener's epoch)
    /// for a live source.
    Pose {
        /// Whose pose it is (0 for a source of one transmitter).
        neighbour: NeighbourId,
        /// The sample (camera frame).
        sample: PoseSample,
        /// Local receive time, live sources only.
        received_s: Option<f64>,
    },
    /// A camera frame and the tags found in it (from a frame source that keeps its frames,
    /// for a recording); its poses come as `Pose` events after it.
    Frame {
        /// Exposure time (s).
        t_s: f64,
        /// The frame.
        image: Arc<GrayImage>,
        /// The tags found in it.
        tags: Vec<TagOutline>,
    },
    /// Input that could not become a sample.
    Bad(BadInput, String),
    /// The source has nothing more (end of a replay file).
    End,
}

/// Which MAVLink sender is the pose estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EstimatorId {
    /// System id.
    pub system_id: u8,
    /// Component id (the CLI's default is 197, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
    pub component_id: u8,
}

/// A pose source.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// ODOMETRY on a MAVLink link.
    Mavlink {
        /// The link.
        address: LinkAddress,
        /// Whose ODOMETRY to take.
        estimator: EstimatorId,
    },
    /// JSON lines over UDP, received on this address.
    Udp {
        /// `HOST:PORT` to bind.
        bind: String,
    },
    /// A file.
    Replay {
        /// CSV, JSON lines or `.tlog`.
        path: PathBuf,
        /// Whose ODOMETRY to take from a `.tlog`.
        estimator: EstimatorId,
        /// Deliver at the file's own pace instead of at once.
        realtime: bool,
    },
    /// Live frames from a V4L2 camera ([`crate::camera::v4l2`]), at its own pace, at the
    /// calibration's image size.
    Camera {
        /// The device (e.g. /dev/video0).
        device: PathBuf,
        /// The receiver's calibrated camera.
        camera: CameraModel,
        /// The transmitter's tag and where it sits.
        mount: TagMount,
        /// Which tags are neighbours (empty: every tag seen).
        tag_ids: Vec<u32>,
        /// The detector's image decimation.
        decimation: f32,
        /// Also send every `keep_frames`-th frame and its tags; 0: none.
        keep_frames: u32,
    },
    /// Camera frames of the transmitter.
    Frames {
        /// The folder (frames.csv and the frames).
        dir: PathBuf,
        /// The receiver's calibrated camera.
        camera: CameraModel,
        /// The transmitter's tag and where it sits.
        mount: TagMount,
        /// Which tags are neighbours (empty: every tag seen).
        tag_ids: Vec<u32>,
        /// The detector's image decimation ([`crate::camera::estimate::DEFAULT_DECIMATION`]).
        decimation: f32,
        /// Deliver at the frames' own pace instead of as fast as they are read.
        realtime: bool,
        /// Also send every `keep_frames`-th frame and its tags (`SourceEvent::Frame`), for a
        /// recording; 0: none.
        keep_frames: u32,
    },
}

/// Why a source could not start.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The MAVLink link could not be opened.
    #[error("pose link: {0}")]
    Link(#[from] LinkError),
    /// The UDP socket could not be bound.
    #[error("cannot listen for poses on udp {bind}: {source}")]
    Bind {
        /// The address.
        bind: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The frame folder or the camera cannot be used.
    #[error("camera frames: {0}")]
    Frames(String),
    /// The replay file could not be read.
    #[error("cannot read {path}: {problem}")]
    Replay {
        /// The file.
        path: String,
        /// What went wrong.
        problem: String,
    },
}

/// A running source: its task, and for UDP the bound address.
#[derive(Debug)]
pub struct RunningSource {
    /// The task (aborting it stops the source).
    pub task: JoinHandle<()>,
    /// Where a UDP or MAVLink-over-UDP source listens (useful with port 0).
    pub local_addr: Option<std::net::SocketAddr>,
}

/// An ODOMETRY in the receiver's body FRD as a camera-frame sample.
pub fn odometry_sample(o: &ODOMETRY_DATA) -> Result<PoseSample, (BadInput, String)> {
    if o.frame_id != MavFrame::MAV_FRAME_BODY_FRD {
        return Err((
            BadInput::WrongFrame,
            format!(
                "ODOMETRY frame_id {:?}, expected MAV_FRAME_BODY_FRD",
                o.frame_id
            ),
        ));
    }
    let c = camera_from_body();
    let p = c * Vector3::new(f64::from(o.x), f64::from(o.y), f64::from(o.z));
    let q = o.q.map(f64::from);
    let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
    let norm = raw.norm();
    let quat = if norm.is_finite() && norm > 1e-6 {
        // neighbour FRD -> our FRD -> camera, from the decoder's body FLU
        let r = c * UnitQuaternion::from_quaternion(raw).to_rotation_matrix() * flu_to_frd();
        let u = UnitQuaternion::from_rotation_matrix(&r);
        [u.w, u.i, u.j, u.k]
    } else {
        q // passed on as given: the gate refuses it as non-finite or zero
    };
    Ok(PoseSample::new(
        o.time_usec as f64 * 1e-6,
        [p.x, p.y, p.z],
        quat,
    ))
}

/// The sample of an ODOMETRY frame from the estimator, `None` for any other frame. `ids` are the
/// frame header's (system, component).
fn odometry_event(
    msg: &MavMessage,
    ids: (u32, u8),
    want: EstimatorId,
) -> Option<Result<PoseSample, (BadInput, String)>> {
    match msg {
        MavMessage::ODOMETRY(o) if ids == (u32::from(want.system_id), want.component_id) => {
            Some(odometry_sample(o))
        }
        _ => None,
    }
}

fn since(epoch: Instant) -> f64 {
    epoch.elapsed().as_secs_f64()
}

/// Starts a source; events go to `tx` until it ends or the receiver is dropped.
pub async fn start(
    source: &Source,
    tx: mpsc::Sender<SourceEvent>,
    epoch: Instant,
) -> Result<RunningSource, SourceError> {
    match source {
        Source::Mavlink { address, estimator } => {
            let link = Link::open(LinkConfig::new(address.clone())).await?;
            let local_addr = link.local_addr();
            let want = *estimator;
            let task = tokio::spawn(async move {
                let mut sub = link.subscribe();
                loop {
                    let r = match sub.recv(Duration::from_secs(3600)).await {
                        Ok(r) => r,
                        Err(LinkError::Timeout(_)) => continue,
                        Err(_) => return,
                    };
                    let ids = (r.frame.header.system_id, r.frame.header.component_id);
                    let Some(res) = odometry_event(&r.frame.msg, ids, want) else {
                        continue;
                    };
                    let ev = match res {
                        Ok(sample) => SourceEvent::Pose {
                            neighbour: 0,
                            sample,
                            received_s: Some(since(epoch)),
                        },
                        Err((k, why)) => SourceEvent::Bad(k, why),
                    };
                    if tx.send(ev).await.is_err() {
                        return;
                    }
                }
            });
            Ok(RunningSource { task, local_addr })
        }
        Source::Udp { bind } => {
            let sock = UdpSocket::bind(bind)
                .await
                .map_err(|source| SourceError::Bind {
                    bind: bind.clone(),
                    source,
                })?;
            let local_addr = sock.local_addr().ok();
            let task = tokio::spawn(async move {
                let mut buf = vec![0u8; 65536];
                loop {
                    let Ok((n, _from)) = sock.recv_from(&mut buf).await else {
                        return;
                    };
                    let received_s = Some(since(epoch));
                    let text = String::from_utf8_lossy(&buf[..n]);
                    for line in text.lines() {
                        let ev = match parse_json_line(line) {
                            Ok(None) => continue,
                            Ok(Some((neighbour, sample))) => SourceEvent::Pose {
                                neighbour,
                                sample,
                                received_s,
                            },
                            Err(why) => SourceEvent::Bad(BadInput::Malformed, why),
                        };
                        if tx.send(ev).await.is_err() {
                            return;
                        }
                    }
                }
            });
            Ok(RunningSource { task, local_addr })
        }
        Source::Replay {
            path,
            estimator,
            realtime,
        } => {
            let events = read_replay(path, *estimator)?;
            let realtime = *realtime;
            let task = tokio::spawn(async move {
                let start = Instant::now();
                let mut t0 = None;
                for ev in events {
                    if let (true, SourceEvent::Pose { sample, .. }) = (realtime, &ev) {
                        let t0 = *t0.get_or_insert(sample.t_s);
                        let due = Duration::from_secs_f64((sample.t_s - t0).max(0.0));
                        tokio::time::sleep_until(start + due).await;
                    }
                    if tx.send(ev).await.is_err() {
                        return;
                    }
                }
                let _ = tx.send(SourceEvent::End).await;
            });
            Ok(RunningSource {
                task,
                local_addr: None,
            })
        }
        Source::Frames {
            dir,
            camera,
            mount,
            tag_ids,
            decimation,
            realtime,
            keep_frames,
        } => {
            let frames = read_index(dir).map_err(SourceError::Frames)?;
            let realtime = *realtime;
            let mut reader = FrameReader::new(camera, *mount, tag_ids, *decimation, *keep_frames)?;
            let task = tokio::task::spawn_blocking(move || {
                let mut tracker = reader.tracker();
                let start = std::time::Instant::now();
                for f in &frames {
                    if realtime {
                        let due = Duration::from_secs_f64((f.t_s - frames[0].t_s).max(0.0));
                        std::thread::sleep(due.saturating_sub(start.elapsed()));
                    }
                    let name = f.path.display().to_string();
                    let image = GrayImage::read_frame(&f.path).map_err(|e| format!("{name}: {e}"));
                    if !send_blocking(&tx, reader.events(&mut tracker, f.t_s, &name, image, None)) {
                        return;
                    }
                }
                let _ = tx.blocking_send(SourceEvent::End);
            });
            Ok(RunningSource {
                task,
                local_addr: None,
            })
        }
        Source::Camera {
            device,
            camera,
            mount,
            tag_ids,
            decimation,
            keep_frames,
        } => {
            let mut reader = FrameReader::new(camera, *mount, tag_ids, *decimation, *keep_frames)?;
            let size = (camera.width, camera.height);
            // opened here, so that a missing or unsuitable camera is refused before listening
            let capture =
                v4l2::Capture::open(device, size.0, size.1).map_err(SourceError::Frames)?;
            let name = device.display().to_string();
            let task = tokio::task::spawn_blocking(move || {
                let mut capture = capture;
                let mut tracker = reader.tracker();
                let mut failed_in_a_row = 0;
                loop {
                    let (t_s, image) = match capture.next_frame() {
                        Ok((t, image)) => (t, Ok(image)),
                        Err(why) => (f64::NAN, Err(why)),
                    };
                    // a camera that only fails (unplugged) ends the source instead of spinning
                    failed_in_a_row = if image.is_ok() {
                        0
                    } else {
                        failed_in_a_row + 1
                    };
                    if failed_in_a_row > MAX_CAMERA_FAILURES {
                        let why = image.err().unwrap_or_default();
                        let _ = tx.blocking_send(SourceEvent::Bad(
                            BadInput::BadFrame,
                            format!("{name}: {MAX_CAMERA_FAILURES} frames failed in a row, the last: {why}; stopping"),
                        ));
                        break;
                    }
                    let received_s = Some(since(epoch));
                    if !send_blocking(
                        &tx,
                        reader.events(&mut tracker, t_s, &name, image, received_s),
                    ) {
                        return;
                    }
                }
                let _ = tx.blocking_send(SourceEvent::End);
            });
            Ok(RunningSource {
                task,
                local_addr: None,
            })
        }
    }
}

/// Sends a frame's events from a blocking thread; false once the listener has gone.
fn send_blocking(tx: &mpsc::Sender<SourceEvent>, events: Vec<SourceEvent>) -> bool {
    events.into_iter().all(|ev| tx.blocking_send(ev).is_ok())
}

/// Frames one after another from a live camera that may fail before the source gives up.
const MAX_CAMERA_FAILURES: u32 = 30;

/// Turns frames into events for a frame source: the tags found in each (their poses, a
/// neighbour per id), bad frames and frames without a tag as bad input, and every
/// `keep_frames`-th frame itself for a recording.
struct FrameReader {
    camera: CameraModel,
    mount: TagMount,
    tag_ids: Vec<u32>,
    decimation: f32,
    keep_frames: u32,
    wanted: String,
    read: usize,
}

impl FrameReader {
    /// Checks the calibration, tag size, decimation and ids before any frame is read.
    fn new(
        camera: &CameraModel,
        mount: TagMount,
        tag_ids: &[u32],
        decimation: f32,
        keep_frames: u32,
    ) -> Result<Self, SourceError> {
        if let Some(id) = tag_ids.iter().find(|id| **id >= TAG36H11_IDS) {
            return Err(SourceError::Frames(format!(
                "tag36h11 has ids 0 to {}, got {id}",
                TAG36H11_IDS - 1
            )));
        }
        let reader = Self {
            camera: camera.clone(),
            mount,
            tag_ids: tag_ids.to_vec(),
            decimation,
            keep_frames,
            wanted: match tag_ids {
                [] => "36h11".to_string(),
                ids => format!("36h11 id {ids:?}"),
            },
            read: 0,
        };
        reader.estimator().map_err(SourceError::Frames)?;
        Ok(reader)
    }

    fn estimator(&self) -> Result<TagEstimator, String> {
        let mut e = TagEstimator::new(self.camera.clone(), self.mount.size_m, 1)?;
        e.set_decimation(self.decimation)?;
        Ok(e)
    }

    /// The tracker, made on the thread that reads the frames: the detector holds C pointers
    /// (not Send).
    fn tracker(&self) -> TagTracker {
        let estimator = self.estimator().expect("checked in new");
        TagTracker::new(estimator, self.mount, &self.tag_ids)
    }

    /// The events of one frame (`name` says which in a message).
    fn events(
        &mut self,
        tracker: &mut TagTracker,
        t_s: f64,
        name: &str,
        image: Result<GrayImage, String>,
        received_s: Option<f64>,
    ) -> Vec<SourceEvent> {
        let keep = self.keep_frames > 0 && self.read % self.keep_frames as usize == 0;
        self.read += 1;
        let kept = match (&image, keep) {
            (Ok(frame), true) => Some(Arc::new(frame.clone())),
            _ => None,
        };
        match tracker.read(t_s, image) {
            FrameReading::Poses(found) => {
                let tags = found
                    .iter()
                    .map(|s| TagOutline {
                        id: s.id,
                        corners: s.corners,
                    })
                    .collect();
                let frame = kept.map(|image| SourceEvent::Frame { t_s, image, tags });
                frame
                    .into_iter()
                    .chain(found.into_iter().map(|s| SourceEvent::Pose {
                        neighbour: s.id,
                        sample: s.sample,
                        received_s,
                    }))
                    .collect()
            }
            FrameReading::NoTag => {
                let frame = kept.map(|image| SourceEvent::Frame {
                    t_s,
                    image,
                    tags: Vec::new(),
                });
                let bad =
                    SourceEvent::Bad(BadInput::NoTag, format!("{name}: no tag {}", self.wanted));
                frame.into_iter().chain([bad]).collect()
            }
            FrameReading::Bad(why) => {
                vec![SourceEvent::Bad(
                    BadInput::BadFrame,
                    format!("{name}: {why}"),
                )]
            }
        }
    }
}

/// The events of a replay file, in file order.
pub fn read_replay(path: &Path, estimator: EstimatorId) -> Result<Vec<SourceEvent>, SourceError> {
    let err = |problem: String| SourceError::Replay {
        path: path.display().to_string(),
        problem,
    };
    let is_tlog = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("tlog"));
    if is_tlog {
        let records = read_tlog(path).map_err(|e| err(e.to_string()))?;
        let mut dec = FrameDecoder::new();
        let mut out = Vec::new();
        for (_t_us, bytes) in records {
            for f in dec.push(&bytes) {
                let ids = (f.header.system_id, f.header.component_id);
                if let Some(res) = odometry_event(&f.msg, ids, estimator) {
                    out.push(match res {
                        Ok(sample) => SourceEvent::Pose {
                            neighbour: 0,
                            sample,
                            received_s: None,
                        },
                        Err((k, why)) => SourceEvent::Bad(k, why),
                    });
                }
            }
            dec.end_datagram();
        }
        return Ok(out);
    }
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let format = PoseFormat::detect(path, &text);
    let mut first = true;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let parsed = match format {
            PoseFormat::Csv => parse_csv_line(line, first).map(|s| s.map(|s| (0, s))),
            PoseFormat::JsonLines => parse_json_line(line),
        };
        match parsed {
            Ok(None) => {}
            Ok(Some((neighbour, sample))) => {
                first = false;
                out.push(SourceEvent::Pose {
                    neighbour,
                    sample,
                    received_s: None,
                });
            }
            Err(why) => {
                first = false;
                out.push(SourceEvent::Bad(
                    BadInput::Malformed,
                    format!("{}:{}: {why}", path.display(), i + 1),
                ));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn odo(frame: MavFrame) -> ODOMETRY_DATA {
        ODOMETRY_DATA {
            time_usec: 2_500_000,
            x: 4.0,
            y: 1.0,
            z: -0.5,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: frame,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        }
    }

    #[test]
    fn body_frd_odometry_becomes_camera_frame() {
        let s = odometry_sample(&odo(MavFrame::MAV_FRAME_BODY_FRD)).unwrap();
        assert_eq!(s.t_s, 2.5);
        // 4 m ahead, 1 m right, 0.5 m up -> camera x right 1, y down -0.5, z forward 4
        assert_eq!(s.position_m, [1.0, -0.5, 4.0]);
        // a neighbour aligned with us: its body axes in camera coordinates are the mount's
        let q = UnitQuaternion::from_quaternion(Quaternion::new(
            s.quat_wxyz[0],
            s.quat_wxyz[1],
            s.quat_wxyz[2],
            s.quat_wxyz[3],
        ));
        let fwd = q * Vector3::x();
        assert!((fwd - Vector3::z()).norm() < 1e-9, "{fwd}");
        // its body FLU left (the decoder's y axis) is our left: camera -x
        let left = q * Vector3::y();
        assert!((left + Vector3::x()).norm() < 1e-9, "{left}");
    }

    #[test]
    fn other_frames_are_refused() {
        let e = odometry_sample(&odo(MavFrame::MAV_FRAME_LOCAL_NED)).unwrap_err();
        assert_eq!(e.0, BadInput::WrongFrame);
    }
}
