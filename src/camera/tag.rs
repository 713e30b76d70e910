//! The fiducial a transmitter carries: an AprilTag 36h11, and where it sits on the airframe.
//!
//! Tag frame (the AprilTag library's): origin at the tag's centre, x right and y down as the
//! tag is printed, z into the tag. The tag's size is the edge of its black border (8 of its 10
//! cells: a white ring of one cell surrounds it), as the library's pose estimate takes it.
//!
//! The mount: the tag is on the transmitter's **rear** face, upright, so a receiver that watches
//! it from behind (the transmitter holds its heading while it flies a kineme) sees it square on.
//! Its z axis is the body's forward axis.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::decoder::PoseSample;

/// The cells of one tag: `total_width`² cells, `true` white, row 0 at the top.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TagBitmap {
    /// Cells along an edge, the white ring included (10 for 36h11).
    pub total_width: usize,
    /// Cells along the black border's edge (8 for 36h11): the tag size spans these.
    pub width_at_border: usize,
    /// Row-major cells, `true` white.
    pub white: Vec<bool>,
}

/// How many ids tag36h11 has.
pub const TAG36H11_IDS: u32 = 587;

impl TagBitmap {
    /// The tag36h11 pattern of `id`, drawn by the AprilTag library itself.
    pub fn tag36h11(id: u32) -> Result<Self, String> {
        if id >= TAG36H11_IDS {
            return Err(format!(
                "tag36h11 has ids 0 to {}, got {id}",
                TAG36H11_IDS - 1
            ));
        }
        // SAFETY: the family is created and destroyed here; `apriltag_to_image` returns a
        // freshly allocated image of total_width² bytes with its stride, read before it is freed.
        unsafe {
            let family = apriltag_sys::tag36h11_create();
            let width_at_border = (*family).width_at_border as usize;
            let image = apriltag_sys::apriltag_to_image(family, id as std::os::raw::c_int);
            let (w, h, stride) = (
                (*image).width as usize,
                (*image).height as usize,
                (*image).stride as usize,
            );
            let buf = std::slice::from_raw_parts((*image).buf, stride * h);
            let white = (0..h)
                .flat_map(|r| (0..w).map(move |c| (r, c)))
                .map(|(r, c)| buf[r * stride + c] > 127)
                .collect();
            apriltag_sys::image_u8_destroy(image);
            apriltag_sys::tag36h11_destroy(family);
            Ok(Self {
                total_width: w,
                width_at_border,
                white,
            })
        }
    }

    /// Whether the point (x, y) of the tag plane, in units of the tag size from the centre, is
    /// white; `None` outside the tag's white ring.
    pub fn is_white(&self, x: f64, y: f64) -> Option<bool> {
        let cells = self.width_at_border as f64;
        let half = self.total_width as f64 / 2.0;
        let (c, r) = (x * cells + half, y * cells + half);
        if c < 0.0 || r < 0.0 || c >= self.total_width as f64 || r >= self.total_width as f64 {
            return None;
        }
        Some(self.white[r as usize * self.total_width + c as usize])
    }
}

/// Where the tag sits on the transmitter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagMount {
    /// The tag's size: its black border's edge (m).
    pub size_m: f64,
    /// How far the body's centre is ahead of the tag's plane, along body x (m).
    pub behind_centre_m: f64,
}

impl Default for TagMount {
    /// A 0.2 m tag (issue 28's target) on the rear face, 0.05 m behind the centre.
    fn default() -> Self {
        Self {
            size_m: 0.2,
            behind_centre_m: 0.05,
        }
    }
}

/// Body FLU → tag frame: forward is the tag's z (into it), left its -x, up its -y.
fn tag_from_flu() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0, //
        1.0, 0.0, 0.0,
    ))
}

/// A tag's pose in the camera frame: rotation tag → camera and the tag centre (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagPose {
    /// Tag frame → camera frame.
    pub rotation: Rotation3<f64>,
    /// The tag's centre in the camera frame (m).
    pub translation: Vector3<f64>,
}

impl TagMount {
    /// The tag's pose for a transmitter body pose (the decoder's sample: body FLU → camera).
    pub fn tag_pose(&self, body: &PoseSample) -> TagPose {
        let q = body.quat_wxyz;
        let flu_to_cam =
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
                .to_rotation_matrix();
        let rotation = flu_to_cam * tag_from_flu().inverse();
        let centre = Vector3::from(body.position_m);
        TagPose {
            rotation,
            translation: centre - rotation * Vector3::new(0.0, 0.0, self.behind_centre_m),
        }
    }

    /// The transmitter's body pose (the decoder's sample at `t_s`) for a tag pose.
    pub fn body_pose(&self, t_s: f64, tag: &TagPose) -> PoseSample {
        let flu_to_cam = tag.rotation * tag_from_flu();
        let centre = tag.translation + tag.rotation * Vector3::new(0.0, 0.0, self.behind_centre_m);
        let q = UnitQuaternion::from_rotation_matrix(&flu_to_cam);
        PoseSample::new(t_s, [centre.x, centre.y, centre.z], [q.w, q.i, q.j, q.k])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_library_draws_a_bordered_tag() {
        let t = TagBitmap::tag36h11(0).unwrap();
        assert_eq!((t.total_width, t.width_at_border), (10, 8));
        // white ring outside, black border inside it
        assert!((0..10).all(|i| t.white[i] && t.white[90 + i]));
        assert!((1..9).all(|i| !t.white[10 + i] && !t.white[i * 10 + 1]));
        assert_ne!(t, TagBitmap::tag36h11(1).unwrap(), "ids differ");
        assert!(TagBitmap::tag36h11(587).unwrap_err().contains("0 to 586"));
        assert_eq!(t.is_white(0.55, 0.0), Some(true), "the ring");
        assert_eq!(t.is_white(0.45, 0.0), Some(false), "the border");
        assert_eq!(t.is_white(0.65, 0.0), None);
    }

    #[test]
    fn mount_round_trips_and_faces_a_receiver_behind() {
        let m = TagMount::default();
        // a transmitter 4 m ahead of the camera, nose pointing away: body forward = camera z
        let body = PoseSample::new(1.5, [0.3, -0.2, 4.0], {
            let r = Rotation3::from_matrix_unchecked(Matrix3::new(
                0.0, -1.0, 0.0, //
                0.0, 0.0, -1.0, //
                1.0, 0.0, 0.0,
            ));
            let q = UnitQuaternion::from_rotation_matrix(&r);
            [q.w, q.i, q.j, q.k]
        });
        let tag = m.tag_pose(&body);
        assert!(
            (tag.rotation.matrix() - Matrix3::identity()).norm() < 1e-9,
            "seen square on"
        );
        assert!((tag.translation - Vector3::new(0.3, -0.2, 3.95)).norm() < 1e-9);
        let back = m.body_pose(1.5, &tag);
        assert!(back
            .position_m
            .iter()
            .zip(body.position_m)
            .all(|(a, b)| (a - b).abs() < 1e-9));
        let dot: f64 = back
            .quat_wxyz
            .iter()
            .zip(body.quat_wxyz)
            .map(|(a, b)| a * b)
            .sum();
        assert!(dot.abs() > 1.0 - 1e-9);
    }
}
