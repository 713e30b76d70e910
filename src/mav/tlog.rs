//! Telemetry logs (`.tlog`): each frame as received or sent, preceded by an 8-byte big-endian
//! timestamp in microseconds since the Unix epoch. This is the format MAVProxy writes and that
//! QGroundControl, MAVExplorer and pymavlink (`mavutil.mavlink_connection("x.tlog")`) read.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use tokio::sync::mpsc;
use tokio::time::Instant;

/// Errors of the tlog writer and reader.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// The file could not be created, written or read.
    #[error("tlog {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Microseconds since the Unix epoch on the runtime's clock. On the wall clock that is the time
/// now; in lockstep (a paused clock that jumps to the next timer) it is simulated time, which
/// starts at the wall time of this thread's first call and runs as the simulated clock does, so a
/// lockstep flight's log reads in flight time, as one flown in real time does. A paused clock
/// belongs to one current-thread runtime, so one anchor per thread is one per runtime; on a
/// multi-threaded runtime every thread's anchor maps the same real clock.
pub fn now_us() -> u64 {
    thread_local! {
        static ANCHOR: (u64, Instant) = (wall_now_us(), Instant::now());
    }
    ANCHOR.with(|(wall_us, at)| {
        wall_us + Instant::now().saturating_duration_since(*at).as_micros() as u64
    })
}

fn wall_now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_micros() as u64
}

/// Write one record (timestamp + frame) to any writer.
pub fn write_record<W: Write>(w: &mut W, t_us: u64, frame: &[u8]) -> std::io::Result<()> {
    w.write_all(&t_us.to_be_bytes())?;
    w.write_all(frame)
}

/// A tlog being written by a background task; cloning shares the file. Records are written in the
/// order they are handed over, which is the order the link saw them.
#[derive(Debug, Clone)]
pub struct TlogSink {
    tx: mpsc::UnboundedSender<(u64, Vec<u8>)>,
}

impl TlogSink {
    /// Create (truncate) the file and start its writer task. Each record is flushed at once so the
    /// file is readable while the link runs and complete if the process is killed.
    pub fn create(path: &Path) -> Result<Self, TlogError> {
        let file = File::create(path).map_err(|source| TlogError::Io {
            path: path.to_owned(),
            source,
        })?;
        let (tx, mut rx) = mpsc::unbounded_channel::<(u64, Vec<u8>)>();
        let path = path.to_owned();
        tokio::spawn(async move {
            let mut w = BufWriter::new(file);
            while let Some((t, frame)) = rx.recv().await {
                let r = write_record(&mut w, t, &frame).and_then(|_| {
                    if rx.is_empty() {
                        w.flush()
                    } else {
                        Ok(())
                    }
                });
                if let Err(e) = r {
                    tracing::error!("tlog {}: {e}; stopping the log", path.display());
                    return;
                }
            }
            let _ = w.flush();
        });
        Ok(Self { tx })
    }

    /// Record one frame, stamped now.
    pub fn record(&self, frame: &[u8]) {
        let _ = self.tx.send((now_us(), frame.to_vec()));
    }
}

/// Read a tlog back: (timestamp µs, frame bytes) per record. Frames are delimited by their own
/// length fields; a truncated last record is dropped.
pub fn read_tlog(path: &Path) -> Result<Vec<(u64, Vec<u8>)>, TlogError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| TlogError::Io {
            path: path.to_owned(),
            source,
        })?;
    let mut out = Vec::new();
    let mut i = 0;
    while i + 8 + 3 <= bytes.len() {
        let t = u64::from_be_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
        let f = &bytes[i + 8..];
        let len = match f[0] {
            super::frame::STX_V1 => 8 + f[1] as usize,
            super::frame::STX_V2 => {
                let signed = f[2] & super::frame::IFLAG_SIGNED != 0;
                12 + f[1] as usize
                    + if signed {
                        super::frame::SIGNATURE_LEN
                    } else {
                        0
                    }
            }
            _ => break,
        };
        if f.len() < len {
            break;
        }
        out.push((t, f[..len].to_vec()));
        i += 8 + len;
    }
    Ok(out)
}
