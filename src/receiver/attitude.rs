//! The receiver's camera attitude, for codebooks whose directions are in the world frame: the
//! decoder gives the kineme's normal in the camera frame, and a world direction (north, east,
//! up, ...) needs it turned into NED.
//!
//! The attitude comes from the receiving drone's own autopilot (ATTITUDE_QUATERNION on the link
//! `listen --vehicle` opens), or is held fixed (`--attitude`). The camera is mounted on the body
//! as [`CameraMount`] says: by default level, looking along body x (`crate::frames`).

use std::time::Duration;

use nalgebra::{Rotation3, UnitQuaternion};
use tokio::sync::watch;

use crate::frames::camera_from_body;
use crate::mav::telemetry::VehicleState;

/// An attitude report older than this is not used (s): a hovering receiver's heading hardly
/// moves in that time, a lost link's last report may be anything.
pub const ATTITUDE_MAX_AGE: Duration = Duration::from_secs(1);

/// How the camera sits on the body: roll, pitch and yaw (deg, FRD, applied yaw then pitch then
/// roll) of its optical axis from body x. Pitch positive tilts it up, yaw positive turns it right.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraMount {
    /// Roll, pitch, yaw (deg).
    pub rpy_deg: [f64; 3],
}

impl CameraMount {
    /// Camera → NED for a body whose attitude is `body_to_ned` (FRD → NED).
    pub fn camera_to_ned(&self, body_to_ned: &UnitQuaternion<f64>) -> Rotation3<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        body_to_ned.to_rotation_matrix()
            * Rotation3::from_euler_angles(r, p, y)
            * camera_from_body().inverse()
    }
}

/// Where the receiver's camera points.
#[derive(Debug, Clone)]
pub enum CameraAttitude {
    /// A fixed camera → NED rotation.
    Fixed(Rotation3<f64>),
    /// The receiving drone's attitude as its autopilot last reported it, and the mount.
    Vehicle {
        /// The vehicle's telemetry.
        state: watch::Receiver<VehicleState>,
        /// The camera's mounting.
        mount: CameraMount,
    },
}

impl CameraAttitude {
    /// A fixed attitude of the receiving drone (roll, pitch, yaw in deg, FRD → NED).
    pub fn fixed(body_rpy_deg: [f64; 3], mount: CameraMount) -> Self {
        let [r, p, y] = body_rpy_deg.map(f64::to_radians);
        CameraAttitude::Fixed(mount.camera_to_ned(&UnitQuaternion::from_euler_angles(r, p, y)))
    }

    /// Camera → NED now; `None` when the vehicle has not reported its attitude within
    /// [`ATTITUDE_MAX_AGE`].
    pub fn camera_to_ned(&self) -> Option<Rotation3<f64>> {
        match self {
            CameraAttitude::Fixed(r) => Some(*r),
            CameraAttitude::Vehicle { state, mount } => {
                let s = state.borrow();
                let att = s.attitude.as_ref()?;
                (att.at.elapsed() <= ATTITUDE_MAX_AGE).then(|| mount.camera_to_ned(&att.value.q))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn the_camera_looks_where_the_body_and_mount_point() {
        let level = CameraMount::default();
        // facing east: the optical axis (camera z) is east, camera x (right) is south
        let east = CameraAttitude::fixed([0.0, 0.0, 90.0], level)
            .camera_to_ned()
            .unwrap();
        assert!((east * Vector3::z() - Vector3::y()).norm() < 1e-12);
        assert!((east * Vector3::x() + Vector3::x()).norm() < 1e-12);
        // a camera turned 90° right on a north-facing body also looks east
        let side = CameraMount {
            rpy_deg: [0.0, 0.0, 90.0],
        };
        let r = CameraAttitude::fixed([0.0; 3], side)
            .camera_to_ned()
            .unwrap();
        assert!((r * Vector3::z() - Vector3::y()).norm() < 1e-12);
        // pitched up 30°: the optical axis rises (NED z negative)
        let up = CameraMount {
            rpy_deg: [0.0, 30.0, 0.0],
        };
        let r = CameraAttitude::fixed([0.0; 3], up).camera_to_ned().unwrap();
        let axis = r * Vector3::z();
        assert!((axis.z + 0.5).abs() < 1e-12 && axis.x > 0.8, "{axis}");
    }
}
