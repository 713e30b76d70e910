//! Observation noise that mimics a monocular RGB pose estimator.
//!
//! Per frame, independently (white):
//! - position: Gaussian, σ_depth = `depth_sigma_m + depth_sigma_per_m · d` along the line of sight
//!   and σ_lat = `lateral_sigma_m + lateral_sigma_per_m · d` across it (d = distance to the camera):
//!   a monocular estimator infers depth from apparent size, so its depth error grows faster;
//! - orientation: `R_obs = Exp(ξ) R`, ξ ~ N(0, σ_r² I₃) with σ_r = `rotation_sigma_deg +
//!   rotation_sigma_per_m_deg · d`;
//! - outliers (probability `outlier_prob`): an extra isotropic position error of σ =
//!   `outlier_sigma_per_m · d`;
//! - dropouts (probability `dropout_prob`, never the first frame): the estimator repeats its last
//!   output pose, as a tracker does when a detection fails.

use nalgebra::{Rotation3, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

use super::config::NoiseSection;

/// An observed pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observed {
    /// Position, observer frame [m].
    pub pos: Vector3<f64>,
    /// Orientation, body → observer.
    pub rot: Rotation3<f64>,
}

fn normal3<R: Rng>(rng: &mut R) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// Position σ (along, across) the line of sight at distance `d` [m].
pub fn position_sigmas(cfg: &NoiseSection, d: f64) -> (f64, f64) {
    (
        cfg.depth_sigma_m + cfg.depth_sigma_per_m * d,
        cfg.lateral_sigma_m + cfg.lateral_sigma_per_m * d,
    )
}

/// Observes a true pose sequence, in place of `out` (same length as `truth`).
pub(crate) fn observe<R: Rng>(
    rng: &mut R,
    cfg: &NoiseSection,
    truth: &[Observed],
    out: &mut Vec<Observed>,
) {
    out.clear();
    for t in truth {
        let o = observe_frame(rng, cfg, t, out.last());
        out.push(o);
    }
}

/// Observes one frame; `last` is the previous output (a dropout repeats it; none on the first
/// frame). Every random number is drawn for every frame, so the stream does not depend on
/// outcomes.
pub(crate) fn observe_frame<R: Rng>(
    rng: &mut R,
    cfg: &NoiseSection,
    t: &Observed,
    last: Option<&Observed>,
) -> Observed {
    let deg = std::f64::consts::PI / 180.0;
    let n = normal3(rng);
    let xi = normal3(rng);
    let u_drop: f64 = rng.random();
    let u_out: f64 = rng.random();
    let o = normal3(rng);
    if let Some(last) = last.filter(|_| u_drop < cfg.dropout_prob) {
        return *last;
    }
    let d = t.pos.norm();
    let (s_dep, s_lat) = position_sigmas(cfg, d);
    let los = if d > 1e-9 { t.pos / d } else { Vector3::z() };
    let helper = if los.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = los.cross(&helper).normalize();
    let e2 = los.cross(&e1);
    let mut pos = t.pos + los * (s_dep * n.x) + e1 * (s_lat * n.y) + e2 * (s_lat * n.z);
    if u_out < cfg.outlier_prob {
        pos += o * (cfg.outlier_sigma_per_m * d);
    }
    let s_rot = (cfg.rotation_sigma_deg + cfg.rotation_sigma_per_m_deg * d) * deg;
    let rot = Rotation3::new(xi * s_rot) * t.rot;
    Observed { pos, rot }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn noise_free_config_is_the_identity() {
        let cfg = NoiseSection::noiseless();
        let truth: Vec<Observed> = (0..10)
            .map(|i| Observed {
                pos: Vector3::new(i as f64, 1.0, 3.0),
                rot: Rotation3::from_euler_angles(0.1 * i as f64, 0.2, 0.3),
            })
            .collect();
        let mut out = Vec::new();
        observe(&mut ChaCha8Rng::seed_from_u64(1), &cfg, &truth, &mut out);
        for (a, b) in truth.iter().zip(&out) {
            assert!((a.pos - b.pos).norm() < 1e-15);
            assert!(a.rot.angle_to(&b.rot) < 1e-12);
        }
    }
}
