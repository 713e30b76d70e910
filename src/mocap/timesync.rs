//! TIMESYNC (MAVLink's two-way time transfer): the autopilot's boot clock seen from here, so that
//! ODOMETRY carries the time the pose was taken *on the autopilot's clock* and the EKF fuses it at
//! the right moment (PX4 and ArduPilot both answer TIMESYNC).
//!
//! A request carries our clock in `ts1` and `tc1 = 0`; the reply echoes `ts1` and puts the
//! autopilot's clock in `tc1`. With the round trip `rtt = now - ts1`, the offset is
//! `tc1 + rtt / 2 - now`. Of the last [`WINDOW`] samples the one with the shortest round trip is
//! kept: queueing only ever adds delay, so the fastest exchange is the most symmetric one.
//!
//! The two clocks need not run at the same rate: PX4 SITL's ran 2 to 3 % slow on a loaded
//! machine, and a sample 8 s old was then 0.2 s off, which EKF2 took as a late pose (its estimate
//! trailed the poses by about 0.25 s). So the offset is carried from that sample to now at the
//! rate the window's samples drift (a least-squares line through them).

use std::collections::VecDeque;

use crate::mav::dialect::TIMESYNC_DATA;

/// The companion's own clock, ns: CLOCK_MONOTONIC, the time since this computer booted. Every
/// process reads the same clock, so a bridge started after another one (the next `fly`, a
/// `mocap` after a flight) carries on the clock the autopilot learnt from the last; PX4 v1.16
/// takes a clock that starts again at zero for a time jump ("time jump detected. Resetting time
/// synchroniser."), and in SITL its EKF2 then stopped fusing the poses within seconds, with the
/// vehicle in the air. Not the wall clock, which NTP may step (a Raspberry Pi has no RTC).
pub fn monotonic_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec it is handed; CLOCK_MONOTONIC exists on
    // every system this runs on (Linux, macOS), so it cannot fail.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as i64 * 1_000_000_000 + ts.tv_nsec as i64
}

/// Samples the offset is chosen from.
pub const WINDOW: usize = 8;
/// The drift rate taken at most (a clock 10 % off is a broken one, not a drifting one).
const MAX_DRIFT: f64 = 0.1;

/// One exchange: when its reply came (our clock), its round trip and its offset (ns).
#[derive(Debug, Clone, Copy)]
struct Sample {
    at_ns: i64,
    rtt_ns: i64,
    offset_ns: i64,
}

/// The offset estimate.
#[derive(Debug, Clone, Default)]
pub struct TimeSync {
    samples: VecDeque<Sample>,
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
            self.samples.push_back(Sample {
                at_ns: now_ns,
                rtt_ns: rtt,
                offset_ns: m.tc1 + rtt / 2 - now_ns,
            });
            if self.samples.len() > WINDOW {
                self.samples.pop_front();
            }
        }
        None
    }

    /// The autopilot's clock minus ours (ns) at our time `now_ns`, once a reply came.
    pub fn offset_ns(&self, now_ns: i64) -> Option<i64> {
        let best = self.samples.iter().min_by_key(|s| s.rtt_ns)?;
        let carried = self.drift() * (now_ns - best.at_ns) as f64;
        Some(best.offset_ns + carried.round() as i64)
    }

    /// How fast the offset changes (ns per ns): the slope of a least-squares line through the
    /// window's samples, 0 with fewer than three or over less than two seconds.
    pub fn drift(&self) -> f64 {
        let n = self.samples.len();
        let first = match (self.samples.front(), self.samples.back()) {
            (Some(f), Some(l)) if n >= 3 && l.at_ns - f.at_ns >= 2_000_000_000 => f,
            _ => return 0.0,
        };
        let x: Vec<f64> = self
            .samples
            .iter()
            .map(|s| (s.at_ns - first.at_ns) as f64)
            .collect();
        let y: Vec<f64> = self
            .samples
            .iter()
            .map(|s| (s.offset_ns - first.offset_ns) as f64)
            .collect();
        let (mx, my) = (
            x.iter().sum::<f64>() / n as f64,
            y.iter().sum::<f64>() / n as f64,
        );
        let sxx: f64 = x.iter().map(|x| (x - mx).powi(2)).sum();
        let sxy: f64 = x.iter().zip(&y).map(|(x, y)| (x - mx) * (y - my)).sum();
        (sxy / sxx).clamp(-MAX_DRIFT, MAX_DRIFT)
    }

    /// Shortest round trip of the window (ns).
    pub fn best_rtt_ns(&self) -> Option<i64> {
        self.samples.iter().map(|s| s.rtt_ns).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fastest_exchange_sets_the_offset() {
        let mut ts = TimeSync::default();
        assert!(ts.offset_ns(0).is_none());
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
        assert_eq!(ts.offset_ns(2_002_000_000), Some(off));
        assert_eq!(ts.best_rtt_ns(), Some(2_000_000));
        // the autopilot's own request is answered with our clock
        let req = TimeSync::request(77, (1, 1));
        let answer = ts.handle(&req, 123).unwrap();
        assert_eq!((answer.tc1, answer.ts1), (123, 77));
    }

    /// An autopilot clock running 3 % slow (PX4 SITL on a loaded machine), sampled once a
    /// second with round trips of 1 to 9 ms: the offset stays within 5 ms of the truth 8 s on,
    /// where the fastest old sample alone is 0.1 s off or more.
    #[test]
    fn a_clock_that_runs_slow_is_followed() {
        let (rate, start_off) = (0.97, 40_000_000_000_i64);
        let autopilot = |ours: i64| start_off + (ours as f64 * rate) as i64;
        let mut ts = TimeSync::default();
        let mut fastest_alone = None;
        for k in 0..8_i64 {
            let sent = 1_000_000_000 * (k + 1);
            let rtt = 1_000_000 + (k * 7 % 9) * 1_000_000;
            let reply = TIMESYNC_DATA {
                tc1: autopilot(sent + rtt / 2),
                ts1: sent,
                ..Default::default()
            };
            ts.handle(&reply, sent + rtt);
            if k == 0 {
                fastest_alone = Some(reply.tc1 + rtt / 2 - (sent + rtt));
            }
        }
        let now = 16_000_000_000;
        let truth = autopilot(now) - now;
        let err = (ts.offset_ns(now).unwrap() - truth).abs();
        assert!(err < 5_000_000, "off by {} ms", err / 1_000_000);
        assert!((ts.drift() + 0.03).abs() < 1e-3, "drift {}", ts.drift());
        assert!((fastest_alone.unwrap() - truth).abs() > 100_000_000);
    }
}
