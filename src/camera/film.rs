//! Transmitters' pose streams → the frames a receiver's camera takes of them.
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
use super::render::{RenderSettings, Renderer, Subject};
use super::tag::{TagBitmap, TagMount, TagPose};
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

impl FilmSettings {
    /// The exposure gain at `t` (s), drifting through `gain_range` from `phase` (rad).
    pub fn gain_at(&self, t: f64, phase: f64) -> f64 {
        let [lo, hi] = self.gain_range;
        lo + (hi - lo) * 0.5 * (1.0 + (t * 0.9 + phase).sin())
    }

    /// The instants of the `blur_steps` poses exposed for a frame at `t` (s), centred on it.
    pub fn exposure_instants(&self, t: f64) -> impl Iterator<Item = f64> + '_ {
        let steps = self.render.blur_steps.max(1);
        (0..steps).map(move |k| {
            let at = if steps == 1 {
                0.0
            } else {
                f64::from(k) / f64::from(steps - 1) - 0.5
            };
            t + at * self.exposure_s
        })
    }
}

/// The stream's pose at `t`, interpolated; `None` outside the stream.
pub fn pose_at(stream: &[PoseSample], t: f64) -> Option<PoseSample> {
    let (first, last) = (stream.first()?, stream.last()?);
    if t < first.t_s || t > last.t_s {
        return None;
    }
    let i = stream
        .partition_point(|s| s.t_s <= t)
        .clamp(1, stream.len() - 1);
    let (a, b) = (&stream[i - 1], &stream[i]);
    let span = b.t_s - a.t_s;
    let f = if span > 0.0 {
        ((t - a.t_s) / span).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = |s: &PoseSample| {
        let w = s.quat_wxyz;
        UnitQuaternion::from_quaternion(Quaternion::new(w[0], w[1], w[2], w[3]))
    };
    let qi = q(a).try_slerp(&q(b), f, 1e-9).unwrap_or_else(|| q(a));
    let p = std::array::from_fn(|k| a.position_m[k] + f * (b.position_m[k] - a.position_m[k]));
    Some(PoseSample::new(t, p, [qi.w, qi.i, qi.j, qi.k]))
}

/// One transmitter filmed: the tag it carries and its pose stream (camera frame).
#[derive(Debug, Clone, Copy)]
pub struct Filmed<'a> {
    /// Its tag.
    pub tag: &'a TagBitmap,
    /// Its poses.
    pub stream: &'a [PoseSample],
}

/// Films the transmitters `filmed` with `renderer`: the frame times (the camera's clock, from
/// the first sample of any stream to the last) and their frames, passed to `each` as they are
/// made. A transmitter is in the frames its stream spans.
pub fn film(
    filmed: &[Filmed<'_>],
    renderer: &Renderer,
    mount: &TagMount,
    settings: &FilmSettings,
    seed: u64,
    mut each: impl FnMut(f64, GrayImage) -> std::io::Result<()>,
) -> std::io::Result<usize> {
    let span = |f: &Filmed| Some((f.stream.first()?.t_s, f.stream.last()?.t_s));
    let Some((first, last)) = filmed
        .iter()
        .filter_map(span)
        .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
    else {
        return Ok(0);
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let phase = rng.random::<f64>() * std::f64::consts::TAU;
    let mut n = 0;
    loop {
        let t = first + n as f64 / settings.fps;
        if t > last {
            return Ok(n);
        }
        let exposed: Vec<Vec<TagPose>> = filmed
            .iter()
            .map(|f| {
                settings
                    .exposure_instants(t)
                    .filter_map(|at| pose_at(f.stream, at))
                    .map(|s| mount.tag_pose(&s))
                    .filter(|p| p.translation.z > 0.0)
                    .collect()
            })
            .collect();
        let subjects: Vec<Subject> = filmed
            .iter()
            .zip(&exposed)
            .map(|(f, poses)| Subject { tag: f.tag, poses })
            .collect();
        let mut render = settings.render.clone();
        render.gain = settings.gain_at(t, phase);
        render.occlusion = (rng.random::<f64>() < settings.occlusion_share).then(|| {
            let (u, v) = (rng.random_range(0.0..0.7), rng.random_range(0.0..0.7));
            [
                u,
                v,
                u + rng.random_range(0.1..0.3),
                v + rng.random_range(0.1..0.3),
            ]
        });
        each(t, renderer.render_scene(&subjects, &render, rng.random()))?;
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
            m.quat_wxyz[0],
            m.quat_wxyz[1],
            m.quat_wxyz[2],
            m.quat_wxyz[3],
        ));
        assert!((half_turn.angle().to_degrees() - 90.0).abs() < 1e-6);
        assert!(pose_at(&s, 1.01).is_none() && pose_at(&s, -0.01).is_none());
        assert_eq!(pose_at(&s, 1.0).unwrap().position_m[0], 1.0);
    }
}
