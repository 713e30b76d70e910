//! PX4's view of its peer's clock (v1.16 `src/lib/timesync/Timesync.cpp`): it sends TIMESYNC
//! requests, learns the offset of the peer's clock from the answers, and carries a peer's stamp
//! (ODOMETRY `time_usec`) into its own clock with it once [`CONVERGED_AFTER`] answers came;
//! until then it stamps a message on arrival. So a peer must stamp on the clock it answers
//! TIMESYNC with: a stamp already on PX4's clock gets the offset twice (in SITL the poses jumped
//! 22 s ahead 50 s after connecting, and EKF2 dropped them).

use crate::mav::dialect::TIMESYNC_DATA;

/// How often PX4 asks (s): 10 Hz.
pub const REQUEST_PERIOD_S: f64 = 0.1;
/// Answers before PX4 uses the offset (Timesync's CONVERGENCE_WINDOW).
pub const CONVERGED_AFTER: u32 = 500;
/// Weight of a new answer in the smoothed offset.
const SMOOTHING: f64 = 0.1;

/// The peer's clock as PX4 estimates it.
#[derive(Debug, Clone, Default)]
pub struct PeerClock {
    /// Our boot clock minus the peer's (s).
    offset_s: f64,
    answers: u32,
    next_request_s: f64,
}

impl PeerClock {
    /// The request to send at our boot time `boot_s`, when one is due.
    pub fn request_due(&mut self, boot_s: f64) -> Option<TIMESYNC_DATA> {
        if boot_s + 1e-9 < self.next_request_s {
            return None;
        }
        // On a fixed 10 Hz grid from the first request (a late one starts a new grid).
        let on_grid = self.next_request_s + REQUEST_PERIOD_S;
        self.next_request_s = if on_grid > boot_s {
            on_grid
        } else {
            boot_s + REQUEST_PERIOD_S
        };
        Some(TIMESYNC_DATA {
            tc1: 0,
            ts1: (boot_s * 1e9) as i64,
            target_system: 0,
            target_component: 0,
        })
    }

    /// An answer to one of our requests (its `ts1` ours, its `tc1` the peer's clock), arriving
    /// at our boot time `boot_s`.
    pub fn answer(&mut self, m: &TIMESYNC_DATA, boot_s: f64) {
        let sent_s = m.ts1 as f64 * 1e-9;
        let offset = (sent_s + boot_s) / 2.0 - m.tc1 as f64 * 1e-9;
        self.offset_s = if self.answers == 0 {
            offset
        } else {
            self.offset_s + SMOOTHING * (offset - self.offset_s)
        };
        self.answers += 1;
    }

    /// A peer stamp (µs on its clock) on our boot clock (s), for a message that arrived at
    /// `arrival_s`: the stamp carried by the offset once converged, the arrival before.
    pub fn local_s(&self, peer_usec: u64, arrival_s: f64) -> f64 {
        if self.answers >= CONVERGED_AFTER {
            peer_usec as f64 * 1e-6 + self.offset_s
        } else {
            arrival_s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_on_arrival_until_converged_then_on_the_peers_clock() {
        let mut c = PeerClock::default();
        // The peer's clock reads 100 s less than ours; round trips of 2 ms.
        let peer = |boot_s: f64| boot_s - 100.0;
        let (mut boot, mut step) = (10.0, 0);
        let mut answers = 0;
        while answers < CONVERGED_AFTER {
            if let Some(req) = c.request_due(boot) {
                let reply = TIMESYNC_DATA {
                    tc1: (peer(boot + 0.001) * 1e9) as i64,
                    ts1: req.ts1,
                    ..Default::default()
                };
                if answers + 1 == CONVERGED_AFTER {
                    // Before the last answer: the arrival.
                    assert_eq!(c.local_s(5_000_000, boot), boot);
                }
                c.answer(&reply, boot + 0.002);
                answers += 1;
            }
            step += 1;
            boot = 10.0 + step as f64 * 0.005;
        }
        assert!(
            (boot - 10.0 - 50.0).abs() < 0.5,
            "500 answers take 50 s: {boot}"
        );
        // A pose the peer took at its 5 s is our 105 s.
        assert!((c.local_s(5_000_000, boot) - 105.0).abs() < 1e-6);
    }
}
