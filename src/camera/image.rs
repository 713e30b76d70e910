//! 8-bit grey frames, and the binary PGM files (`P5`) a frame sequence is kept in.
//!
//! PGM because every image tool reads and writes it (ImageMagick, OpenCV, GIMP, `ffmpeg -i
//! video.mp4 f%05d.pgm`) and it needs no codec: a header and the bytes. A sequence may hold JPEG
//! frames too (`ffmpeg -i video.mp4 -q:v 2 f%05d.jpg` is ten times smaller), read as their luma.

use std::path::Path;

/// A grey frame, row-major, one byte a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// `width * height` bytes, top row first.
    pub pixels: Vec<u8>,
}

impl GrayImage {
    /// A frame of one grey level.
    pub fn filled(width: u32, height: u32, level: u8) -> Self {
        Self {
            width,
            height,
            pixels: vec![level; width as usize * height as usize],
        }
    }

    /// The pixel at column `u`, row `v`.
    pub fn get(&self, u: u32, v: u32) -> u8 {
        self.pixels[v as usize * self.width as usize + u as usize]
    }

    /// Bilinear sample at a sub-pixel position; `None` outside the frame.
    pub fn sample(&self, u: f32, v: f32) -> Option<f32> {
        let (w, h) = (self.width as f32, self.height as f32);
        if !(u >= 0.0 && v >= 0.0 && u <= w - 1.0 && v <= h - 1.0) {
            return None;
        }
        let (u0, v0) = (u.floor() as usize, v.floor() as usize);
        let (u1, v1) = (
            (u0 + 1).min(self.width as usize - 1),
            (v0 + 1).min(self.height as usize - 1),
        );
        let (a, b) = (u - u0 as f32, v - v0 as f32);
        let w_ = self.width as usize;
        let p = |x: usize, y: usize| f32::from(self.pixels[y * w_ + x]);
        Some(
            (p(u0, v0) * (1.0 - a) + p(u1, v0) * a) * (1.0 - b)
                + (p(u0, v1) * (1.0 - a) + p(u1, v1) * a) * b,
        )
    }

    /// Encodes the frame as binary PGM.
    pub fn to_pgm(&self) -> Vec<u8> {
        let mut out = format!("P5\n{} {}\n255\n", self.width, self.height).into_bytes();
        out.extend_from_slice(&self.pixels);
        out
    }

    /// Writes the frame as binary PGM.
    pub fn write_pgm(&self, path: &Path) -> std::io::Result<()> {
        std::fs::write(path, self.to_pgm())
    }

    /// Decodes a binary 8-bit PGM (`P5`, maxval <= 255; comments allowed in the header).
    pub fn from_pgm(bytes: &[u8]) -> Result<Self, String> {
        let mut fields = Vec::with_capacity(4);
        let mut i = 0;
        while fields.len() < 4 {
            while i < bytes.len() && bytes[i].is_ascii_whitespace() {
                i += 1;
            }
            if i < bytes.len() && bytes[i] == b'#' {
                while i < bytes.len() && bytes[i] != b'\n' {
                    i += 1;
                }
                continue;
            }
            let start = i;
            while i < bytes.len() && !bytes[i].is_ascii_whitespace() {
                i += 1;
            }
            if start == i {
                return Err("truncated PGM header".into());
            }
            fields.push(String::from_utf8_lossy(&bytes[start..i]).into_owned());
        }
        if fields[0] != "P5" {
            return Err(format!(
                "not a binary PGM (magic {:?}, expected P5)",
                fields[0]
            ));
        }
        let num = |s: &str, what: &str| {
            s.parse::<u32>()
                .ok()
                .filter(|v| *v > 0)
                .ok_or_else(|| format!("bad PGM {what} {s:?}"))
        };
        let (width, height, maxval) = (
            num(&fields[1], "width")?,
            num(&fields[2], "height")?,
            num(&fields[3], "maxval")?,
        );
        if maxval > 255 {
            return Err(format!("16-bit PGM (maxval {maxval}) is not supported"));
        }
        let data = &bytes[(i + 1).min(bytes.len())..]; // one whitespace byte ends the header
        let n = width as usize * height as usize;
        if data.len() < n {
            return Err(format!("truncated PGM: {} of {n} pixel bytes", data.len()));
        }
        let scale = 255.0 / maxval as f32;
        let pixels = data[..n]
            .iter()
            .map(|&p| {
                if maxval == 255 {
                    p
                } else {
                    (f32::from(p) * scale).round().min(255.0) as u8
                }
            })
            .collect();
        Ok(Self {
            width,
            height,
            pixels,
        })
    }

    /// Reads a binary PGM file.
    pub fn read_pgm(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
        Self::from_pgm(&bytes)
    }

    /// Reads a frame file: JPEG (`.jpg`, `.jpeg`, any case) as its luma, anything else as PGM.
    pub fn read_frame(path: &Path) -> Result<Self, String> {
        let is_jpeg = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"));
        if is_jpeg {
            let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
            super::jpeg::decode_grey(&bytes)
        } else {
            Self::read_pgm(path)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pgm_round_trips_and_reads_comments() {
        let mut img = GrayImage::filled(3, 2, 7);
        img.pixels[4] = 200;
        assert_eq!(GrayImage::from_pgm(&img.to_pgm()).unwrap(), img);
        let commented = b"P5\n# by gimp\n3 2\n# levels\n255\n\x07\x07\x07\x07\xc8\x07";
        assert_eq!(GrayImage::from_pgm(commented).unwrap(), img);
    }

    #[test]
    fn corrupt_pgm_is_an_error_not_a_panic() {
        assert!(GrayImage::from_pgm(b"P6\n3 2\n255\n")
            .unwrap_err()
            .contains("P5"));
        assert!(GrayImage::from_pgm(b"P5\n3 2\n255\n\x01\x02")
            .unwrap_err()
            .contains("truncated"));
        assert!(GrayImage::from_pgm(b"P5\n3")
            .unwrap_err()
            .contains("header"));
        assert!(GrayImage::from_pgm(b"P5\n3 x\n255\n")
            .unwrap_err()
            .contains("height"));
        assert!(GrayImage::from_pgm(b"").is_err());
    }

    #[test]
    fn frame_files_are_read_by_their_extension() {
        let dir = tempfile::tempdir().unwrap();
        let frame = crate::camera::jpeg::tests::test_frame(32, 16);
        frame.write_pgm(&dir.path().join("a.pgm")).unwrap();
        let jpeg = crate::camera::jpeg::encode_grey(&frame, 95).unwrap();
        std::fs::write(dir.path().join("b.JPG"), &jpeg).unwrap();
        std::fs::write(dir.path().join("c.pgm"), &jpeg).unwrap();
        assert_eq!(
            GrayImage::read_frame(&dir.path().join("a.pgm")).unwrap(),
            frame
        );
        let b = GrayImage::read_frame(&dir.path().join("b.JPG")).unwrap();
        assert_eq!((b.width, b.height), (32, 16));
        // a JPEG named .pgm is read as PGM, and refused as one
        let c = GrayImage::read_frame(&dir.path().join("c.pgm")).unwrap_err();
        assert!(c.contains("PGM"), "{c}");
    }

    #[test]
    fn bilinear_sampling_interpolates_and_stays_inside() {
        let img = GrayImage {
            width: 2,
            height: 1,
            pixels: vec![0, 100],
        };
        assert_eq!(img.sample(0.25, 0.0), Some(25.0));
        assert_eq!(img.sample(1.5, 0.0), None);
    }
}
