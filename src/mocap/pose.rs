//! External poses as a mocap or VIO system sends them: UDP JSON lines
//! `{"t": s, "p": [x, y, z], "q": [w, x, y, z]}`, optionally with the velocity `"v": [x, y, z]`
//! (m/s, in the position's frame), in a named frame, turned into the autopilot's local NED with
//! a body-FRD attitude.

use nalgebra::{Matrix3, Point3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use serde::Deserialize;

use crate::frames::flu_to_frd;

/// The frame a pose source writes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PoseFrame {
    /// Position north, east, down; attitude body FRD → NED (the autopilot's own convention).
    #[default]
    Ned,
    /// ROS REP 103/147: position east, north, up; attitude body FLU → ENU (mavros, VIO stacks).
    Enu,
}

/// One pose in the source's frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct RawPose {
    /// Source time (s): only its order and spacing are used.
    pub t: f64,
    /// Position (m).
    pub p: [f64; 3],
    /// Attitude quaternion w, x, y, z.
    pub q: [f64; 4],
    /// Velocity (m/s), if the source measures it.
    #[serde(default)]
    pub v: Option<[f64; 3]>,
}

/// A pose in the autopilot's local NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NedPose {
    /// Source time (s).
    pub t_s: f64,
    /// Position (m).
    pub position_m: Point3<f64>,
    /// Body FRD → NED.
    pub attitude: UnitQuaternion<f64>,
    /// Velocity in local NED (m/s), if the source sent one.
    pub velocity_m_s: Option<Vector3<f64>>,
}

/// Parses one JSON line; the error says what is wrong.
pub fn parse_line(line: &str) -> Result<RawPose, String> {
    let raw: RawPose = serde_json::from_str(line.trim()).map_err(|e| format!("not a pose: {e}"))?;
    let finite = raw.t.is_finite()
        && raw.p.iter().all(|v| v.is_finite())
        && raw.q.iter().all(|v| v.is_finite())
        && raw.v.iter().flatten().all(|v| v.is_finite());
    if !finite {
        return Err("non-finite value".into());
    }
    let norm = raw.q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(0.9..1.1).contains(&norm) {
        return Err(format!("quaternion norm {norm:.3}, expected 1"));
    }
    Ok(raw)
}

/// ENU → NED (and back: the swap is its own inverse).
fn enu_ned() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

impl PoseFrame {
    /// The pose in local NED with a body-FRD attitude.
    pub fn to_ned(self, raw: &RawPose) -> NedPose {
        let [w, x, y, z] = raw.q;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let p = Vector3::from(raw.p);
        let v = raw.v.map(Vector3::from);
        let (position, attitude, velocity) = match self {
            PoseFrame::Ned => (p, q, v),
            PoseFrame::Enu => {
                let t = Rotation3::from_matrix_unchecked(enu_ned());
                // FRD -> FLU -> ENU -> NED
                let r = t * q.to_rotation_matrix() * flu_to_frd();
                (
                    t * p,
                    UnitQuaternion::from_rotation_matrix(&r),
                    v.map(|v| t * v),
                )
            }
        };
        NedPose {
            t_s: raw.t,
            position_m: Point3::from(position),
            attitude,
            velocity_m_s: velocity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_enu_pose_becomes_the_same_pose_in_ned() {
        // 1 m east, 2 m north, 0.5 m up, nose pointing north (FLU x along ENU y: yaw +90° in ENU)
        let yaw_north = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let q = yaw_north.quaternion();
        let raw = RawPose {
            t: 0.0,
            p: [1.0, 2.0, 0.5],
            q: [q.w, q.i, q.j, q.k],
            v: Some([0.1, 0.2, 0.3]),
        };
        let ned = PoseFrame::Enu.to_ned(&raw);
        assert!((ned.position_m - Point3::new(2.0, 1.0, -0.5)).norm() < 1e-12);
        assert!((ned.velocity_m_s.unwrap() - Vector3::new(0.2, 0.1, -0.3)).norm() < 1e-12);
        // in NED the nose points north with yaw 0, body z down
        let r = ned.attitude.to_rotation_matrix();
        assert!((r * Vector3::x() - Vector3::x()).norm() < 1e-12);
        assert!((r * Vector3::z() - Vector3::z()).norm() < 1e-12);
        assert_eq!(
            PoseFrame::Ned.to_ned(&raw).position_m,
            Point3::new(1.0, 2.0, 0.5)
        );
    }

    #[test]
    fn bad_lines_say_why() {
        assert!(parse_line("{\"t\":0,\"p\":[0,0,0],\"q\":[1,0,0,0]}").is_ok());
        let with_v = parse_line("{\"t\":0,\"p\":[0,0,0],\"q\":[1,0,0,0],\"v\":[1,2,3]}");
        assert_eq!(with_v.unwrap().v, Some([1.0, 2.0, 3.0]));
        assert!(
            parse_line("{\"t\":0,\"p\":[0,0,0],\"q\":[1,0,0,0],\"v\":[1,2]}")
                .unwrap_err()
                .contains("not a pose")
        );
        assert!(parse_line("{\"t\":0,\"p\":[0,0],\"q\":[1,0,0,0]}")
            .unwrap_err()
            .contains("not a pose"));
        assert!(parse_line("{\"t\":0,\"p\":[0,0,0],\"q\":[2,0,0,0]}")
            .unwrap_err()
            .contains("norm"));
    }
}
