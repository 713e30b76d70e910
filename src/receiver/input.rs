//! What the listener refuses, and the counters of it.
//!
//! Every source hands samples to one [`Gate`]; a sample that fails is counted under its
//! [`BadInput`] kind, the first of each kind is logged (with what was wrong), and it is skipped.
//! The listener never stops on bad input.

use std::fmt;

use crate::decoder::PoseSample;

/// Why a sample was skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BadInput {
    /// Not parseable (bad JSON, wrong column count, not a number).
    Malformed,
    /// A time, position or orientation that is not finite, or a zero quaternion.
    NonFinite,
    /// A MAVLink ODOMETRY in another frame than the configured one.
    WrongFrame,
    /// A timestamp not after the previous sample's.
    Backwards,
    /// A sample that arrived too long after it was taken (live sources).
    Stale,
    /// A camera frame with no tag of the transmitter in view.
    NoTag,
    /// A camera frame that cannot be read (corrupt, missing, another size than calibrated).
    BadFrame,
    /// A pose whose capture no report of the receiver's own attitude or position is near, so
    /// that its motion cannot be taken out ([`super::ego`]).
    NoOwnPose,
}

impl BadInput {
    /// All kinds, in report order.
    pub const ALL: [BadInput; 8] = [
        BadInput::Malformed,
        BadInput::NonFinite,
        BadInput::WrongFrame,
        BadInput::Backwards,
        BadInput::Stale,
        BadInput::NoTag,
        BadInput::BadFrame,
        BadInput::NoOwnPose,
    ];

    fn index(self) -> usize {
        Self::ALL.iter().position(|k| *k == self).expect("listed")
    }

    /// Short name.
    pub fn name(self) -> &'static str {
        match self {
            BadInput::Malformed => "malformed",
            BadInput::NonFinite => "non-finite",
            BadInput::WrongFrame => "wrong frame",
            BadInput::Backwards => "backwards time",
            BadInput::Stale => "stale",
            BadInput::NoTag => "no tag in view",
            BadInput::BadFrame => "unreadable frame",
            BadInput::NoOwnPose => "receiver's own pose unknown",
        }
    }
}

/// Counters of one listener.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct InputStats {
    /// Samples accepted.
    pub accepted: u64,
    /// Samples skipped, per kind (order of [`BadInput::ALL`]).
    pub skipped: [u64; BadInput::ALL.len()],
}

impl InputStats {
    /// Counts a skipped sample; logs the first of its kind.
    pub fn skip(&mut self, kind: BadInput, detail: &str) {
        let n = &mut self.skipped[kind.index()];
        if *n == 0 {
            tracing::warn!(
                "skipping {} input: {detail} (further ones are counted, not logged)",
                kind.name()
            );
        }
        *n += 1;
    }

    /// Skipped samples of one kind.
    pub fn skipped(&self, kind: BadInput) -> u64 {
        self.skipped[kind.index()]
    }

    /// All skipped samples.
    pub fn skipped_total(&self) -> u64 {
        self.skipped.iter().sum()
    }
}

impl fmt::Display for InputStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} accepted", self.accepted)?;
        for k in BadInput::ALL {
            let n = self.skipped(k);
            if n > 0 {
                write!(f, ", {n} {}", k.name())?;
            }
        }
        Ok(())
    }
}

/// Checks samples in arrival order.
#[derive(Debug, Clone)]
pub struct Gate {
    /// Largest delay (receive time minus capture time, above the smallest delay seen) accepted
    /// from a live source (s).
    pub max_delay_s: f64,
    last_t: Option<f64>,
    min_offset: Option<f64>,
}

impl Gate {
    /// A gate accepting live samples up to `max_delay_s` late.
    pub fn new(max_delay_s: f64) -> Self {
        Self {
            max_delay_s,
            last_t: None,
            min_offset: None,
        }
    }

    /// Checks a sample; `received_s` is the local receive time of a live sample (any origin,
    /// seconds), `None` for a replay. The sample's own clock may have another origin: the
    /// smallest `received - t` seen is taken as the clock offset plus the least latency.
    pub fn check(
        &mut self,
        s: &PoseSample,
        received_s: Option<f64>,
    ) -> Result<(), (BadInput, String)> {
        let finite = s.t_s.is_finite()
            && s.position_m.iter().all(|v| v.is_finite())
            && s.quat_wxyz.iter().all(|v| v.is_finite());
        let qn = s.quat_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !finite || qn < 1e-6 {
            return Err((
                BadInput::NonFinite,
                format!("t {} p {:?} q {:?}", s.t_s, s.position_m, s.quat_wxyz),
            ));
        }
        if let Some(last) = self.last_t {
            if s.t_s <= last {
                return Err((
                    BadInput::Backwards,
                    format!("t = {:.3} s after t = {last:.3} s", s.t_s),
                ));
            }
        }
        if let Some(rx) = received_s {
            let offset = rx - s.t_s;
            let best = self.min_offset.map_or(offset, |m: f64| m.min(offset));
            self.min_offset = Some(best);
            let late = offset - best;
            if late > self.max_delay_s {
                return Err((
                    BadInput::Stale,
                    format!(
                        "t = {:.3} s arrived {late:.2} s late (limit {:.2} s)",
                        s.t_s, self.max_delay_s
                    ),
                ));
            }
        }
        self.last_t = Some(s.t_s);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t: f64) -> PoseSample {
        PoseSample::new(t, [0.0, 0.0, 3.0], [1.0, 0.0, 0.0, 0.0])
    }

    #[test]
    fn gate_refuses_each_kind() {
        let mut g = Gate::new(0.5);
        assert!(g.check(&at(10.0), Some(100.0)).is_ok());
        assert_eq!(
            g.check(&at(9.0), Some(100.1)).unwrap_err().0,
            BadInput::Backwards
        );
        assert_eq!(
            g.check(&at(10.0), Some(100.1)).unwrap_err().0,
            BadInput::Backwards
        );
        let mut nan = at(11.0);
        nan.position_m[1] = f64::NAN;
        assert_eq!(
            g.check(&nan, Some(101.0)).unwrap_err().0,
            BadInput::NonFinite
        );
        let mut zero = at(11.0);
        zero.quat_wxyz = [0.0; 4];
        assert_eq!(
            g.check(&zero, Some(101.0)).unwrap_err().0,
            BadInput::NonFinite
        );
        // taken at 11, received at 102: 1 s later than the best offset (90)
        assert_eq!(
            g.check(&at(11.0), Some(102.0)).unwrap_err().0,
            BadInput::Stale
        );
        // a refused sample does not move the clock: 11.0 is still accepted on time
        assert!(g.check(&at(11.0), Some(101.05)).is_ok());
        // replays have no receive time: no staleness
        assert!(g.check(&at(50.0), None).is_ok());
    }

    #[test]
    fn stats_count_per_kind() {
        let mut s = InputStats::default();
        s.skip(BadInput::Malformed, "x");
        s.skip(BadInput::Malformed, "y");
        s.skip(BadInput::Stale, "z");
        s.accepted = 7;
        assert_eq!(s.skipped(BadInput::Malformed), 2);
        assert_eq!(s.skipped_total(), 3);
        assert_eq!(s.to_string(), "7 accepted, 2 malformed, 1 stale");
    }
}
