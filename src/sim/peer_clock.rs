//! PX4's view of its peer's clock (v1.16 `src/lib/timesync/Timesync.cpp`): it sends TIMESYNC
//! requests at 10 Hz and learns the offset of the peer's clock from the answers with a double
//! exponential filter (offset and skew) whose gains fall from 0.05 to 0.003 over the first
//! [`CONVERGED_AFTER`] answers. Once converged it carries a peer's stamp (ODOMETRY `time_usec`)
//! into its own clock with that offset; until then, or when no peer answers, it stamps a
//! message on arrival. So a peer must stamp on the clock it answers TIMESYNC with: a stamp
//! already on PX4's clock gets the offset twice (in SITL the poses jumped 22 s ahead 50 s after
//! connecting, and EKF2 dropped them).
//!
//! Once converged the filter is slow (a time constant of about 30 s) and skips an answer more
//! than [`MAX_DEVIATION_S`] off its estimate; more than [`DEVIANT_BEFORE_RESET`] such answers in
//! a row reset it (PX4: "time jump detected"), and it stamps on arrival for the next 50 s. A
//! clock that changes rate faster than the filter follows (PX4 SITL's lockstep clock ran a
//! quarter slow of the wall clock for seconds on a loaded machine) is therefore carried with an
//! offset that is wrong by up to about a third of a second before the reset.

use crate::mav::dialect::TIMESYNC_DATA;

/// How often PX4 asks (s): 10 Hz.
pub const REQUEST_PERIOD_S: f64 = 0.1;
/// Answers before PX4 uses the offset (Timesync's CONVERGENCE_WINDOW).
pub const CONVERGED_AFTER: u32 = 500;
/// Answers with a longer round trip are not used (s).
const MAX_RTT_S: f64 = 0.010;
/// Once converged, an answer further than this from the estimate is skipped (s).
pub const MAX_DEVIATION_S: f64 = 0.100;
/// Skipped answers in a row beyond which the filter starts again.
pub const DEVIANT_BEFORE_RESET: u32 = 10;
/// The filter's gains at the first answer and once converged (offset and skew alike).
const GAIN_FIRST: f64 = 0.05;
const GAIN_CONVERGED: f64 = 0.003;

/// The peer's clock as PX4 estimates it.
#[derive(Debug, Clone, Default)]
pub struct PeerClock {
    /// Our boot clock minus the peer's (s).
    offset_s: f64,
    /// The offset's change per answer (s).
    skew_s: f64,
    /// Answers taken into the filter since it (re)started.
    answers: u32,
    /// Answers skipped in a row for deviating.
    deviant: u32,
    /// Times the filter started again after deviant answers.
    pub resets: u32,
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

    /// Whether stamps are carried by the offset (else they are arrival times).
    pub fn converged(&self) -> bool {
        self.answers >= CONVERGED_AFTER
    }

    /// An answer to one of our requests (its `ts1` ours, its `tc1` the peer's clock), arriving
    /// at our boot time `boot_s`.
    pub fn answer(&mut self, m: &TIMESYNC_DATA, boot_s: f64) {
        let sent_s = m.ts1 as f64 * 1e-9;
        if boot_s - sent_s >= MAX_RTT_S {
            return;
        }
        let offset = (sent_s + boot_s) / 2.0 - m.tc1 as f64 * 1e-9;
        if self.converged() && (offset - self.offset_s).abs() > MAX_DEVIATION_S {
            self.deviant += 1;
            if self.deviant > DEVIANT_BEFORE_RESET {
                tracing::warn!("sim: time jump detected. Resetting time synchroniser.");
                *self = Self {
                    resets: self.resets + 1,
                    next_request_s: self.next_request_s,
                    ..Self::default()
                };
            }
            return;
        }
        let gain = self.gain();
        if self.answers == 0 {
            self.offset_s = offset;
        } else {
            let before = self.offset_s;
            self.offset_s = gain * offset + (1.0 - gain) * (self.offset_s + self.skew_s);
            self.skew_s = gain * (self.offset_s - before) + (1.0 - gain) * self.skew_s;
        }
        self.answers += 1;
        self.deviant = 0;
    }

    /// The filter's gain for the next answer: a sigmoid from [`GAIN_FIRST`] to
    /// [`GAIN_CONVERGED`] over the convergence window, as v1.16 schedules it.
    fn gain(&self) -> f64 {
        if self.converged() {
            return GAIN_CONVERGED;
        }
        let progress = self.answers as f64 / CONVERGED_AFTER as f64;
        let p = 1.0 - (0.5 * (1.0 - 1.0 / (1.0 - progress))).exp();
        p * GAIN_CONVERGED + (1.0 - p) * GAIN_FIRST
    }

    /// A peer stamp (µs on its clock) on our boot clock (s), for a message that arrived at
    /// `arrival_s`: the stamp carried by the offset once converged, the arrival before.
    pub fn local_s(&self, peer_usec: u64, arrival_s: f64) -> f64 {
        if self.converged() {
            peer_usec as f64 * 1e-6 + self.offset_s
        } else {
            arrival_s
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs the exchange for `secs` seconds of our clock from `start`: the peer's clock is
    /// `peer(ours)`, round trips 2 ms. Returns our clock at the end.
    fn exchange(c: &mut PeerClock, start: f64, secs: f64, peer: impl Fn(f64) -> f64) -> f64 {
        let mut boot = start;
        while boot < start + secs {
            if let Some(req) = c.request_due(boot) {
                let reply = TIMESYNC_DATA {
                    tc1: (peer(boot + 0.001) * 1e9) as i64,
                    ts1: req.ts1,
                    ..Default::default()
                };
                c.answer(&reply, boot + 0.002);
            }
            boot += 0.005;
        }
        boot
    }

    #[test]
    fn stamps_on_arrival_until_converged_then_on_the_peers_clock() {
        let mut c = PeerClock::default();
        // The peer's clock reads 100 s less than ours.
        let peer = |boot_s: f64| boot_s - 100.0;
        let boot = exchange(&mut c, 10.0, 49.8, peer);
        assert!(!c.converged(), "{} answers in 49.8 s", c.answers);
        assert_eq!(c.local_s(5_000_000, boot), boot);
        let boot = exchange(&mut c, boot, 0.5, peer);
        assert!(c.converged());
        // A pose the peer took at its 5 s is our 105 s.
        assert!((c.local_s(5_000_000, boot) - 105.0).abs() < 1e-3);
    }

    /// Answers with a round trip over 10 ms are not taken.
    #[test]
    fn slow_answers_are_not_taken() {
        let mut c = PeerClock::default();
        let req = c.request_due(1.0).unwrap();
        let reply = TIMESYNC_DATA {
            tc1: 5,
            ts1: req.ts1,
            ..Default::default()
        };
        c.answer(&reply, 1.011);
        assert_eq!(c.answers, 0);
        c.answer(&reply, 1.009);
        assert_eq!(c.answers, 1);
    }

    /// Converged on a peer whose clock keeps ours, then our clock runs a quarter slow for
    /// 3 s (PX4 SITL on a loaded machine): the filter cannot follow, the stamps it carries run
    /// ahead of our clock by more than 0.2 s, and after eleven deviant answers it starts again,
    /// stamping on arrival.
    #[test]
    fn a_clock_that_slows_faster_than_the_filter_follows_resets_it() {
        let mut c = PeerClock::default();
        let boot = exchange(&mut c, 10.0, 55.0, |b| b - 3.0);
        assert!(c.converged());
        // Our clock now advances 0.75 s per second of the peer's: the peer's clock is
        // (ours - boot) / 0.75 + peer(boot) from here on.
        let slow = move |b: f64| (b - boot) / 0.75 + boot - 3.0;
        let mut worst_ahead = 0.0_f64;
        let mut t = boot;
        while c.resets == 0 && t < boot + 3.0 {
            t = exchange(&mut c, t, 0.1, slow);
            // a pose the peer takes now, as we stamp it, against our clock now
            let peer_usec = (slow(t) * 1e6) as u64;
            worst_ahead = worst_ahead.max(c.local_s(peer_usec, t) - t);
        }
        assert_eq!(c.resets, 1, "the filter never reset");
        assert!(worst_ahead > 0.2, "stamps at most {worst_ahead:.3} s ahead");
        assert!(!c.converged());
        assert_eq!(c.local_s(123, t), t);
    }
}
