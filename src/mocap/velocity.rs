//! A velocity for poses whose source sends none: the least-squares slope of the positions over
//! the last [`WINDOW_S`] of the source's own clock (its stamps, not the arrival times, which
//! carry the network's jitter). An EKF told the velocity follows a moving vehicle with less lag
//! than from positions alone: ArduCopter 4.5.7 SITL fusing this velocity with the poses
//! (EK3_SRC1_VELXY / VELZ 6) tracked messages.toml to 0.040 m RMS of the truth (0.038 m fed the
//! true velocity), against 0.052 m on positions only (docs/sitl/README.md, session 20).

use std::collections::VecDeque;

use nalgebra::{Point3, Vector3};

/// How far back the slope is fitted (s): long enough to average a mocap's millimetres of
/// noise over several frames, short enough to lag a kineme by no more than half of it.
pub const WINDOW_S: f64 = 0.06;
/// Poses a slope needs.
const MIN_POSES: usize = 3;

/// The recent positions of one source.
#[derive(Debug, Clone, Default)]
pub struct Differentiator {
    recent: VecDeque<(f64, Point3<f64>)>,
}

impl Differentiator {
    /// Takes the pose at source time `t_s`; returns the velocity (m/s) once the window holds
    /// enough poses.
    pub fn push(&mut self, t_s: f64, p: Point3<f64>) -> Option<Vector3<f64>> {
        self.recent.push_back((t_s, p));
        while self.recent.front().is_some_and(|(t, _)| t_s - t > WINDOW_S) {
            self.recent.pop_front();
        }
        let n = self.recent.len();
        if n < MIN_POSES {
            return None;
        }
        let mean_t = self.recent.iter().map(|(t, _)| t).sum::<f64>() / n as f64;
        let mean_p = self
            .recent
            .iter()
            .map(|(_, p)| p.coords)
            .sum::<Vector3<f64>>()
            / n as f64;
        let (mut stt, mut stp) = (0.0, Vector3::zeros());
        for (t, p) in &self.recent {
            stt += (t - mean_t).powi(2);
            stp += (p.coords - mean_p) * (t - mean_t);
        }
        (stt > 0.0).then(|| stp / stt)
    }

    /// Forgets the history (the source jumped: a slope across the jump is no velocity).
    pub fn reset(&mut self) {
        self.recent.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_motion_gives_its_velocity_and_a_jump_starts_again() {
        let mut d = Differentiator::default();
        let v = Vector3::new(0.3, -0.2, 0.1);
        let at = |t: f64| Point3::from(v * t) + Vector3::new(1.0, 2.0, -1.0);
        assert_eq!(d.push(0.0, at(0.0)), None);
        assert_eq!(d.push(0.01, at(0.01)), None);
        let got = d.push(0.02, at(0.02)).unwrap();
        assert!((got - v).norm() < 1e-9, "{got}");
        for k in 3..20 {
            d.push(k as f64 * 0.01, at(k as f64 * 0.01));
        }
        assert_eq!(d.recent.len(), 7, "the window keeps 60 ms at 100 Hz");
        d.reset();
        assert_eq!(d.push(0.3, at(5.0)), None);
    }
}
