//! The receiver camera's model: pinhole intrinsics and OpenCV's radial-tangential distortion
//! (ROS `plumb_bob`), read from the calibration files people already have.
//!
//! Two layouts are read, both as their tools write them:
//! - **ROS `camera_info` YAML** (`camera_calibration`, ROS 1 and 2): `image_width`,
//!   `image_height`, `camera_matrix: {rows, cols, data}`, `distortion_model`,
//!   `distortion_coefficients: {rows, cols, data}`.
//! - **OpenCV `FileStorage` YAML** (`calibrateCamera` samples): a `%YAML:1.0` first line (not
//!   valid YAML 1.2, so it is skipped), `!!opencv-matrix` maps with `rows`, `cols`, `dt`, `data`
//!   under `camera_matrix` and `distortion_coefficients`.
//!
//! Pixel coordinates: u right, v down, the centre of the top-left pixel at (0, 0).

use std::path::Path;

use nalgebra::Vector3;
use yaml_rust2::{Yaml, YamlLoader};

/// OpenCV's radial-tangential distortion coefficients `k1, k2, p1, p2, k3`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Radial, r².
    pub k1: f64,
    /// Radial, r⁴.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, r⁶.
    pub k3: f64,
}

impl Distortion {
    /// Whether every coefficient is zero (a pinhole camera).
    pub fn is_zero(&self) -> bool {
        *self == Self::default()
    }

    /// Undistorted normalised image coordinates → distorted ones.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Distorted normalised coordinates → undistorted, by fixed-point iteration (what OpenCV's
    /// `undistortPoints` does); converges for the mild lenses of drone cameras.
    pub fn remove(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (dx, dy) = self.apply(x, y);
            x -= dx - xd;
            y -= dy - yd;
        }
        (x, y)
    }
}

/// A calibrated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Focal length along u (pixels).
    pub fx: f64,
    /// Focal length along v (pixels).
    pub fy: f64,
    /// Principal point u (pixels).
    pub cx: f64,
    /// Principal point v (pixels).
    pub cy: f64,
    /// Lens distortion.
    pub distortion: Distortion,
}

/// A calibration file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("camera calibration {path}: {problem}")]
pub struct CalibrationError {
    /// The file.
    pub path: String,
    /// What is wrong with it.
    pub problem: String,
}

impl CameraModel {
    /// An ideal pinhole camera of `width` x `height` pixels with horizontal field of view
    /// `hfov_deg`, square pixels, centred principal point.
    pub fn pinhole(width: u32, height: u32, hfov_deg: f64) -> Self {
        let f = f64::from(width) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            distortion: Distortion::default(),
        }
    }

    /// The camera the targets of issue 28 name: 640 x 480, 60 deg horizontal field of view.
    pub fn default_receiver() -> Self {
        Self::pinhole(640, 480, 60.0)
    }

    /// The same camera without its distortion: what the tag detector sees after undistortion.
    pub fn undistorted(&self) -> Self {
        Self {
            distortion: Distortion::default(),
            ..self.clone()
        }
    }

    /// The pixel where a camera-frame point (x right, y down, z forward) is seen; `None` behind
    /// the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<[f64; 2]> {
        if p.z <= 1e-9 {
            return None;
        }
        let (xd, yd) = self.distortion.apply(p.x / p.z, p.y / p.z);
        Some([self.cx + self.fx * xd, self.cy + self.fy * yd])
    }

    /// The viewing ray of a pixel as undistorted normalised coordinates (x/z, y/z).
    pub fn ray(&self, u: f64, v: f64) -> (f64, f64) {
        self.distortion
            .remove((u - self.cx) / self.fx, (v - self.cy) / self.fy)
    }

    /// Reads a ROS `camera_info` or OpenCV calibration YAML file.
    pub fn from_file(path: &Path) -> Result<Self, CalibrationError> {
        let fail = |problem: String| CalibrationError {
            path: path.display().to_string(),
            problem,
        };
        let text = std::fs::read_to_string(path).map_err(|e| fail(e.to_string()))?;
        Self::parse(&text).map_err(fail)
    }

    /// Parses the text of a calibration file (see the module docs for the layouts).
    pub fn parse(text: &str) -> Result<Self, String> {
        // OpenCV writes "%YAML:1.0", which YAML 1.2 parsers refuse; the rest is plain YAML
        let body: String = match text.strip_prefix("%YAML:") {
            Some(rest) => rest.split_once('\n').map_or("", |(_, b)| b).to_string(),
            None => text.to_string(),
        };
        let docs = YamlLoader::load_from_str(&body).map_err(|e| format!("not YAML: {e}"))?;
        let doc = docs.first().ok_or("the file is empty")?;
        let width = positive_int(doc, "image_width")?;
        let height = positive_int(doc, "image_height")?;
        let k = matrix(doc, "camera_matrix", 3, 3)?;
        if k[1].abs() > 1e-9 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(format!(
                "camera_matrix must be [fx 0 cx; 0 fy cy; 0 0 1] (no skew), got {k:?}"
            ));
        }
        let model = match &doc["distortion_model"] {
            Yaml::BadValue => "plumb_bob",
            y => y.as_str().ok_or("distortion_model must be a string")?,
        };
        if model != "plumb_bob" && model != "radtan" {
            return Err(format!(
                "distortion_model {model:?} is not supported (plumb_bob, OpenCV's k1 k2 p1 p2 k3, is)"
            ));
        }
        let d = match &doc["distortion_coefficients"] {
            Yaml::BadValue => vec![0.0; 5],
            _ => numbers(&doc["distortion_coefficients"], "distortion_coefficients")?,
        };
        if !(4..=5).contains(&d.len()) {
            return Err(format!(
                "distortion_coefficients must hold 4 or 5 numbers (k1 k2 p1 p2 [k3]), got {}",
                d.len()
            ));
        }
        let cam = Self {
            width,
            height,
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            distortion: Distortion {
                k1: d[0],
                k2: d[1],
                p1: d[2],
                p2: d[3],
                k3: d.get(4).copied().unwrap_or(0.0),
            },
        };
        cam.validate()?;
        Ok(cam)
    }

    /// Refuses intrinsics no camera has: a focal length that is not positive, a principal
    /// point off the image.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.fx > 0.0 && self.fy > 0.0 && self.fx.is_finite() && self.fy.is_finite()) {
            return Err(format!(
                "focal lengths must be positive, got fx {} fy {}",
                self.fx, self.fy
            ));
        }
        let inside = |c: f64, n: u32| c.is_finite() && c >= 0.0 && c <= f64::from(n);
        if !inside(self.cx, self.width) || !inside(self.cy, self.height) {
            return Err(format!(
                "principal point ({}, {}) is outside the {}x{} image",
                self.cx, self.cy, self.width, self.height
            ));
        }
        Ok(())
    }
}

fn positive_int(doc: &Yaml, key: &str) -> Result<u32, String> {
    doc[key]
        .as_i64()
        .and_then(|v| u32::try_from(v).ok())
        .filter(|v| *v > 0)
        .ok_or_else(|| format!("{key} must be a positive integer"))
}

/// The `data` of a `{rows, cols, data}` map (ROS, OpenCV) or a plain list, as numbers.
fn numbers(y: &Yaml, key: &str) -> Result<Vec<f64>, String> {
    let list = match &y["data"] {
        Yaml::BadValue => y,
        data => data,
    };
    list.as_vec()
        .ok_or_else(|| format!("{key} must be a list or a map with `data`"))?
        .iter()
        .map(|v| {
            v.as_f64()
                .or_else(|| v.as_i64().map(|i| i as f64))
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{key}: {v:?} is not a number"))
        })
        .collect()
}

fn matrix(doc: &Yaml, key: &str, rows: usize, cols: usize) -> Result<Vec<f64>, String> {
    if doc[key].is_badvalue() {
        return Err(format!("{key} is missing"));
    }
    let data = numbers(&doc[key], key)?;
    if data.len() != rows * cols {
        return Err(format!(
            "{key} must hold {} numbers ({rows}x{cols}), got {}",
            rows * cols,
            data.len()
        ));
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROS: &str = "image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [554.3, 0, 320.5, 0, 555.1, 240.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.12, 0.05, 0.001, -0.002, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
";

    const OPENCV: &str = "%YAML:1.0
---
calibration_time: \"2026-12-18\"
image_width: 1280
image_height: 720
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 9.1e+02, 0., 6.4e+02, 0., 9.2e+02, 3.6e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.1, -0.2, 0., 0., 0.05 ]
";

    #[test]
    fn reads_ros_camera_info() {
        let c = CameraModel::parse(ROS).unwrap();
        assert_eq!((c.width, c.height), (640, 480));
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (554.3, 555.1, 320.5, 240.5));
        assert_eq!(c.distortion.k1, -0.12);
        assert_eq!(c.distortion.p2, -0.002);
    }

    #[test]
    fn reads_opencv_file_storage() {
        let c = CameraModel::parse(OPENCV).unwrap();
        assert_eq!((c.width, c.height), (1280, 720));
        assert_eq!((c.fx, c.cy), (910.0, 360.0));
        assert_eq!(c.distortion.k3, 0.05);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let no_matrix = ROS.replace("camera_matrix:", "camera_matrx:");
        assert!(CameraModel::parse(&no_matrix)
            .unwrap_err()
            .contains("camera_matrix is missing"));
        let short = ROS.replace("555.1, 240.5, 0, 0, 1]", "555.1, 240.5]");
        assert!(CameraModel::parse(&short)
            .unwrap_err()
            .contains("9 numbers"));
        let fisheye = ROS.replace("plumb_bob", "equidistant");
        assert!(CameraModel::parse(&fisheye)
            .unwrap_err()
            .contains("not supported"));
        let off = ROS.replace("320.5, 0, 555.1", "-20, 0, 555.1");
        assert!(CameraModel::parse(&off).unwrap_err().contains("outside"));
        assert!(CameraModel::parse("image_width: [")
            .unwrap_err()
            .contains("not YAML"));
    }

    #[test]
    fn rays_invert_projection_through_the_distortion() {
        let c = CameraModel::parse(ROS).unwrap();
        let p = Vector3::new(0.9, -0.6, 2.0);
        let [u, v] = c.project(&p).unwrap();
        let (x, y) = c.ray(u, v);
        assert!((x - 0.45).abs() < 1e-9 && (y + 0.3).abs() < 1e-9, "{x} {y}");
    }

    #[test]
    fn the_default_receiver_sees_60_degrees() {
        let c = CameraModel::default_receiver();
        let edge = c
            .project(&Vector3::new((30f64).to_radians().tan(), 0.0, 1.0))
            .unwrap();
        assert!((edge[0] - 639.5).abs() < 0.6, "{edge:?}");
    }
}
