//! Frames → tag poses: the AprilTag 3 detector (the reference C library, bundled by the
//! `apriltag` crate) and its pose solver, on frames undistorted first.
//!
//! Why undistort the frame, not the corners: the library's pose solver starts from the
//! detection's homography, which assumes a pinhole image. A remap through a table made once
//! (bilinear, about 1 ms a 640x480 frame) gives it one, and costs nothing for a pinhole camera,
//! where it is skipped.
//!
//! The pose: the library's homography decomposition starts it, and a Levenberg-Marquardt
//! refinement of the four corners' reprojection error (pixels) finishes it, from that start and
//! from its mirror about the line of sight (a small planar tag's pose is ambiguous between the
//! two); the lower error wins. (The library's own orthogonal-iteration solver does the same but
//! prints "Error, more than one new minimum found." on stderr whenever the mirror search is
//! unsure, which a receiver's log should not fill with.)

use apriltag::{Detection, DetectorBuilder, Family, Image};
use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};

use super::image::GrayImage;
use super::intrinsics::CameraModel;
use super::tag::TagPose;

/// The quad search's image decimation by default. A 0.2 m tag 6 m from a 640x480, 60 deg
/// camera is 18 px wide: at 1.5 it is still found in every frame, at 2 in 77 % of them, and 1.5
/// reads 84 frames/s on one core against 19 at full resolution (`swarmsign camera measure`,
/// tools/bench/camera_speed.sh). The corners are refined at full resolution either way.
pub const DEFAULT_DECIMATION: f32 = 1.5;

/// Which detector finds the tags' corners; the pose is solved from them the same way for both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Detector {
    /// The AprilTag 3 C library (bundled by the `apriltag` crate): the one receivers use.
    #[default]
    Apriltag,
    /// The pure-Rust `kornia-apriltag`, for comparison (a build with `--features kornia`).
    Kornia,
}

/// One tag found in a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TagDetection {
    /// Its id (tag36h11): which neighbour it is.
    pub id: u32,
    /// Its pose in the camera frame.
    pub pose: TagPose,
    /// The detector's decision margin (higher is surer).
    pub margin: f32,
    /// The corners' RMS reprojection error of the kept pose (pixels).
    pub reprojection_px: f64,
    /// The other minimum (the pose mirrored about the line of sight, refined) and its error:
    /// where the two errors are close, only the pose's history can tell them apart.
    pub mirror: Option<(TagPose, f64)>,
    /// The four corners as detected (pixels of the undistorted frame).
    pub corners: [[f64; 2]; 4],
}

/// Why a frame cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// The frame's size is not the calibration's.
    #[error("frame is {got_w}x{got_h}, the camera calibration is {want_w}x{want_h}")]
    Size {
        /// Frame width.
        got_w: u32,
        /// Frame height.
        got_h: u32,
        /// Calibrated width.
        want_w: u32,
        /// Calibrated height.
        want_h: u32,
    },
}

/// Finds tags and their poses in frames from one calibrated camera.
pub struct TagEstimator {
    detector: apriltag::Detector,
    camera: CameraModel,
    tag_size_m: f64,
    /// For each pixel of the undistorted frame, where to sample the raw one; `None` for a
    /// pinhole camera.
    remap: Option<Vec<(f32, f32)>>,
    buffer: Image,
    decimation: f32,
    /// kornia-apriltag instead of the C library, once [`TagEstimator::use_detector`] chose it.
    #[cfg(feature = "kornia")]
    kornia: Option<super::kornia::KorniaFinder>,
}

impl std::fmt::Debug for TagEstimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TagEstimator")
            .field("camera", &self.camera)
            .field("tag_size_m", &self.tag_size_m)
            .finish_non_exhaustive()
    }
}

impl TagEstimator {
    /// An estimator for tag36h11 tags of `tag_size_m` (the black border's edge) seen by `camera`.
    /// `threads` is the detector's worker count (1 keeps to one core).
    pub fn new(camera: CameraModel, tag_size_m: f64, threads: u8) -> Result<Self, String> {
        camera.validate()?;
        if !(tag_size_m > 0.0 && tag_size_m.is_finite()) {
            return Err(format!("tag size must be positive, got {tag_size_m} m"));
        }
        let mut detector = DetectorBuilder::new()
            .add_family_bits(Family::tag_36h11(), 1)
            .build()
            .map_err(|e| format!("cannot build the AprilTag detector: {e}"))?;
        detector.set_thread_number(threads.max(1));
        detector.set_refine_edges(true);
        let remap = (!camera.distortion.is_zero()).then(|| {
            let pin = camera.undistorted();
            (0..camera.height)
                .flat_map(|v| (0..camera.width).map(move |u| (u, v)))
                .map(|(u, v)| {
                    let x = (f64::from(u) - pin.cx) / pin.fx;
                    let y = (f64::from(v) - pin.cy) / pin.fy;
                    let p = camera.project(&Vector3::new(x, y, 1.0)).expect("in front");
                    (p[0] as f32, p[1] as f32)
                })
                .collect()
        });
        let buffer = Image::zeros_with_alignment(camera.width as usize, camera.height as usize, 96)
            .map_err(|e| format!("cannot allocate the detector's frame: {e}"))?;
        Ok(Self {
            detector,
            camera,
            tag_size_m,
            remap,
            buffer,
            decimation: DEFAULT_DECIMATION,
            #[cfg(feature = "kornia")]
            kornia: None,
        })
    }

    /// Finds corners with `detector` from now on, at the decimation set. An error where this
    /// build lacks it, or where the decimation is not a whole factor (kornia-apriltag's only).
    pub fn use_detector(&mut self, detector: Detector) -> Result<(), String> {
        match detector {
            Detector::Apriltag => {
                #[cfg(feature = "kornia")]
                {
                    self.kornia = None;
                }
                Ok(())
            }
            #[cfg(feature = "kornia")]
            Detector::Kornia => {
                if self.decimation.fract() != 0.0 {
                    return Err(format!(
                        "kornia-apriltag shrinks frames by whole factors only: decimation {} \
                         (--tag-decimate) must be 1, 2, ...",
                        self.decimation
                    ));
                }
                let factor = self.decimation as usize;
                let finder = super::kornia::KorniaFinder::new(
                    self.camera.width,
                    self.camera.height,
                    factor,
                )?;
                self.kornia = Some(finder);
                Ok(())
            }
            #[cfg(not(feature = "kornia"))]
            Detector::Kornia => Err(
                "this swarmsign was built without kornia-apriltag: build it with --features kornia"
                    .into(),
            ),
        }
    }

    /// Decimates the image for the quad search by `factor` (1: full resolution, the farthest
    /// range; larger: faster, nearer), for whichever detector is in use.
    pub fn set_decimation(&mut self, factor: f32) -> Result<(), String> {
        // the library decimates by 1.5 or by whole factors (it truncates any other)
        if !(factor == 1.5 || (factor.fract() == 0.0 && (1.0..=8.0).contains(&factor))) {
            return Err(format!(
                "decimation must be 1.5 or a whole number from 1 to 8, got {factor}"
            ));
        }
        #[cfg(feature = "kornia")]
        if self.kornia.is_some() {
            // kornia's decoder is built for its factor: build it again for this one
            let previous = std::mem::replace(&mut self.decimation, factor);
            if let Err(e) = self.use_detector(Detector::Kornia) {
                self.decimation = previous;
                return Err(e);
            }
        }
        self.decimation = factor;
        self.detector.set_decimation(factor);
        Ok(())
    }

    /// The camera it reads.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Every tag36h11 tag in the frame, with its pose.
    pub fn detect(&mut self, frame: &GrayImage) -> Result<Vec<TagDetection>, FrameError> {
        self.check_size(frame)?;
        self.fill_buffer(frame);
        #[cfg(feature = "kornia")]
        if let Some(finder) = self.kornia.as_mut() {
            let (w, stride) = (frame.width as usize, self.buffer.stride());
            let pixels = self
                .buffer
                .as_slice()
                .chunks(stride)
                .take(frame.height as usize)
                .flat_map(|row| &row[..w])
                .copied()
                .collect();
            let pin = self.camera.undistorted();
            let object = tag_corners(self.tag_size_m);
            return Ok(finder
                .find(pixels)
                .into_iter()
                .filter_map(|(id, margin, corners)| {
                    let start = super::kornia::homography_start(&object, &corners, &pin)?;
                    finish(id, margin, corners, start, &object, &pin)
                })
                .collect());
        }
        self.detector.set_decimation(self.decimation);
        Ok(solve(
            &mut self.detector,
            &self.buffer,
            &self.camera,
            self.tag_size_m,
            (0, 0),
        ))
    }

    /// The tags inside the pixel box `[u0, v0, u1, v1]` only, searched at full resolution: a
    /// tracker's window around where the tag was a frame ago, a fraction of the frame's cost.
    /// (kornia-apriltag's decoder is made for one frame size: it searches the whole frame.)
    pub fn detect_in(
        &mut self,
        frame: &GrayImage,
        roi: [u32; 4],
    ) -> Result<Vec<TagDetection>, FrameError> {
        #[cfg(feature = "kornia")]
        if self.kornia.is_some() {
            return self.detect(frame);
        }
        self.check_size(frame)?;
        let [u0, v0] = [roi[0].min(frame.width - 1), roi[1].min(frame.height - 1)];
        let [u1, v1] = [
            roi[2].clamp(u0 + 1, frame.width),
            roi[3].clamp(v0 + 1, frame.height),
        ];
        self.fill_buffer(frame);
        let (w, h) = ((u1 - u0) as usize, (v1 - v0) as usize);
        let Ok(mut crop) = Image::zeros_with_alignment(w, h, 96) else {
            return self.detect(frame);
        };
        let (src_stride, dst_stride) = (self.buffer.stride(), crop.stride());
        let src = self.buffer.as_slice();
        let dst = crop.as_slice_mut();
        for r in 0..h {
            let from = (v0 as usize + r) * src_stride + u0 as usize;
            dst[r * dst_stride..r * dst_stride + w].copy_from_slice(&src[from..from + w]);
        }
        self.detector.set_decimation(1.0);
        Ok(solve(
            &mut self.detector,
            &crop,
            &self.camera,
            self.tag_size_m,
            (u0, v0),
        ))
    }

    fn check_size(&self, frame: &GrayImage) -> Result<(), FrameError> {
        if (frame.width, frame.height) != (self.camera.width, self.camera.height) {
            return Err(FrameError::Size {
                got_w: frame.width,
                got_h: frame.height,
                want_w: self.camera.width,
                want_h: self.camera.height,
            });
        }
        Ok(())
    }

    /// Copies (or undistorts) the frame into the detector's aligned buffer.
    fn fill_buffer(&mut self, frame: &GrayImage) {
        let (w, h) = (frame.width as usize, frame.height as usize);
        let stride = self.buffer.stride();
        let dst = self.buffer.as_slice_mut();
        match &self.remap {
            None => {
                for (row, src) in frame.pixels.chunks_exact(w).enumerate() {
                    dst[row * stride..row * stride + w].copy_from_slice(src);
                }
            }
            Some(table) => {
                for v in 0..h {
                    for u in 0..w {
                        let (su, sv) = table[v * w + u];
                        dst[v * stride + u] = frame.sample(su, sv).map_or(128, |p| p.round() as u8);
                    }
                }
            }
        }
    }
}

/// Detects the tags in `image` (the undistorted frame, or a crop of it at pixel `offset`) and
/// solves their poses in the full frame's camera.
fn solve(
    detector: &mut apriltag::Detector,
    image: &Image,
    camera: &CameraModel,
    size: f64,
    offset: (u32, u32),
) -> Vec<TagDetection> {
    let pin = camera.undistorted();
    let (du, dv) = (f64::from(offset.0), f64::from(offset.1));
    let crop_pin = CameraModel {
        cx: pin.cx - du,
        cy: pin.cy - dv,
        ..pin.clone()
    };
    let object = tag_corners(size);
    let mut out = Vec::new();
    for det in detector.detect(image) {
        let corners = det.corners().map(|[u, v]| [u + du, v + dv]);
        let id = det.id() as u32;
        let margin = det.decision_margin();
        let start = homography_pose(det, &crop_pin, size);
        out.extend(finish(id, margin, corners, start, &object, &pin));
    }
    out
}

/// A detection's pose: refined from `start` and from its mirror, the lower error kept; `None`
/// where neither puts the tag in front of the camera.
fn finish(
    id: u32,
    margin: f32,
    corners: [[f64; 2]; 4],
    start: TagPose,
    object: &[Vector3<f64>; 4],
    pin: &CameraModel,
) -> Option<TagDetection> {
    let first = refine(start, object, &corners, pin);
    let second = refine(mirrored(&start), object, &corners, pin);
    let ((pose, err), other) = if second.1 < first.1 {
        (second, first)
    } else {
        (first, second)
    };
    if !err.is_finite() || pose.translation.z <= 0.0 {
        return None;
    }
    let distinct = (other.0.rotation.inverse() * pose.rotation).angle() > 1e-3;
    Some(TagDetection {
        id,
        pose,
        margin,
        reprojection_px: err,
        corners,
        mirror: (distinct && other.1.is_finite() && other.0.translation.z > 0.0).then_some(other),
    })
}

/// The tag's corners in its own frame, in the detector's corner order (bottom-left,
/// bottom-right, top-right, top-left; y down).
fn tag_corners(size: f64) -> [Vector3<f64>; 4] {
    let h = size / 2.0;
    [
        Vector3::new(-h, h, 0.0),
        Vector3::new(h, h, 0.0),
        Vector3::new(h, -h, 0.0),
        Vector3::new(-h, -h, 0.0),
    ]
}

/// The library's pose from the detection's homography (a start for [`refine`]).
fn homography_pose(det: Detection, pin: &CameraModel, size: f64) -> TagPose {
    let raw = det.into_raw();
    let mut info = apriltag_sys::apriltag_detection_info_t {
        det: raw.as_ptr(),
        tagsize: size,
        fx: pin.fx,
        fy: pin.fy,
        cx: pin.cx,
        cy: pin.cy,
    };
    let mut sol = apriltag_sys::apriltag_pose_t {
        R: std::ptr::null_mut(),
        t: std::ptr::null_mut(),
    };
    // SAFETY: `raw` is a live detection (handed back to its owner below, which frees it); the
    // solution's two matrices are allocated by the call, read, and freed here.
    unsafe {
        apriltag_sys::estimate_pose_for_tag_homography(&mut info, &mut sol);
        let r = std::slice::from_raw_parts((*sol.R).data.as_ptr(), 9);
        let t = std::slice::from_raw_parts((*sol.t).data.as_ptr(), 3);
        let pose = TagPose {
            rotation: Rotation3::from_matrix(&Matrix3::from_row_slice(r)),
            translation: Vector3::new(t[0], t[1], t[2]),
        };
        apriltag_sys::matd_destroy(sol.R);
        apriltag_sys::matd_destroy(sol.t);
        drop(Detection::from_raw(raw.as_ptr()));
        pose
    }
}

/// The pose turned so that its normal is mirrored about the line of sight: the other minimum
/// of a small planar target's reprojection error.
fn mirrored(pose: &TagPose) -> TagPose {
    let n = pose.rotation * Vector3::z();
    let los = pose.translation.normalize();
    let m = los * (2.0 * n.dot(&los)) - n;
    let turn = Rotation3::rotation_between(&n, &m).unwrap_or_else(Rotation3::identity);
    TagPose {
        rotation: turn * pose.rotation,
        translation: pose.translation,
    }
}

/// Reprojection residuals (pixels) of the corners at a pose.
fn residuals(
    pose: &TagPose,
    object: &[Vector3<f64>; 4],
    corners: &[[f64; 2]; 4],
    pin: &CameraModel,
) -> Option<[f64; 8]> {
    let mut r = [0.0; 8];
    for k in 0..4 {
        let [u, v] = pin.project(&(pose.rotation * object[k] + pose.translation))?;
        r[2 * k] = u - corners[k][0];
        r[2 * k + 1] = v - corners[k][1];
    }
    Some(r)
}

fn perturbed(pose: &TagPose, d: &Vector6<f64>) -> TagPose {
    TagPose {
        rotation: Rotation3::new(Vector3::new(d[0], d[1], d[2])) * pose.rotation,
        translation: pose.translation + Vector3::new(d[3], d[4], d[5]),
    }
}

/// Levenberg-Marquardt on the corners' reprojection error from `start`: the pose and its RMS
/// error (pixels; infinite where the pose puts a corner behind the camera).
fn refine(
    start: TagPose,
    object: &[Vector3<f64>; 4],
    corners: &[[f64; 2]; 4],
    pin: &CameraModel,
) -> (TagPose, f64) {
    let cost = |p: &TagPose| {
        residuals(p, object, corners, pin).map_or(f64::INFINITY, |r| r.iter().map(|x| x * x).sum())
    };
    let (mut pose, mut c) = (start, cost(&start));
    let mut lambda = 1e-3;
    for _ in 0..30 {
        let Some(r0) = residuals(&pose, object, corners, pin) else {
            break;
        };
        // numeric Jacobian: 6 parameters, 8 residuals
        let mut jtj = Matrix6::zeros();
        let mut jtr = Vector6::zeros();
        let mut cols = [[0.0; 8]; 6];
        for (i, col) in cols.iter_mut().enumerate() {
            let mut d = Vector6::zeros();
            d[i] = if i < 3 {
                1e-6
            } else {
                1e-6 * pose.translation.norm().max(1e-3)
            };
            let Some(r1) = residuals(&perturbed(&pose, &d), object, corners, pin) else {
                return (pose, c.sqrt() / 2.0);
            };
            for k in 0..8 {
                col[k] = (r1[k] - r0[k]) / d[i];
            }
        }
        for i in 0..6 {
            for j in 0..6 {
                jtj[(i, j)] = (0..8).map(|k| cols[i][k] * cols[j][k]).sum();
            }
            jtr[i] = (0..8).map(|k| cols[i][k] * r0[k]).sum();
        }
        let mut damped = jtj;
        for i in 0..6 {
            damped[(i, i)] *= 1.0 + lambda;
        }
        let Some(step) = damped.lu().solve(&(-jtr)) else {
            break;
        };
        let next = perturbed(&pose, &step);
        let cn = cost(&next);
        if cn < c {
            let done = c - cn < 1e-12 * c.max(1e-12);
            (pose, c, lambda) = (next, cn, lambda * 0.3);
            if done {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    (pose, (c / 4.0).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::intrinsics::Distortion;
    use crate::camera::render::{RenderSettings, Renderer};
    use crate::camera::tag::TagBitmap;

    fn pose(yaw_deg: f64, t: [f64; 3]) -> TagPose {
        TagPose {
            rotation: Rotation3::from_axis_angle(&Vector3::y_axis(), yaw_deg.to_radians()),
            translation: Vector3::from(t),
        }
    }

    fn check(camera: CameraModel, truth: TagPose) {
        check_with(Detector::Apriltag, camera, truth);
    }

    fn check_with(detector: Detector, camera: CameraModel, truth: TagPose) {
        let r = Renderer::new(camera.clone(), 0.2);
        let tag = TagBitmap::tag36h11(42).unwrap();
        let frame = r.render(&tag, &[truth], &RenderSettings::default(), 7);
        let mut est = TagEstimator::new(camera, 0.2, 1).unwrap();
        if detector == Detector::Kornia {
            est.set_decimation(1.0).unwrap(); // whole factors only
        }
        est.use_detector(detector).unwrap();
        let found = est.detect(&frame).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found[0].id, 42);
        let d = &found[0].pose;
        let dist = truth.translation.norm();
        assert!(
            (d.translation - truth.translation).norm() < 0.01 * dist,
            "{} vs {}",
            d.translation,
            truth.translation
        );
        let angle = (d.rotation.inverse() * truth.rotation).angle().to_degrees();
        // kornia's corners sit a few tenths of a pixel from the C library's: a frontal tag at
        // 3 m, the worst-conditioned rotation, came out 6.0 deg off against 3.0
        let bound = if detector == Detector::Kornia {
            8.0
        } else {
            5.0
        };
        assert!(angle < bound, "rotation off by {angle} deg");
        assert!(
            found[0].reprojection_px < 0.5,
            "{}",
            found[0].reprojection_px
        );
    }

    #[test]
    fn finds_the_rendered_tag_where_it_is() {
        check(CameraModel::default_receiver(), pose(0.0, [0.2, -0.1, 3.0]));
        check(
            CameraModel::default_receiver(),
            pose(35.0, [-0.5, 0.3, 4.5]),
        );
    }

    /// kornia-apriltag's corners give the same poses, through the same solver.
    #[cfg(feature = "kornia")]
    #[test]
    fn kornia_finds_the_rendered_tag_where_it_is() {
        let cam = CameraModel::default_receiver;
        check_with(Detector::Kornia, cam(), pose(0.0, [0.2, -0.1, 3.0]));
        check_with(Detector::Kornia, cam(), pose(35.0, [-0.5, 0.3, 4.5]));
    }

    #[cfg(not(feature = "kornia"))]
    #[test]
    fn without_the_feature_kornia_is_refused_with_how_to_get_it() {
        let mut est = TagEstimator::new(CameraModel::default_receiver(), 0.2, 1).unwrap();
        let e = est.use_detector(Detector::Kornia).unwrap_err();
        assert!(e.contains("--features kornia"), "{e}");
    }

    #[test]
    fn undistorts_before_solving_the_pose() {
        let mut cam = CameraModel::default_receiver();
        cam.distortion = Distortion {
            k1: -0.25,
            k2: 0.08,
            p1: 0.001,
            p2: -0.001,
            k3: 0.0,
        };
        // off-centre, where barrel distortion moves the tag most
        check(cam, pose(-20.0, [1.2, 0.6, 3.0]));
    }

    #[test]
    fn a_search_window_finds_the_tag_inside_it_only() {
        let cam = CameraModel::default_receiver();
        let truth = pose(10.0, [0.4, 0.1, 5.0]);
        let frame = Renderer::new(cam.clone(), 0.2).render(
            &TagBitmap::tag36h11(9).unwrap(),
            &[truth],
            &RenderSettings::default(),
            3,
        );
        let mut est = TagEstimator::new(cam.clone(), 0.2, 1).unwrap();
        let whole = est.detect(&frame).unwrap();
        let [u, v] = cam.project(&truth.translation).unwrap();
        let (u, v) = (u as u32, v as u32);
        let near = est
            .detect_in(&frame, [u - 40, v - 40, u + 40, v + 40])
            .unwrap();
        assert_eq!(near.len(), 1);
        assert!((near[0].pose.translation - truth.translation).norm() < 0.05);
        assert!(
            (near[0].corners[0][0] - whole[0].corners[0][0]).abs() < 0.5,
            "corners in the frame's pixels"
        );
        assert!(est.detect_in(&frame, [0, 0, 100, 100]).unwrap().is_empty());
        assert!(est.set_decimation(1.25).unwrap_err().contains("1.5"));
    }

    #[test]
    fn refuses_a_frame_of_another_size() {
        let mut est = TagEstimator::new(CameraModel::default_receiver(), 0.2, 1).unwrap();
        let e = est.detect(&GrayImage::filled(320, 240, 0)).unwrap_err();
        assert!(e.to_string().contains("320x240"), "{e}");
        assert!(est
            .detect(&GrayImage::filled(640, 480, 128))
            .unwrap()
            .is_empty());
    }
}
