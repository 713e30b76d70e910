//! JPEG frames: what MJPEG cameras send (most USB cameras above VGA at 30 frames/s, many only
//! that) and what a folder of frames may hold. Decoded by `zune-jpeg` (pure Rust) straight to
//! luma: the detector reads grey, so the chroma is never converted.
//!
//! UVC cameras leave the Huffman tables out of their MJPEG frames (the USB video class's MJPEG
//! payload makes the DHT segment optional, the standard tables of ISO 10918-1 K.3 implied);
//! zune-jpeg fills the standard tables in for such frames, which the tests check on frames with
//! their tables cut out.
//!
//! The encoder (`jpeg-encoder`) is here for `camera measure --jpeg-quality`, which measures what
//! the compression costs the pose.

use super::GrayImage;

/// The largest frame accepted (pixels on a side): a corrupt header must not allocate gigabytes.
const MAX_SIDE: usize = 8192;

/// The grey (luma) image of a baseline or progressive JPEG, grey or YCbCr at any subsampling,
/// with or without its Huffman tables. A corrupt or truncated frame is an error, never a panic.
pub fn decode_grey(data: &[u8]) -> Result<GrayImage, String> {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::Luma)
        .set_max_width(MAX_SIDE)
        .set_max_height(MAX_SIDE);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options);
    let pixels = decoder.decode().map_err(|e| format!("a bad JPEG: {e}"))?;
    let (width, height) = decoder.dimensions().ok_or("a bad JPEG: no frame header")?;
    if pixels.len() != width * height {
        return Err(format!(
            "a bad JPEG: {} bytes of luma for {width}x{height}",
            pixels.len()
        ));
    }
    Ok(GrayImage {
        width: width as u32,
        height: height as u32,
        pixels,
    })
}

/// The frame as a grey JPEG at `quality` (1-100), as a camera's encoder would compress it.
pub fn encode_grey(image: &GrayImage, quality: u8) -> Result<Vec<u8>, String> {
    let (w, h) = (
        u16::try_from(image.width).map_err(|_| "a frame too wide for JPEG")?,
        u16::try_from(image.height).map_err(|_| "a frame too tall for JPEG")?,
    );
    let mut out = Vec::new();
    jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100))
        .encode(&image.pixels, w, h, jpeg_encoder::ColorType::Luma)
        .map_err(|e| format!("JPEG encoding: {e}"))?;
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A frame with structure at every scale (a gradient and a checkerboard), so that a decoder
    /// that got a table or the subsampling wrong could not come close.
    pub(crate) fn test_frame(width: u32, height: u32) -> GrayImage {
        let pixels = (0..height)
            .flat_map(|v| {
                (0..width).map(move |u| {
                    let board = if (u / 16 + v / 16) % 2 == 0 { 60 } else { 0 };
                    (u * 150 / width + board + 30) as u8
                })
            })
            .collect();
        GrayImage {
            width,
            height,
            pixels,
        }
    }

    fn mean_abs_diff(a: &GrayImage, b: &GrayImage) -> f64 {
        let sum: u64 = a
            .pixels
            .iter()
            .zip(&b.pixels)
            .map(|(&x, &y)| u64::from(x.abs_diff(y)))
            .sum();
        sum as f64 / a.pixels.len() as f64
    }

    /// The frame as a UVC camera sends it: YCbCr 4:2:2 (grey, so the chroma is flat) with its
    /// Huffman tables (DHT segments) cut out.
    pub(crate) fn uvc_mjpeg(image: &GrayImage, quality: u8) -> Vec<u8> {
        let rgb: Vec<u8> = image.pixels.iter().flat_map(|&p| [p, p, p]).collect();
        let mut full = Vec::new();
        let mut enc = jpeg_encoder::Encoder::new(&mut full, quality);
        enc.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_2_2);
        enc.encode(
            &rgb,
            image.width as u16,
            image.height as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .unwrap();
        without_segments(&full, 0xC4)
    }

    /// The JPEG with every marker segment of the given kind removed (up to the scan's start).
    fn without_segments(jpeg: &[u8], marker: u8) -> Vec<u8> {
        let mut out = jpeg[..2].to_vec(); // SOI
        let mut i = 2;
        while i + 4 <= jpeg.len() && jpeg[i] == 0xFF && jpeg[i + 1] != 0xDA {
            let len = usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
            if jpeg[i + 1] != marker {
                out.extend_from_slice(&jpeg[i..i + 2 + len]);
            }
            i += 2 + len;
        }
        out.extend_from_slice(&jpeg[i..]);
        out
    }

    #[test]
    fn grey_jpeg_round_trips_close_to_the_frame() {
        let frame = test_frame(64, 48);
        let back = decode_grey(&encode_grey(&frame, 90).unwrap()).unwrap();
        assert_eq!((back.width, back.height), (64, 48));
        let err = mean_abs_diff(&frame, &back);
        assert!(err < 2.0, "mean error {err} grey levels at quality 90");
        // a lower quality costs more: the comparison above is not blind
        let coarse = decode_grey(&encode_grey(&frame, 10).unwrap()).unwrap();
        assert!(mean_abs_diff(&frame, &coarse) > err);
    }

    #[test]
    fn uvc_frames_without_huffman_tables_decode_with_the_standard_ones() {
        let frame = test_frame(640, 480);
        let mjpeg = uvc_mjpeg(&frame, 85);
        assert!(
            !mjpeg.windows(2).any(|w| w == [0xFF, 0xC4]),
            "the tables were cut out"
        );
        let back = decode_grey(&mjpeg).unwrap();
        assert_eq!((back.width, back.height), (640, 480));
        let err = mean_abs_diff(&frame, &back);
        assert!(err < 3.0, "mean error {err} grey levels");
    }

    #[test]
    fn corrupt_jpeg_is_an_error_not_a_panic() {
        let good = encode_grey(&test_frame(64, 48), 80).unwrap();
        assert!(decode_grey(b"").is_err());
        assert!(decode_grey(b"P5\n1 1\n255\n\0").is_err());
        assert!(
            decode_grey(&good[..good.len() / 3]).is_err() || {
                // a decoder may pad a cut scan; it must still give the frame's size
                let g = decode_grey(&good[..good.len() / 3]).unwrap();
                (g.width, g.height) == (64, 48)
            }
        );
        let mut scrambled = good.clone();
        for b in scrambled.iter_mut().skip(20).step_by(7) {
            *b ^= 0x5A;
        }
        let _ = decode_grey(&scrambled); // an error or garbage, not a panic
    }
}
