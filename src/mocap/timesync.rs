//! TIMESYNC (MAVLink's two-way time transfer): the autopilot's boot clock seen from here, so that
//! ODOMETRY carries the time the pose was taken *on the autopilot's clock* and the EKF fuses it at
//! the right moment (PX4 and ArduPilot both answer TIMESYNC).
//!
//! A request carries our clock in `ts1` and `tc1 = 0`; the reply echoes `ts1` and puts the
//! autopilot's clock in `tc1`. With the round trip `rtt = now - ts1`, the offset is
//! `tc1 + rtt / 2 - now`. Of the last [`WINDOW`] samples the one with the shortest round trip is
//! kept: queueing only ever adds delay, so the fastest exchange is the most symmetric one.

use std::collections::VecDeque;

use crate::mav::dialect::TIMESYNC_DATA;

/// Samples the offset is chosen from.
pub const WINDOW: usize = 8;

/// The offset estimate.
#[derive(Debug, Clone, Default)]
pub struct TimeSync {
    samples: VecDeque<(i64, i64)>, // (rtt_ns, offset_ns)
}

impl TimeSync {
    /// A request stamped with our clock `now_ns`.
    pub fn request(now_ns: i64, target: (u8, u8)) -> TIMESYNC_DATA {
        TIMESYNC_DATA {
            tc1: 0,
            ts1: now_ns,
            target_system: target.0,
            target_component: target.1,
        }
    }

    /// Takes a TIMESYNC that arrived at our clock `now_ns`. Returns the answer to send when it
    /// is the autopilot's own request; a reply to ours updates the estimate.
    pub fn handle(&mut self, m: &TIMESYNC_DATA, now_ns: i64) -> Option<TIMESYNC_DATA> {
        if m.tc1 == 0 {
            return Some(TIMESYNC_DATA {
                tc1: now_ns,
                ts1: m.ts1,
                target_system: 0,
                target_component: 0,
            });
        }
        let rtt = now_ns - m.ts1;
        // A reply to a request of ours: it left at ts1, which is in the past and not too far.
        if (0..2_000_000_000).contains(&rtt) {
            self.samples.push_back((rtt, m.tc1 + rtt / 2 - now_ns));
            if self.samples.len() > WINDOW {
                self.samples.pop_front();
            }
        }
        None
    }

    /// The autopilot's clock minus ours (ns), once a reply came.
    pub fn offset_ns(&self) -> Option<i64> {
        self.samples
            .iter()
            .min_by_key(|(rtt, _)| *rtt)
            .map(|(_, off)| *off)
    }

    /// Shortest round trip of the window (ns).
    pub fn best_rtt_ns(&self) -> Option<i64> {
        self.samples.iter().map(|(rtt, _)| *rtt).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fastest_exchange_sets_the_offset() {
        let mut ts = TimeSync::default();
        assert!(ts.offset_ns().is_none());
        // autopilot clock = ours + 5 s; a slow exchange (40 ms, delayed on the way back) and a
        // fast symmetric one (2 ms)
        let off = 5_000_000_000;
        let slow = TIMESYNC_DATA {
            tc1: 1_000_000_000 + off + 1_000_000,
            ts1: 1_000_000_000,
            ..Default::default()
        };
        assert!(ts.handle(&slow, 1_040_000_000).is_none());
        let fast = TIMESYNC_DATA {
            tc1: 2_000_000_000 + off + 1_000_000,
            ts1: 2_000_000_000,
            ..Default::default()
        };
        ts.handle(&fast, 2_002_000_000);
        assert_eq!(ts.offset_ns(), Some(off));
        assert_eq!(ts.best_rtt_ns(), Some(2_000_000));
        // the autopilot's own request is answered with our clock
        let req = TimeSync::request(77, (1, 1));
        let answer = ts.handle(&req, 123).unwrap();
        assert_eq!((answer.tc1, answer.ts1), (123, 77));
    }
}
