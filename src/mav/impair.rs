//! Network impairment applied inside a link: seeded frame loss and added latency.
//!
//! Loss is decided per message, not per arrival: the k-th frame of message id M sent one way is
//! lost or not by a hash of (seed, direction, M, k). So a test sees the same heartbeats lost on
//! every run, however the machine schedules the tasks in between, and one stream's losses do not
//! shift when another stream sends more or fewer frames.

use std::collections::HashMap;
use std::time::Duration;

/// Network impairment applied inside the link (used by the sim's fault flags and by tests).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Impairment {
    /// Probability in percent (0-100) that a frame is lost, each way.
    pub loss_pct: f64,
    /// Extra one-way delay added to every frame, each way.
    pub latency: Duration,
    /// Seed of the loss pattern: the same seed loses the same frames.
    pub seed: u64,
}

/// Which way a frame travels through the link; each way has its own loss pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Frames read from the wire.
    Incoming,
    /// Frames written to the wire.
    Outgoing,
}

/// The loss decisions of one direction of one link.
#[derive(Debug)]
pub struct LossPattern {
    threshold: u64,
    salt: u64,
    sent_per_id: HashMap<u32, u64>,
}

impl LossPattern {
    /// The pattern of `imp` for frames travelling `direction`.
    pub fn new(imp: &Impairment, direction: Direction) -> Self {
        let p = (imp.loss_pct / 100.0).clamp(0.0, 1.0);
        // `u64::MAX as f64 * p` rounds to 2^64 at p = 1, which saturates to u64::MAX: all lost.
        let threshold = (u64::MAX as f64 * p) as u64;
        let way = match direction {
            Direction::Incoming => 0x5157_4152_4d49_4e00,
            Direction::Outgoing => 0x5157_4152_4d4f_5554,
        };
        Self {
            threshold,
            salt: splitmix64(imp.seed ^ way),
            sent_per_id: HashMap::new(),
        }
    }

    /// Whether the next frame of message `msg_id` is lost.
    pub fn lose(&mut self, msg_id: u32) -> bool {
        if self.threshold == 0 {
            return false;
        }
        let k = self.sent_per_id.entry(msg_id).or_insert(0);
        let draw = splitmix64(self.salt ^ splitmix64(((msg_id as u64) << 40) ^ *k));
        *k += 1;
        draw < self.threshold
    }
}

/// The message id of an encoded MAVLink 1 or 2 frame, or `u32::MAX` for bytes that are not one
/// (raw junk sent by tests shares one pattern).
pub fn raw_msg_id(bytes: &[u8]) -> u32 {
    match bytes {
        [0xFD, _, _, _, _, _, _, a, b, c, ..] => u32::from_le_bytes([*a, *b, *c, 0]),
        [0xFE, _, _, _, _, id, ..] => *id as u32,
        _ => u32::MAX,
    }
}

/// Sebastiano Vigna's splitmix64 finaliser: a well-mixed 64-bit hash of a counter.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn losses(imp: &Impairment, dir: Direction, id: u32, n: usize) -> Vec<bool> {
        let mut p = LossPattern::new(imp, dir);
        (0..n).map(|_| p.lose(id)).collect()
    }

    #[test]
    fn the_same_seed_loses_the_same_frames_whatever_else_is_sent() {
        let imp = Impairment {
            loss_pct: 20.0,
            seed: 7,
            ..Impairment::default()
        };
        let alone = losses(&imp, Direction::Outgoing, 0, 500);
        // Interleave another message id: heartbeat (id 0) decisions must not move.
        let mut p = LossPattern::new(&imp, Direction::Outgoing);
        let mixed: Vec<bool> = (0..500)
            .map(|i| {
                for _ in 0..(i % 7) {
                    p.lose(32);
                }
                p.lose(0)
            })
            .collect();
        assert_eq!(alone, mixed);
        let other_seed = Impairment { seed: 8, ..imp };
        assert_ne!(alone, losses(&other_seed, Direction::Outgoing, 0, 500));
        assert_ne!(alone, losses(&imp, Direction::Incoming, 0, 500));
    }

    #[test]
    fn the_loss_rate_is_the_configured_one() {
        for pct in [0.0, 5.0, 20.0, 50.0, 100.0] {
            let imp = Impairment {
                loss_pct: pct,
                seed: 3,
                ..Impairment::default()
            };
            let n = 20_000;
            let lost = losses(&imp, Direction::Incoming, 30, n)
                .iter()
                .filter(|l| **l)
                .count();
            let rate = 100.0 * lost as f64 / n as f64;
            assert!((rate - pct).abs() < 1.0, "{pct} %: measured {rate} %");
        }
    }

    #[test]
    fn message_ids_are_read_from_both_versions() {
        assert_eq!(
            raw_msg_id(&[0xFD, 9, 0, 0, 3, 1, 1, 0x4B, 0x01, 0x00, 0]),
            331
        );
        assert_eq!(raw_msg_id(&[0xFE, 9, 0, 1, 1, 33, 0]), 33);
        assert_eq!(raw_msg_id(b"junk"), u32::MAX);
    }
}
