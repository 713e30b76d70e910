//! Frame conversions shared by the observation model and the receiver.
//!
//! The decoder's observer frame is the receiver's camera: x right, y down, z forward. The camera
//! is mounted level and looks along the body x axis, so from body FRD (x forward, y right,
//! z down) the camera axes are x = body y, y = body z, z = body x.
//!
//! Orientations given to the decoder are those the dataset generates: body **FLU** (x forward,
//! y left, z up) → camera. MAVLink attitudes and ODOMETRY are body FRD; [`flu_to_frd`] bridges
//! the two (a half turn about x).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

/// Body FRD → camera.
pub fn camera_from_body() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 1.0, 0.0, //
        0.0, 0.0, 1.0, //
        1.0, 0.0, 0.0,
    ))
}

/// Body FLU → body FRD.
pub fn flu_to_frd() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&nalgebra::Vector3::new(
        1.0, -1.0, -1.0,
    )))
}

/// NED → camera, for a vehicle with attitude `body_to_ned`.
pub fn ned_to_camera(body_to_ned: &UnitQuaternion<f64>) -> Rotation3<f64> {
    camera_from_body() * body_to_ned.to_rotation_matrix().inverse()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn camera_frame_of_a_north_facing_vehicle() {
        // yaw 0: body x = north. A point 4 m north, 1 m east and 0.5 m up is 4 m ahead,
        // 1 m right and 0.5 m up (y down: -0.5).
        let p = ned_to_camera(&UnitQuaternion::identity()) * Vector3::new(4.0, 1.0, -0.5);
        assert!((p - Vector3::new(1.0, -0.5, 4.0)).norm() < 1e-12, "{p}");
        // yaw 90° (facing east): a point east is straight ahead.
        let east = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let p = ned_to_camera(&east) * Vector3::new(0.0, 3.0, 0.0);
        assert!((p - Vector3::new(0.0, 0.0, 3.0)).norm() < 1e-12, "{p}");
    }
}
