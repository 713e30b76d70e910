//! MAVLink 1/2 framing: a byte-stream decoder that counts and skips what it cannot use, and an
//! encoder for outgoing MAVLink 2 frames (optionally signed).
//!
//! We frame by hand instead of using the crate's readers because the crate drops CRC failures
//! silently (see shared/NOTES.md) and the link must count every malformed byte, CRC failure,
//! unknown message and bad signature. Payload encoding and decoding stay with the `mavlink` crate.
//!
//! Frame layouts (<https://mavlink.io/en/guide/serialization.html>):
//! - v1: `FE len seq sys comp msgid payload[len] crc[2]`
//! - v2: `FD len incompat compat seq sys comp msgid[3] payload[len] crc[2] (signature[13])`
//!
//! The CRC is X.25 over everything after the start byte plus the message's CRC_EXTRA byte.

use mavlink::{calculate_crc, MavHeader, MavlinkVersion, Message};

use super::signing::{SignatureCheck, Signer, Verifier};
use super::MavMessage;

/// MAVLink 1 start byte.
pub const STX_V1: u8 = 0xFE;
/// MAVLink 2 start byte.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
pub const IFLAG_SIGNED: u8 = 0x01;
const V1_HEADER: usize = 6; // stx .. msgid
const V2_HEADER: usize = 10; // stx .. msgid
/// Length of the MAVLink 2 signature block (link id, 48-bit timestamp, 48-bit signature).
pub const SIGNATURE_LEN: usize = 13;

/// One decoded frame: the header, the message, and the exact bytes it came in.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sender ids and sequence number.
    pub header: MavHeader,
    /// The decoded message.
    pub msg: MavMessage,
    /// MAVLink 1 or 2.
    pub version: MavlinkVersion,
    /// Whether the frame carried a signature that verified against the link's key.
    pub signed: bool,
    /// The raw frame bytes, as received (for the tlog).
    pub raw: Vec<u8>,
}

/// Counters of what the decoder skipped. Monotonic; never reset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames decoded and delivered.
    pub frames: u64,
    /// Bytes skipped while looking for a start byte (noise, line garbage).
    pub garbage_bytes: u64,
    /// Frames whose CRC did not match.
    pub crc_errors: u64,
    /// Frames with a message id this dialect does not know (skipped by their length).
    pub unknown_messages: u64,
    /// Frames whose payload the dialect could not parse (bad enum value, ...).
    pub parse_errors: u64,
    /// Frames dropped because signing is required and they were unsigned.
    pub unsigned_dropped: u64,
    /// Frames dropped because signing is required and their signature was wrong or replayed.
    /// (MAVLink 1 frames cannot be signed, so they count as unsigned.)
    pub bad_signature: u64,
}

/// What a decode step produced.
enum Step {
    /// Need more bytes.
    NeedMore,
    /// Skip this many bytes and continue.
    Skip(usize),
    /// A full, CRC-valid frame of this many bytes.
    Frame(usize),
}

/// Incremental decoder for a byte stream (TCP, serial) or a sequence of datagrams (UDP).
/// Accepts MAVLink 1 and 2; with a verifier, only validly signed MAVLink 2.
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    stats: DecodeStats,
    verifier: Option<Verifier>,
}

impl Decoder {
    /// A decoder that accepts MAVLink 1 and 2 and does not require signatures.
    pub fn new() -> Self {
        Self::default()
    }

    /// Require valid MAVLink 2 signatures (unsigned and MAVLink 1 frames are dropped and counted).
    pub fn with_verifier(mut self, verifier: Verifier) -> Self {
        self.verifier = Some(verifier);
        self
    }

    /// The counters so far.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Append bytes and return every complete frame they finish.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Frame> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        let mut pos = 0;
        while pos < self.buf.len() {
            match Self::step(&mut self.stats, &self.buf[pos..]) {
                Step::NeedMore => break,
                Step::Skip(n) => pos += n,
                Step::Frame(n) => {
                    let raw = self.buf[pos..pos + n].to_vec();
                    pos += n;
                    if let Some(f) = self.finish(raw) {
                        out.push(f);
                    }
                }
            }
        }
        self.buf.drain(..pos);
        out
    }

    /// End of a datagram: whatever is left cannot be completed by the next datagram.
    pub fn end_datagram(&mut self) {
        self.stats.garbage_bytes += self.buf.len() as u64;
        self.buf.clear();
    }

    fn step(stats: &mut DecodeStats, b: &[u8]) -> Step {
        let stx = b[0];
        if stx != STX_V1 && stx != STX_V2 {
            let n = b
                .iter()
                .position(|&c| c == STX_V1 || c == STX_V2)
                .unwrap_or(b.len());
            stats.garbage_bytes += n as u64;
            return Step::Skip(n);
        }
        if b.len() < 3 {
            return Step::NeedMore;
        }
        let len = b[1] as usize;
        let (header, msgid, signed) = if stx == STX_V1 {
            if b.len() < V1_HEADER {
                return Step::NeedMore;
            }
            (V1_HEADER, b[5] as u32, false)
        } else {
            if b.len() < V2_HEADER {
                return Step::NeedMore;
            }
            let iflags = b[2];
            if iflags & !IFLAG_SIGNED != 0 {
                // Unsupported incompatibility flags: we cannot know the layout; resync.
                stats.garbage_bytes += 1;
                return Step::Skip(1);
            }
            let id = u32::from_le_bytes([b[7], b[8], b[9], 0]);
            (V2_HEADER, id, iflags & IFLAG_SIGNED != 0)
        };
        let total = header + len + 2 + if signed { SIGNATURE_LEN } else { 0 };
        if MavMessage::default_message_from_id(msgid).is_none() {
            // Without CRC_EXTRA the frame cannot be checked; trust its length, like pymavlink.
            if b.len() < total {
                return Step::NeedMore;
            }
            stats.unknown_messages += 1;
            return Step::Skip(total);
        }
        if b.len() < total {
            return Step::NeedMore;
        }
        let crc = u16::from_le_bytes([b[header + len], b[header + len + 1]]);
        if calculate_crc(&b[1..header + len], MavMessage::extra_crc(msgid)) != crc {
            // Resynchronise one byte on: the start byte may have been noise.
            stats.crc_errors += 1;
            return Step::Skip(1);
        }
        Step::Frame(total)
    }

    fn finish(&mut self, raw: Vec<u8>) -> Option<Frame> {
        let v2 = raw[0] == STX_V2;
        let signed = v2 && raw[2] & IFLAG_SIGNED != 0;
        if let Some(v) = &mut self.verifier {
            if !signed {
                self.stats.unsigned_dropped += 1;
                return None;
            }
            match v.check(&raw) {
                SignatureCheck::Valid => {}
                SignatureCheck::Invalid | SignatureCheck::Replayed => {
                    self.stats.bad_signature += 1;
                    return None;
                }
            }
        }
        let (version, header, msgid, payload) = if v2 {
            let len = raw[1] as usize;
            let id = u32::from_le_bytes([raw[7], raw[8], raw[9], 0]);
            let h = MavHeader {
                sequence: raw[4],
                system_id: raw[5] as u32,
                component_id: raw[6],
            };
            (MavlinkVersion::V2, h, id, &raw[V2_HEADER..V2_HEADER + len])
        } else {
            let len = raw[1] as usize;
            let h = MavHeader {
                sequence: raw[2],
                system_id: raw[3] as u32,
                component_id: raw[4],
            };
            (
                MavlinkVersion::V1,
                h,
                raw[5] as u32,
                &raw[V1_HEADER..V1_HEADER + len],
            )
        };
        match MavMessage::parse(version, msgid, payload) {
            Ok(msg) => {
                self.stats.frames += 1;
                Some(Frame {
                    header,
                    msg,
                    version,
                    signed: signed && self.verifier.is_some(),
                    raw,
                })
            }
            Err(_) => {
                self.stats.parse_errors += 1;
                None
            }
        }
    }
}

/// Encode one MAVLink 2 frame. With a signer, the frame is signed (link id, timestamp, SHA-256/48).
pub fn encode_v2(header: MavHeader, msg: &MavMessage, signer: Option<&mut Signer>) -> Vec<u8> {
    let mut payload = [0u8; 255];
    let n = msg.ser(MavlinkVersion::V2, &mut payload);
    let id = msg.message_id();
    let mut out = Vec::with_capacity(V2_HEADER + n + 2 + SIGNATURE_LEN);
    let iflags = if signer.is_some() { IFLAG_SIGNED } else { 0 };
    out.extend_from_slice(&[
        STX_V2,
        n as u8,
        iflags,
        0,
        header.sequence,
        header.system_id as u8,
        header.component_id,
    ]);
    out.extend_from_slice(&id.to_le_bytes()[..3]);
    out.extend_from_slice(&payload[..n]);
    let crc = calculate_crc(&out[1..], MavMessage::extra_crc(id));
    out.extend_from_slice(&crc.to_le_bytes());
    if let Some(s) = signer {
        s.sign(&mut out);
    }
    out
}

/// Encode one MAVLink 1 frame (for tests and old peers; the link itself always sends MAVLink 2).
/// Returns `None` for messages whose id does not fit MAVLink 1.
pub fn encode_v1(header: MavHeader, msg: &MavMessage) -> Option<Vec<u8>> {
    let id = msg.message_id();
    if id > 255 {
        return None;
    }
    let mut payload = [0u8; 255];
    let n = msg.ser(MavlinkVersion::V1, &mut payload);
    let mut out = vec![
        STX_V1,
        n as u8,
        header.sequence,
        header.system_id as u8,
        header.component_id,
        id as u8,
    ];
    out.extend_from_slice(&payload[..n]);
    let crc = calculate_crc(&out[1..], MavMessage::extra_crc(id));
    out.extend_from_slice(&crc.to_le_bytes());
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mav::dialect::{self, HEARTBEAT_DATA};

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: dialect::MavType::MAV_TYPE_QUADROTOR,
            autopilot: dialect::MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: dialect::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: dialect::MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn hdr() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 7,
        }
    }

    #[test]
    fn v2_round_trip_through_noise() {
        let mut bytes = vec![0x00, 0x13, 0xFD, 0x55];
        bytes.extend(encode_v2(hdr(), &hb(), None));
        bytes.extend([1, 2, 3]);
        bytes.extend(encode_v1(hdr(), &hb()).unwrap());
        let mut d = Decoder::new();
        // Feed one byte at a time: a stream decoder must not care how bytes are split.
        let mut frames = Vec::new();
        for b in &bytes {
            frames.extend(d.push(std::slice::from_ref(b)));
        }
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0].version, MavlinkVersion::V2);
        assert_eq!(frames[1].version, MavlinkVersion::V1);
        assert_eq!(frames[0].header.sequence, 7);
        match &frames[1].msg {
            MavMessage::HEARTBEAT(h) => assert_eq!(h.custom_mode, 6 << 16),
            m => panic!("unexpected {m:?}"),
        }
        assert!(d.stats().garbage_bytes >= 5);
    }

    #[test]
    fn crc_error_is_counted_and_skipped() {
        let mut f = encode_v2(hdr(), &hb(), None);
        let n = f.len();
        f[n - 1] ^= 0xFF;
        let mut d = Decoder::new();
        let mut bytes = f;
        bytes.extend(encode_v2(hdr(), &hb(), None));
        let frames = d.push(&bytes);
        assert_eq!(frames.len(), 1);
        assert_eq!(d.stats().crc_errors, 1);
    }

    #[test]
    fn unknown_message_is_counted() {
        let mut f = encode_v2(hdr(), &hb(), None);
        f[7] = 0xAB;
        f[8] = 0xCD;
        f[9] = 0x7F;
        let mut d = Decoder::new();
        assert!(d.push(&f).is_empty());
        assert_eq!(d.stats().unknown_messages, 1);
    }
}
