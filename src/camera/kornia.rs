//! The pure-Rust AprilTag detector, `kornia-apriltag`, behind the `kornia` feature (issue 28:
//! compare it with the C library on the same frames, `camera measure --detector kornia`).
//!
//! Only its corners are taken. The pose is solved as for the C library's detections
//! ([`super::estimate`]: a refinement of the corners' reprojection error from a start and from
//! its mirror), from a homography start of our own, so that what is compared is the detectors:
//! how often each finds the tag and where it puts the corners, and how fast.

use kornia_apriltag::family::TagFamilyKind;
use kornia_apriltag::{AprilTagDecoder, DecodeTagsConfig};
use kornia_image::{Image, ImageSize};
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector3};

use super::intrinsics::CameraModel;
use super::tag::TagPose;

/// A tag's corners as found: its id, the detector's decision margin, and the corners in the C
/// library's order (bottom-left, bottom-right, top-right, top-left of the tag, y down).
pub type Corners = (u32, f32, [[f64; 2]; 4]);

/// kornia-apriltag's tag36h11 decoder for frames of one size.
pub struct KorniaFinder {
    decoder: AprilTagDecoder,
    size: ImageSize,
}

impl KorniaFinder {
    /// A finder for `width` x `height` frames whose quad search runs on the frame shrunk by
    /// `decimation` (a whole number: kornia-apriltag's downscale factor).
    pub fn new(width: u32, height: u32, decimation: usize) -> Result<Self, String> {
        let mut config = DecodeTagsConfig::new(vec![TagFamilyKind::Tag36H11])
            .map_err(|e| format!("kornia-apriltag: {e}"))?;
        config.downscale_factor = decimation.max(1);
        let size = ImageSize {
            width: width as usize,
            height: height as usize,
        };
        let decoder =
            AprilTagDecoder::new(config, size).map_err(|e| format!("kornia-apriltag: {e}"))?;
        Ok(Self { decoder, size })
    }

    /// The tags in a frame of row-major grey pixels (the undistorted frame).
    pub fn find(&mut self, pixels: Vec<u8>) -> Vec<Corners> {
        let Ok(image) = Image::<u8, 1>::new(self.size, pixels) else {
            return Vec::new();
        };
        self.decoder.clear();
        let found = self.decoder.decode(&image).unwrap_or_default();
        found
            .iter()
            .map(|d| {
                // kornia's order is top-right, bottom-right, bottom-left, top-left
                let c = d.quad.corners.map(|p| [f64::from(p.x), f64::from(p.y)]);
                (u32::from(d.id), d.decision_margin, [c[2], c[1], c[0], c[3]])
            })
            .collect()
    }
}

/// A start for the pose refinement from the corners alone: the homography of the tag's plane
/// to the (pinhole) image, by direct linear transform, decomposed into a rotation and a
/// translation. `object` are the tag's corners in its own frame (z = 0).
pub fn homography_start(
    object: &[Vector3<f64>; 4],
    corners: &[[f64; 2]; 4],
    pin: &CameraModel,
) -> Option<TagPose> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let (x, y) = (object[k].x, object[k].y);
        let u = (corners[k][0] - pin.cx) / pin.fx;
        let v = (corners[k][1] - pin.cy) / pin.fy;
        a.row_mut(2 * k)
            .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
        a.row_mut(2 * k + 1)
            .copy_from_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
        b[2 * k] = u;
        b[2 * k + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    let h = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
    let (c0, c1) = (h.column(0).into_owned(), h.column(1).into_owned());
    let mut scale = 2.0 / (c0.norm() + c1.norm());
    if h[(2, 2)] * scale < 0.0 {
        scale = -scale; // the tag is in front of the camera
    }
    let (r0, r1) = (c0 * scale, c1 * scale);
    let r = Matrix3::from_columns(&[r0, r1, r0.cross(&r1)]);
    let svd = r.svd(true, true);
    let rotation = svd.u? * svd.v_t?;
    if rotation.determinant() <= 0.0 {
        return None;
    }
    Some(TagPose {
        rotation: Rotation3::from_matrix_unchecked(rotation),
        translation: h.column(2).into_owned() * scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The start recovers a pose from its own exact corners.
    #[test]
    fn the_homography_start_recovers_the_pose() {
        let pin = CameraModel::pinhole(640, 480, 60.0);
        let truth = TagPose {
            rotation: Rotation3::from_euler_angles(0.2, -0.5, 0.3),
            translation: Vector3::new(0.3, -0.2, 4.0),
        };
        let h = 0.1;
        let object = [
            Vector3::new(-h, h, 0.0),
            Vector3::new(h, h, 0.0),
            Vector3::new(h, -h, 0.0),
            Vector3::new(-h, -h, 0.0),
        ];
        let corners = object.map(|p| {
            pin.project(&(truth.rotation * p + truth.translation))
                .unwrap()
        });
        let start = homography_start(&object, &corners, &pin).unwrap();
        assert!((start.translation - truth.translation).norm() < 1e-9);
        assert!((start.rotation.matrix() - truth.rotation.matrix()).norm() < 1e-9);
    }
}
