//! Frames → tag poses: the AprilTag 3 detector (the reference C library, bundled by the
//! `apriltag` crate) and its pose solver, on frames undistorted first.
//!
//! Why undistort the frame, not the corners: the library's pose solver starts from the
//! detection's homography, which assumes a pinhole image. A remap through a table made once
//! (bilinear, about 1 ms a 640x480 frame) gives it one, and costs nothing for a pinhole camera,
//! where it is skipped.
//!
//! Of the solver's two solutions (a small planar tag has a mirror-ambiguous pose) the one with
//! the lower object-space error is kept.

use apriltag::{DetectorBuilder, Family, Image, TagParams};
use nalgebra::{Matrix3, Rotation3, Vector3};

use super::image::GrayImage;
use super::intrinsics::CameraModel;
use super::tag::TagPose;

/// One tag found in a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TagDetection {
    /// Its id (tag36h11): which neighbour it is.
    pub id: u32,
    /// Its pose in the camera frame.
    pub pose: TagPose,
    /// The detector's decision margin (higher is surer).
    pub margin: f32,
    /// The pose solver's object-space error of the kept solution.
    pub pose_error: f64,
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
        // full resolution: a 0.2 m tag at 6 m is 18 px wide at 640x480, too small to decimate
        detector.set_decimation(1.0);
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
        })
    }

    /// The camera it reads.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Every tag36h11 tag in the frame, with its pose.
    pub fn detect(&mut self, frame: &GrayImage) -> Result<Vec<TagDetection>, FrameError> {
        if (frame.width, frame.height) != (self.camera.width, self.camera.height) {
            return Err(FrameError::Size {
                got_w: frame.width,
                got_h: frame.height,
                want_w: self.camera.width,
                want_h: self.camera.height,
            });
        }
        self.fill_buffer(frame);
        let pin = self.camera.undistorted();
        let params = TagParams {
            tagsize: self.tag_size_m,
            fx: pin.fx,
            fy: pin.fy,
            cx: pin.cx,
            cy: pin.cy,
        };
        let mut out = Vec::new();
        for det in self.detector.detect(&self.buffer) {
            let solutions = det.estimate_tag_pose_orthogonal_iteration(&params, 40);
            let Some(best) = solutions
                .into_iter()
                .filter(|s| s.error.is_finite())
                .min_by(|a, b| a.error.total_cmp(&b.error))
            else {
                continue;
            };
            let r = Matrix3::from_row_slice(best.pose.rotation().data());
            let t = best.pose.translation().data();
            out.push(TagDetection {
                id: det.id() as u32,
                pose: TagPose {
                    rotation: Rotation3::from_matrix(&r),
                    translation: Vector3::new(t[0], t[1], t[2]),
                },
                margin: det.decision_margin(),
                pose_error: best.error,
                corners: det.corners(),
            });
        }
        Ok(out)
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
        let r = Renderer::new(camera.clone(), TagBitmap::tag36h11(42).unwrap(), 0.2);
        let frame = r.render(&[truth], &RenderSettings::default(), 7);
        let mut est = TagEstimator::new(camera, 0.2, 1).unwrap();
        let found = est.detect(&frame).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found[0].id, 42);
        let d = &found[0].pose;
        let dist = truth.translation.norm();
        assert!((d.translation - truth.translation).norm() < 0.01 * dist, "{} vs {}", d.translation, truth.translation);
        let angle = (d.rotation.inverse() * truth.rotation).angle().to_degrees();
        assert!(angle < 5.0, "rotation off by {angle} deg");
    }

    #[test]
    fn finds_the_rendered_tag_where_it_is() {
        check(CameraModel::default_receiver(), pose(0.0, [0.2, -0.1, 3.0]));
        check(CameraModel::default_receiver(), pose(35.0, [-0.5, 0.3, 4.5]));
    }

    #[test]
    fn undistorts_before_solving_the_pose() {
        let mut cam = CameraModel::default_receiver();
        cam.distortion = Distortion { k1: -0.25, k2: 0.08, p1: 0.001, p2: -0.001, k3: 0.0 };
        // off-centre, where barrel distortion moves the tag most
        check(cam, pose(-20.0, [1.2, 0.6, 3.0]));
    }

    #[test]
    fn refuses_a_frame_of_another_size() {
        let mut est = TagEstimator::new(CameraModel::default_receiver(), 0.2, 1).unwrap();
        let e = est.detect(&GrayImage::filled(320, 240, 0)).unwrap_err();
        assert!(e.to_string().contains("320x240"), "{e}");
        assert!(est.detect(&GrayImage::filled(640, 480, 128)).unwrap().is_empty());
    }
}
