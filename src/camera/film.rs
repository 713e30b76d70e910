//! A transmitter's pose stream → the frames a receiver's camera takes of it.
//!
//! Frames are taken at the camera's own rate (not the stream's), each exposed over
//! `exposure_s` around its time: the stream is interpolated (positions linearly, attitudes by
//! slerp) at `blur_steps` instants across the exposure, which is the motion blur. The exposure
//! gain drifts slowly (an auto-exposure hunting) and, where asked, a random share of frames is
//! partly occluded. Every random draw comes from the seed.

use nalgebra::{Quaternion, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::image::GrayImage;
use super::render::{RenderSettings, Renderer};
use super::tag::{TagMount, TagPose};
use crate::decoder::PoseSample;

/// How the camera films.
#[derive(Debug, Clone, PartialEq)]
pub struct FilmSettings {
    /// Frames per second.
    pub fps: f64,
    /// Exposure time (s).
    pub exposure_s: f64,
    /// The renderer's settings (its `gain` and `occlusion` are set per frame from the two below).
    pub render: RenderSettings,
    /// The gain drifts between these bounds, with a period of about 7 s.
    pub gain_range: [f64; 2],
    /// Share of frames with a random box over part of the transmitter.
    pub occlusion_share: f64,
}

impl Default for FilmSettings {
    /// 30 frames/s, 8 ms exposure, gain 0.8-1.1, no occlusion.
    fn default() -> Self {
        Self {
            fps: 30.0,
            exposure_s: 0.008,
            render: RenderSettings::default(),
            gain_range: [0.8, 1.1],
            occlusion_share: 0.0,
        }
    }
}

/// The stream's pose at `t`, interpolated; `None` outside the stream.
pub fn pose_at(stream: &[PoseSample], t: f64) -> Option<PoseSample> {
    let (first, last) = (stream.first()?, stream.last()?);
    if t < first.t_s || t > last.t_s {
        return None;
    }
    let i = stream.partition_point(|s| s.t_s <= t).clamp(1, stream.len() - 1);
    let (a, b) = (&stream[i - 1], &stream[i]);
    let span = b.t_s - a.t_s;
    let f = if span > 0.0 { ((t - a.t_s) / span).clamp(0.0, 1.0) } else { 0.0 };
    let q = |s: &PoseSample| {
        let w = s.quat_wxyz;
        UnitQuaternion::from_quaternion(Quaternion::new(w[0], w[1], w[2], w[3]))
    };
    let qi = q(a).try_slerp(&q(b), f, 1e-9).unwrap_or_else(|| q(a));
    let p = std::array::from_fn(|k| a.position_m[k] + f * (b.position_m[k] - a.position_m[k]));
    Some(PoseSample::new(t, p, [qi.w, qi.i, qi.j, qi.k]))
}

/// Films `stream` with `renderer`: the frame times (the camera's clock, from the stream's
/// first sample) and their frames, passed to `each` as they are made.
pub fn film(
    stream: &[PoseSample],
    renderer: &Renderer,
    mount: &TagMount,
    settings: &FilmSettings,
    seed: u64,
    mut each: impl FnMut(f64, GrayImage) -> std::io::Result<()>,
) -> std::io::Result<usize> {
    let (Some(first), Some(last)) = (stream.first(), stream.last()) else {
        return Ok(0);
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let steps = settings.render.blur_steps.max(1);
    let phase = rng.random::<f64>() * std::f64::consts::TAU;
    let mut n = 0;
    loop {
        let t = first.t_s + n as f64 / settings.fps;
        if t > last.t_s {
            return Ok(n);
        }
        let poses: Vec<TagPose> = (0..steps)
            .filter_map(|k| {
                let f = if steps == 1 { 0.0 } else { f64::from(k) / f64::from(steps - 1) - 0.5 };
                pose_at(stream, t + f * settings.exposure_s)
            })
            .map(|s| mount.tag_pose(&s))
            .filter(|p| p.translation.z > 0.0)
            .collect();
        let [lo, hi] = settings.gain_range;
        let mut render = settings.render.clone();
        render.gain = lo + (hi - lo) * 0.5 * (1.0 + (t * 0.9 + phase).sin());
        render.occlusion = (rng.random::<f64>() < settings.occlusion_share).then(|| {
            let (u, v) = (rng.random_range(0.0..0.7), rng.random_range(0.0..0.7));
            [u, v, u + rng.random_range(0.1..0.3), v + rng.random_range(0.1..0.3)]
        });
        each(t, renderer.render(&poses, &render, rng.random()))?;
        n += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_samples_and_not_beyond() {
        let s = [
            PoseSample::new(0.0, [0.0, 0.0, 4.0], [1.0, 0.0, 0.0, 0.0]),
            PoseSample::new(1.0, [1.0, 0.0, 4.0], [0.0, 0.0, 1.0, 0.0]),
        ];
        let m = pose_at(&s, 0.5).unwrap();
        assert!((m.position_m[0] - 0.5).abs() < 1e-12);
        let half_turn = UnitQuaternion::from_quaternion(Quaternion::new(
            m.quat_wxyz[0], m.quat_wxyz[1], m.quat_wxyz[2], m.quat_wxyz[3],
        ));
        assert!((half_turn.angle().to_degrees() - 90.0).abs() < 1e-6);
        assert!(pose_at(&s, 1.01).is_none() && pose_at(&s, -0.01).is_none());
        assert_eq!(pose_at(&s, 1.0).unwrap().position_m[0], 1.0);
    }
}
