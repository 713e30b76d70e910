//! Frames of a transmitter in the receiver's camera, for tests and the demo: its tag on a white
//! plate, on the dark silhouette of a quadrotor seen from behind (arms, rotor discs, legs), over
//! a textured background; with motion blur over the exposure, lens distortion, sensor noise,
//! exposure changes and partial occlusion.
//!
//! Each pixel is ray-traced against the transmitter's plane (the tag, its plate and the airframe
//! silhouette are flat, in the tag's plane) with `supersample`² rays, at `blur_steps` poses
//! spread over the exposure; pixels outside the projected airframe keep the background, so a
//! frame costs about as much as the transmitter is large in it.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::image::GrayImage;
use super::intrinsics::CameraModel;
use super::tag::{TagBitmap, TagPose};

/// How a frame is exposed and degraded.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSettings {
    /// Rays per pixel along each axis (anti-aliasing).
    pub supersample: u32,
    /// Poses averaged over the exposure (motion blur); 1 is a still frame.
    pub blur_steps: u32,
    /// Sensor read noise, 1 sigma (grey levels).
    pub noise_sigma: f64,
    /// Exposure gain on the scene's radiance (1: nominal; the tag's white reads 215).
    pub gain: f64,
    /// A grey box over each transmitter, as fractions of its extent in the image
    /// (`[u0, v0, u1, v1]` in 0..1, e.g. a branch or another drone crossing it).
    pub occlusion: Option<[f64; 4]>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            supersample: 2,
            blur_steps: 3,
            noise_sigma: 2.0,
            gain: 1.0,
            occlusion: None,
        }
    }
}

/// Entries of the sensor-noise table: over three 640x480 frames.
const NOISE_TABLE: usize = 1 << 20;
const NOISE_TABLE_SEED: u64 = 0x5e45_0a15;

const WHITE: f64 = 215.0;
const BLACK: f64 = 25.0;
const AIRFRAME: f64 = 45.0;

/// Draws frames of transmitters in one camera.
#[derive(Debug, Clone)]
pub struct Renderer {
    camera: CameraModel,
    tag_size_m: f64,
    /// Sensor noise, drawn once: pairs of a standard normal and a uniform dither in [-0.5, 0.5).
    noise: Vec<(f32, f32)>,
    /// Each pixel's viewing ray (undistorted normalised x, y), row-major.
    rays: Vec<(f32, f32)>,
    background: GrayImage,
}

impl Renderer {
    /// A renderer for `camera`, of transmitters carrying tags `tag_size_m` wide.
    pub fn new(camera: CameraModel, tag_size_m: f64) -> Self {
        let (w, h) = (camera.width, camera.height);
        let rays = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| {
                let (x, y) = camera.ray(f64::from(u), f64::from(v));
                (x as f32, y as f32)
            })
            .collect();
        let background = GrayImage {
            width: w,
            height: h,
            // a bright sky fading to darker ground, with soft clouds: texture but no edges
            pixels: (0..h)
                .flat_map(|v| (0..w).map(move |u| (u, v)))
                .map(|(u, v)| {
                    let (x, y) = (f64::from(u) / f64::from(w), f64::from(v) / f64::from(h));
                    let sky = 170.0 - 60.0 * y;
                    let clouds = 12.0 * (6.0 * x + 2.0 * y).sin() * (4.0 * y - 3.0 * x).cos();
                    (sky + clouds).clamp(0.0, 255.0) as u8
                })
                .collect(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(NOISE_TABLE_SEED);
        let normal = Normal::new(0.0f32, 1.0).expect("unit normal");
        let noise = (0..NOISE_TABLE)
            .map(|_| (normal.sample(&mut rng), rng.random::<f32>() - 0.5))
            .collect();
        Self {
            camera,
            tag_size_m,
            noise,
            rays,
            background,
        }
    }

    /// The camera it draws for.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// The pixel box (u0, v0, u1, v1) the airframe can cover at these poses; empty if unseen.
    fn footprint(&self, poses: &[TagPose]) -> (u32, u32, u32, u32) {
        let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for pose in poses {
            for (a, b) in [
                (-EXTENT_X, -EXTENT_Y),
                (EXTENT_X, -EXTENT_Y),
                (EXTENT_X, EXTENT_Y),
                (-EXTENT_X, EXTENT_Y),
            ] {
                let p =
                    pose.rotation * Vector3::new(a, b, 0.0) * self.tag_size_m + pose.translation;
                match self.camera.project(&p) {
                    Some([u, v]) => {
                        u0 = u0.min(u);
                        v0 = v0.min(v);
                        u1 = u1.max(u);
                        v1 = v1.max(v);
                    }
                    // a corner behind the camera: the airframe may span the frame
                    None => return (0, 0, self.camera.width, self.camera.height),
                }
            }
        }
        let clamp = |x: f64, n: u32| x.clamp(0.0, f64::from(n)) as u32;
        (
            clamp(u0.floor() - 2.0, self.camera.width),
            clamp(v0.floor() - 2.0, self.camera.height),
            clamp(u1.ceil() + 3.0, self.camera.width),
            clamp(v1.ceil() + 3.0, self.camera.height),
        )
    }

    /// A frame of the transmitter carrying `tag`, exposed over `poses` (the tag's poses spread
    /// over the exposure; one for a still frame), degraded as `settings` says, with noise drawn
    /// from `seed`.
    pub fn render(
        &self,
        tag: &TagBitmap,
        poses: &[TagPose],
        settings: &RenderSettings,
        seed: u64,
    ) -> GrayImage {
        self.render_scene(&[Subject { tag, poses }], settings, seed)
    }

    /// A frame of several transmitters, each with its own tag and poses over the exposure; the
    /// nearer ones drawn over the farther.
    pub fn render_scene(
        &self,
        subjects: &[Subject<'_>],
        settings: &RenderSettings,
        seed: u64,
    ) -> GrayImage {
        let mut frame = self.background.clone();
        let mut order: Vec<&Subject> = subjects.iter().filter(|s| !s.poses.is_empty()).collect();
        let depth = |s: &Subject| s.poses[0].translation.norm();
        order.sort_by(|a, b| depth(b).total_cmp(&depth(a)));
        for subject in order {
            self.draw(&mut frame, subject, settings);
        }
        if settings.noise_sigma > 0.0 {
            // Each frame reads the table in order from its own random start: a fresh-looking
            // draw at the cost of an add (drawing 300,000 normals a frame was most of a frame's
            // cost), and in order, not strided, since a strided walk of the table missed the
            // cache at every pixel.
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let start = rng.random_range(0..NOISE_TABLE);
            let sigma = settings.noise_sigma as f32;
            let table = self.noise[start..].iter().chain(self.noise.iter());
            for (p, (n, dither)) in frame.pixels.iter_mut().zip(table) {
                // the sub-level dither keeps the mean unbiased by the rounding, which is a
                // truncation of +0.5 (`round` is a libm call, a third of the frame's cost)
                *p = (f32::from(*p) + n * sigma + dither + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
        frame
    }

    /// Draws one transmitter over `frame`, and the occluder over it.
    fn draw(&self, frame: &mut GrayImage, subject: &Subject<'_>, settings: &RenderSettings) {
        let (w, fx, fy) = (self.camera.width as usize, self.camera.fx, self.camera.fy);
        let (u0, v0, u1, v1) = self.footprint(subject.poses);
        let ss = settings.supersample.max(1);
        let offsets: Vec<f64> = (0..ss)
            .map(|i| (f64::from(i) + 0.5) / f64::from(ss) - 0.5)
            .collect();
        let rays_per_pixel = f64::from(ss * ss) * subject.poses.len() as f64;
        let planes: Vec<Plane> = subject
            .poses
            .iter()
            .map(|p| Plane::new(p, self.tag_size_m))
            .collect();
        for v in v0..v1 {
            for u in u0..u1 {
                let i = v as usize * w + u as usize;
                let (x, y) = (f64::from(self.rays[i].0), f64::from(self.rays[i].1));
                let back = f64::from(frame.pixels[i]);
                let mut sum = 0.0;
                for plane in &planes {
                    for dy in &offsets {
                        for dx in &offsets {
                            // a sub-pixel step is a step of 1/f in the ray (distortion is smooth)
                            sum += plane
                                .hit(x + dx / fx, y + dy / fy)
                                .and_then(|(a, b)| airframe(subject.tag, a, b))
                                .map_or(back, |r| r * settings.gain);
                        }
                    }
                }
                frame.pixels[i] = (sum / rays_per_pixel).clamp(0.0, 255.0) as u8;
            }
        }
        if let Some([a, b, c, d]) = settings.occlusion {
            let lerp = |lo: u32, hi: u32, f: f64| {
                (f64::from(lo) + f * f64::from(hi.saturating_sub(lo))) as u32
            };
            for v in lerp(v0, v1, b)..lerp(v0, v1, d) {
                for u in lerp(u0, u1, a)..lerp(u0, u1, c) {
                    frame.pixels[v as usize * w + u as usize] = 90;
                }
            }
        }
    }
}

/// A tag's plane at one pose, ready for rays: its normal, its distance along it, and the rotation
/// back into the tag's frame (rows), in plain numbers (a frame casts about 10^5 rays).
struct Plane {
    n: [f64; 3],
    n_dot_t: f64,
    to_tag: [[f64; 3]; 3],
    t: [f64; 3],
    per_size: f64,
}

impl Plane {
    fn new(pose: &TagPose, tag_size_m: f64) -> Self {
        let r = pose.rotation.matrix();
        let n = [r[(0, 2)], r[(1, 2)], r[(2, 2)]];
        let t = [pose.translation.x, pose.translation.y, pose.translation.z];
        Self {
            n,
            n_dot_t: n[0] * t[0] + n[1] * t[1] + n[2] * t[2],
            // the inverse of a rotation is its transpose: its rows are the matrix's columns
            to_tag: std::array::from_fn(|i| [r[(0, i)], r[(1, i)], r[(2, i)]]),
            t,
            per_size: 1.0 / tag_size_m,
        }
    }

    /// Where the ray through normalised (x, y) meets the plane, in tag sizes from the tag's
    /// centre (x right, y down); `None` if it misses (parallel, or behind the camera).
    fn hit(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let denom = self.n[0] * x + self.n[1] * y + self.n[2];
        if denom.abs() < 1e-9 {
            return None;
        }
        let s = self.n_dot_t / denom;
        if s <= 0.0 {
            return None;
        }
        let p = [x * s - self.t[0], y * s - self.t[1], s - self.t[2]];
        let dot = |row: &[f64; 3]| row[0] * p[0] + row[1] * p[1] + row[2] * p[2];
        Some((
            dot(&self.to_tag[0]) * self.per_size,
            dot(&self.to_tag[1]) * self.per_size,
        ))
    }
}

/// One transmitter in a frame: its tag, and its tag's poses spread over the exposure.
#[derive(Debug, Clone, Copy)]
pub struct Subject<'a> {
    /// The tag it carries.
    pub tag: &'a TagBitmap,
    /// The tag's poses over the exposure (camera frame).
    pub poses: &'a [TagPose],
}

/// The airframe's half extent in the tag plane, in tag sizes: arms 1.6 to each side, legs
/// 0.9 down, rotor discs 0.7 up.
const EXTENT_X: f64 = 1.8;
const EXTENT_Y: f64 = 1.0;

/// The radiance of the transmitter at (x, y) of its tag plane, in tag sizes from the tag's
/// centre (x right, y down); `None` off the airframe.
fn airframe(tag: &TagBitmap, x: f64, y: f64) -> Option<f64> {
    if let Some(white) = tag.is_white(x, y) {
        return Some(if white { WHITE } else { BLACK });
    }
    let plate = 0.5 * (tag.total_width as f64 + 1.0) / tag.width_at_border as f64;
    if x.abs() <= plate && y.abs() <= plate {
        return Some(WHITE); // the plate's margin: a second cell of quiet zone
    }
    let arm = x.abs() <= 1.6 && y.abs() <= 0.06;
    let disc = {
        // rotor discs seen from behind: flat ellipses at the arm tips
        let (dx, dy) = ((x.abs() - 1.3) / 0.5, (y + 0.12) / 0.06);
        dx * dx + dy * dy <= 1.0
    };
    let leg = (x.abs() - 0.55).abs() <= 0.04 && (0.0..=0.9).contains(&y);
    let body = x.abs() <= 0.75 && (-0.7..=0.72).contains(&y);
    (arm || disc || leg || body).then_some(AIRFRAME)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn square_on(z: f64) -> TagPose {
        TagPose {
            rotation: Rotation3::identity(),
            translation: Vector3::new(0.0, 0.0, z),
        }
    }

    #[test]
    fn the_tag_is_drawn_where_it_projects() {
        let cam = CameraModel::default_receiver();
        let r = Renderer::new(cam.clone(), 0.2);
        let tag = TagBitmap::tag36h11(3).unwrap();
        let s = RenderSettings {
            noise_sigma: 0.0,
            ..Default::default()
        };
        let f = r.render(&tag, &[square_on(3.0)], &s, 1);
        // the black border's top-left corner cell: 0.1 m left and up of the centre at 3 m
        let px = cam.fx * 0.1 / 3.0;
        let inside = |d: f64| (cam.cx - px + d, cam.cy - px + d);
        let (u, v) = inside(2.0);
        assert!(f.get(u as u32, v as u32) < 60, "black border");
        let (u, v) = inside(-4.0);
        assert!(f.get(u as u32, v as u32) > 180, "white ring");
        assert_eq!(f.get(5, 5), r.background.get(5, 5), "background left alone");
        assert_eq!(r.render(&tag, &[], &s, 1), r.background, "nothing in view");
    }

    #[test]
    fn blur_noise_and_occlusion_change_the_frame() {
        let cam = CameraModel::default_receiver();
        let r = Renderer::new(cam, 0.2);
        let tag = TagBitmap::tag36h11(3).unwrap();
        let still = RenderSettings {
            noise_sigma: 0.0,
            ..Default::default()
        };
        let a = r.render(&tag, &[square_on(3.0)], &still, 1);
        let moving = [
            square_on(3.0),
            TagPose {
                translation: Vector3::new(0.05, 0.0, 3.0),
                ..square_on(3.0)
            },
        ];
        assert_ne!(r.render(&tag, &moving, &still, 1), a);
        let noisy = r.render(&tag, &[square_on(3.0)], &RenderSettings::default(), 1);
        assert_eq!(
            noisy,
            r.render(&tag, &[square_on(3.0)], &RenderSettings::default(), 1),
            "seeded"
        );
        let occluded = RenderSettings {
            occlusion: Some([0.4, 0.4, 0.6, 0.6]),
            ..still.clone()
        };
        let o = r.render(&tag, &[square_on(3.0)], &occluded, 1);
        assert_eq!(o.get(320, 240), 90);
        let dark = RenderSettings { gain: 0.5, ..still };
        assert!(
            r.render(&tag, &[square_on(3.0)], &dark, 1)
                .pixels
                .iter()
                .map(|&p| u64::from(p))
                .sum::<u64>()
                < a.pixels.iter().map(|&p| u64::from(p)).sum::<u64>()
        );
    }

    #[test]
    fn several_transmitters_each_with_its_tag_the_nearer_in_front() {
        let cam = CameraModel::default_receiver();
        let r = Renderer::new(cam.clone(), 0.2);
        let (a, b) = (
            TagBitmap::tag36h11(3).unwrap(),
            TagBitmap::tag36h11(4).unwrap(),
        );
        let s = RenderSettings {
            noise_sigma: 0.0,
            ..Default::default()
        };
        let at = |x: f64, z: f64| TagPose {
            translation: Vector3::new(x, 0.0, z),
            ..square_on(z)
        };
        let (left, right) = ([at(-0.8, 4.0)], [at(0.8, 4.0)]);
        let both = r.render_scene(
            &[
                Subject {
                    tag: &a,
                    poses: &left,
                },
                Subject {
                    tag: &b,
                    poses: &right,
                },
            ],
            &s,
            1,
        );
        // side by side, each half of the frame is that transmitter's own frame
        let (only_left, only_right) = (r.render(&a, &left, &s, 1), r.render(&b, &right, &s, 1));
        assert_ne!(only_left, only_right);
        for v in 0..cam.height {
            for u in 0..cam.width {
                let want = if u < cam.width / 2 {
                    only_left.get(u, v)
                } else {
                    only_right.get(u, v)
                };
                assert_eq!(both.get(u, v), want, "pixel {u},{v}");
            }
        }
        // one behind the other: in whichever order given, the nearer tag is what is seen
        let (near, far) = ([at(0.0, 3.0)], [at(0.0, 5.0)]);
        let scene = |first: Subject, second: Subject| r.render_scene(&[first, second], &s, 1);
        let near_a = Subject {
            tag: &a,
            poses: &near,
        };
        let far_b = Subject {
            tag: &b,
            poses: &far,
        };
        let f = scene(far_b, near_a);
        assert_eq!(f, scene(near_a, far_b));
        let alone = r.render(&a, &near, &s, 1);
        let half = (cam.fx * 0.1 / 3.0) as u32; // the near tag's half width (px)
        let (cu, cv) = (cam.cx as u32, cam.cy as u32);
        for v in cv - half..cv + half {
            for u in cu - half..cu + half {
                assert_eq!(f.get(u, v), alone.get(u, v), "pixel {u},{v}");
            }
        }
    }

    #[test]
    fn sensor_noise_has_its_sigma_and_no_bias_and_differs_by_seed() {
        let r = Renderer::new(CameraModel::default_receiver(), 0.2);
        let tag = TagBitmap::tag36h11(3).unwrap();
        let s = RenderSettings {
            noise_sigma: 3.0,
            ..Default::default()
        };
        let clean = r.render(
            &tag,
            &[],
            &RenderSettings {
                noise_sigma: 0.0,
                ..s.clone()
            },
            1,
        );
        let stats = |seed: u64| {
            let f = r.render(&tag, &[], &s, seed);
            let d: Vec<f64> = f
                .pixels
                .iter()
                .zip(&clean.pixels)
                .map(|(a, b)| f64::from(*a) - f64::from(*b))
                .collect();
            let mean = d.iter().sum::<f64>() / d.len() as f64;
            let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64;
            (f, mean, var.sqrt())
        };
        let (a, mean, sd) = stats(1);
        assert!(mean.abs() < 0.02, "mean {mean}");
        // sigma 3 plus the rounding's uniform dither (1/12 of a level squared)
        assert!((sd - (9.0f64 + 1.0 / 12.0).sqrt()).abs() < 0.05, "sd {sd}");
        let (b, ..) = stats(2);
        let same = a
            .pixels
            .iter()
            .zip(&b.pixels)
            .filter(|(x, y)| x == y)
            .count();
        assert!(same < a.pixels.len() / 4, "two seeds share {same} pixels");
    }
}
