//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>).
//!
//! signature = first 6 bytes of SHA-256(secret_key || frame up to and including link id and
//! timestamp); the timestamp counts 10 µs units since 2015-01-01 00:00 UTC and must grow on every
//! (system, component, link id) stream, which is what stops replays.

use std::collections::HashMap;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use sha2::{Digest, Sha256};

use super::frame::SIGNATURE_LEN;

/// Seconds from the Unix epoch to 2015-01-01 00:00:00 UTC, MAVLink's signing epoch.
const EPOCH_2015_S: u64 = 1_420_070_400;
/// A first frame of a new stream may be at most this old (10 µs units; 60 s, as the spec suggests).
const MAX_AGE_TICKS: u64 = 60 * 100_000;

/// A 32-byte shared secret.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)") // never print the secret
    }
}

/// Errors reading a key file.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be read.
    #[error("cannot read signing key {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is empty.
    #[error("signing key file {0} is empty")]
    Empty(String),
}

impl SigningKey {
    /// Parse key material: 64 hex digits are the key itself; anything else is a passphrase
    /// hashed with SHA-256 (MAVProxy's `signing setup PASSPHRASE` convention).
    pub fn from_text(text: &str) -> Option<Self> {
        let t = text.trim();
        if t.is_empty() {
            return None;
        }
        if t.len() == 64 && t.bytes().all(|b| b.is_ascii_hexdigit()) {
            let mut k = [0u8; 32];
            for (i, k) in k.iter_mut().enumerate() {
                *k = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).ok()?;
            }
            return Some(Self(k));
        }
        Some(Self(Sha256::digest(t.as_bytes()).into()))
    }

    /// Read a key file (see [`SigningKey::from_text`]).
    pub fn from_file(path: &Path) -> Result<Self, KeyError> {
        let text = std::fs::read_to_string(path).map_err(|source| KeyError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_text(&text).ok_or_else(|| KeyError::Empty(path.display().to_string()))
    }

    /// The key as 64 hex digits (for writing a key file that pymavlink/MAVProxy users can load).
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// Current time in signing ticks (10 µs since 2015).
pub fn now_ticks() -> u64 {
    let d = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default();
    d.as_micros()
        .saturating_sub(EPOCH_2015_S as u128 * 1_000_000) as u64
        / 10
}

fn signature(key: &SigningKey, frame_without_sig: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key.0);
    h.update(frame_without_sig);
    let d = h.finalize();
    let mut s = [0u8; 6];
    s.copy_from_slice(&d[..6]);
    s
}

/// Signs outgoing frames of one link.
#[derive(Debug, Clone)]
pub struct Signer {
    key: SigningKey,
    link_id: u8,
    last: u64,
}

impl Signer {
    /// A signer with this key and link id.
    pub fn new(key: SigningKey, link_id: u8) -> Self {
        Self {
            key,
            link_id,
            last: 0,
        }
    }

    /// Append the signature block to a MAVLink 2 frame whose IFLAG_SIGNED bit is already set
    /// (the CRC covers the flags, so the flag must be set before the CRC is computed).
    pub fn sign(&mut self, frame: &mut Vec<u8>) {
        let ts = now_ticks().max(self.last + 1);
        self.last = ts;
        frame.push(self.link_id);
        frame.extend_from_slice(&ts.to_le_bytes()[..6]);
        let s = signature(&self.key, frame);
        frame.extend_from_slice(&s);
    }
}

/// Outcome of checking one signed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignatureCheck {
    /// The signature matches and the timestamp is new.
    Valid,
    /// The signature does not match the key.
    Invalid,
    /// Correct signature, but an old timestamp: a replay.
    Replayed,
}

/// Checks incoming signed frames of one link, with replay protection per stream.
#[derive(Debug, Clone)]
pub struct Verifier {
    key: SigningKey,
    streams: HashMap<(u8, u8, u8), u64>,
}

impl Verifier {
    /// A verifier for this key.
    pub fn new(key: SigningKey) -> Self {
        Self {
            key,
            streams: HashMap::new(),
        }
    }

    /// Check a complete signed MAVLink 2 frame.
    pub fn check(&mut self, frame: &[u8]) -> SignatureCheck {
        if frame.len() < 12 + SIGNATURE_LEN {
            return SignatureCheck::Invalid;
        }
        let n = frame.len();
        let body = &frame[..n - 6];
        if signature(&self.key, body) != frame[n - 6..] {
            return SignatureCheck::Invalid;
        }
        let link_id = frame[n - SIGNATURE_LEN];
        let mut t = [0u8; 8];
        t[..6].copy_from_slice(&frame[n - 12..n - 6]);
        let ts = u64::from_le_bytes(t);
        let stream = (frame[5], frame[6], link_id);
        match self.streams.get(&stream) {
            Some(&last) if ts <= last => return SignatureCheck::Replayed,
            None if ts + MAX_AGE_TICKS < now_ticks() => return SignatureCheck::Replayed,
            _ => {}
        }
        self.streams.insert(stream, ts);
        SignatureCheck::Valid
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_and_passphrase_keys() {
        let hex = "00".repeat(31) + "ff";
        let k = SigningKey::from_text(&hex).unwrap();
        assert_eq!(k.0[31], 0xff);
        assert_eq!(k.to_hex(), hex);
        let p = SigningKey::from_text("secret\n").unwrap();
        assert_eq!(p.0, <[u8; 32]>::from(Sha256::digest(b"secret")));
        assert!(SigningKey::from_text("  ").is_none());
    }

    #[test]
    fn sign_verify_replay_and_wrong_key() {
        let key = SigningKey::from_text("k").unwrap();
        let mut s = Signer::new(key.clone(), 3);
        let mut frame = vec![0xFD, 0, 1, 0, 0, 1, 1, 0, 0, 0, 0, 0];
        s.sign(&mut frame);
        let mut v = Verifier::new(key);
        assert_eq!(v.check(&frame), SignatureCheck::Valid);
        assert_eq!(v.check(&frame), SignatureCheck::Replayed);
        let mut other = Verifier::new(SigningKey::from_text("other").unwrap());
        assert_eq!(other.check(&frame), SignatureCheck::Invalid);
    }
}
