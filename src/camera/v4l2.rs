//! Live frames from a Linux camera (V4L2: USB UVC cameras, the Raspberry Pi and Jetson CSI
//! cameras through their V4L2 drivers), spoken to directly through its ioctls, so that no
//! bindings generator (and no libclang) is needed to build. The capture is the common one:
//! memory-mapped buffers, streaming, blocking dequeue; the frame comes as 8-bit grey (`GREY`),
//! as `YUYV`, whose luma is the grey image, or as `MJPG` (JPEG frames, decoded to their luma:
//! the only format many USB cameras send at 30 frames/s above 640x480). Each frame's time is the
//! driver's timestamp on CLOCK_MONOTONIC (the same clock as the mocap bridge's,
//! `crate::mocap::timesync`).
//!
//! The layouts below are those of `linux/videodev2.h` (kernel 5.x and later, every 64-bit and
//! 32-bit target: their sizes and the ioctl numbers they make are checked in the tests against
//! the header's values on 64-bit Linux).

use std::ffi::CString;
use std::os::raw::{c_ulong, c_void};
use std::path::Path;

use super::GrayImage;

const V4L2_BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
const V4L2_MEMORY_MMAP: u32 = 1;
const V4L2_FIELD_NONE: u32 = 1;
const V4L2_CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
const V4L2_CAP_STREAMING: u32 = 0x0400_0000;
const V4L2_CAP_DEVICE_CAPS: u32 = 0x8000_0000;
const V4L2_BUF_FLAG_TIMESTAMP_MASK: u32 = 0x0000_e000;
const V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
/// Buffers the driver fills in turn.
const BUFFERS: u32 = 4;

/// A pixel format's four-character code.
const fn fourcc(code: &[u8; 4]) -> u32 {
    code[0] as u32 | (code[1] as u32) << 8 | (code[2] as u32) << 16 | (code[3] as u32) << 24
}
/// 8-bit grey.
pub const PIX_GREY: u32 = fourcc(b"GREY");
/// 4:2:2 luma and chroma interleaved, Y0 U Y1 V (what most USB cameras send uncompressed).
pub const PIX_YUYV: u32 = fourcc(b"YUYV");
/// Motion JPEG: a JPEG a frame, often without its Huffman tables.
pub const PIX_MJPEG: u32 = fourcc(b"MJPG");
/// The formats asked for, in order: uncompressed first (no decoding, no compression error).
const FORMATS: [u32; 3] = [PIX_GREY, PIX_YUYV, PIX_MJPEG];

#[repr(C)]
#[derive(Default)]
struct Capability {
    driver: [u8; 16],
    card: [u8; 32],
    bus_info: [u8; 32],
    version: u32,
    capabilities: u32,
    device_caps: u32,
    reserved: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct PixFormat {
    width: u32,
    height: u32,
    pixelformat: u32,
    field: u32,
    bytesperline: u32,
    sizeimage: u32,
    colorspace: u32,
    priv_: u32,
    flags: u32,
    ycbcr_enc: u32,
    quantization: u32,
    xfer_func: u32,
}

/// `v4l2_format`'s union: 200 bytes, aligned as a pointer (its `v4l2_window` member holds some).
#[repr(C)]
union FormatUnion {
    pix: PixFormat,
    raw: [u8; 200],
    _align: *const c_void,
}

#[repr(C)]
struct Format {
    kind: u32,
    fmt: FormatUnion,
}

#[repr(C)]
#[derive(Default)]
struct RequestBuffers {
    count: u32,
    kind: u32,
    memory: u32,
    capabilities: u32,
    flags: u8,
    reserved: [u8; 3],
}

#[repr(C)]
#[derive(Default)]
struct Timecode {
    kind: u32,
    flags: u32,
    frames: u8,
    seconds: u8,
    minutes: u8,
    hours: u8,
    userbits: [u8; 4],
}

#[repr(C)]
struct Buffer {
    index: u32,
    kind: u32,
    bytesused: u32,
    flags: u32,
    field: u32,
    timestamp: libc::timeval,
    timecode: Timecode,
    sequence: u32,
    memory: u32,
    /// `m`: the offset for MMAP buffers (a union with a pointer and an fd).
    offset: c_ulong,
    length: u32,
    reserved2: u32,
    request_fd: i32,
}

impl Buffer {
    fn mmap(index: u32) -> Self {
        Buffer {
            index,
            kind: V4L2_BUF_TYPE_VIDEO_CAPTURE,
            bytesused: 0,
            flags: 0,
            field: 0,
            timestamp: libc::timeval {
                tv_sec: 0,
                tv_usec: 0,
            },
            timecode: Timecode::default(),
            sequence: 0,
            memory: V4L2_MEMORY_MMAP,
            offset: 0,
            length: 0,
            reserved2: 0,
            request_fd: 0,
        }
    }
}

/// `_IOC(dir, 'V', nr, size)` of `asm-generic/ioctl.h` (x86, ARM and RISC-V alike).
const fn ioc(dir: u32, nr: u32, size: usize) -> c_ulong {
    ((dir << 30) | ((size as u32) << 16) | ((b'V' as u32) << 8) | nr) as c_ulong
}
const READ: u32 = 2;
const WRITE: u32 = 1;
const VIDIOC_QUERYCAP: c_ulong = ioc(READ, 0, std::mem::size_of::<Capability>());
const VIDIOC_S_FMT: c_ulong = ioc(READ | WRITE, 5, std::mem::size_of::<Format>());
const VIDIOC_REQBUFS: c_ulong = ioc(READ | WRITE, 8, std::mem::size_of::<RequestBuffers>());
const VIDIOC_QUERYBUF: c_ulong = ioc(READ | WRITE, 9, std::mem::size_of::<Buffer>());
const VIDIOC_QBUF: c_ulong = ioc(READ | WRITE, 15, std::mem::size_of::<Buffer>());
const VIDIOC_DQBUF: c_ulong = ioc(READ | WRITE, 17, std::mem::size_of::<Buffer>());
const VIDIOC_STREAMON: c_ulong = ioc(WRITE, 18, std::mem::size_of::<i32>());
const VIDIOC_STREAMOFF: c_ulong = ioc(WRITE, 19, std::mem::size_of::<i32>());

/// One ioctl, retried when a signal interrupted it; the error says which request failed.
///
/// # Safety
/// `arg` must point to the structure `request` reads and writes.
unsafe fn xioctl<T>(fd: i32, request: c_ulong, arg: *mut T, what: &str) -> Result<(), String> {
    loop {
        // The request's type is c_ulong on glibc and c_int on musl: `as _` serves both.
        // SAFETY: the caller hands the structure this request takes.
        if unsafe { libc::ioctl(fd, request as _, arg) } != -1 {
            return Ok(());
        }
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(format!("{what}: {err}"));
        }
    }
}

/// A mapped buffer.
struct Mapped {
    ptr: *mut c_void,
    len: usize,
}

/// An open, streaming camera.
pub struct Capture {
    fd: i32,
    device: String,
    buffers: Vec<Mapped>,
    /// Width and height (pixels).
    pub size: (u32, u32),
    pixelformat: u32,
    bytes_per_line: u32,
}

impl Capture {
    /// Opens `device` (e.g. /dev/video0) and starts it streaming `width` x `height` frames,
    /// grey where it can, else YUYV, else MJPEG. Refused, with the reason: a device that cannot be opened,
    /// is not a V4L2 capture device, cannot stream, or gives another size or format (a
    /// calibration holds for one image size: record it at the size you fly).
    pub fn open(device: &Path, width: u32, height: u32) -> Result<Self, String> {
        let name = device.display().to_string();
        let path = CString::new(device.as_os_str().as_encoded_bytes())
            .map_err(|_| format!("{name}: not a device path"))?;
        // SAFETY: `path` is a valid C string; the fd is closed by Drop (or below on error).
        let fd = unsafe { libc::open(path.as_ptr(), libc::O_RDWR | libc::O_CLOEXEC) };
        if fd < 0 {
            return Err(format!(
                "cannot open {name}: {}",
                std::io::Error::last_os_error()
            ));
        }
        let mut capture = Capture {
            fd,
            device: name,
            buffers: Vec::new(),
            size: (width, height),
            pixelformat: 0,
            bytes_per_line: width,
        };
        capture.start(width, height)?;
        Ok(capture)
    }

    fn start(&mut self, width: u32, height: u32) -> Result<(), String> {
        let name = self.device.clone();
        let mut cap = Capability::default();
        // SAFETY: QUERYCAP fills a v4l2_capability, which `cap` is.
        unsafe { xioctl(self.fd, VIDIOC_QUERYCAP, &mut cap, "VIDIOC_QUERYCAP") }
            .map_err(|e| format!("{name} is not a V4L2 device ({e})"))?;
        let caps = if cap.capabilities & V4L2_CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        };
        let card = String::from_utf8_lossy(&cap.card);
        let card = card.trim_end_matches('\0');
        if caps & V4L2_CAP_VIDEO_CAPTURE == 0 {
            return Err(format!("{name} ({card}) does not capture video"));
        }
        if caps & V4L2_CAP_STREAMING == 0 {
            return Err(format!("{name} ({card}) cannot stream (no mmap buffers)"));
        }
        let (fmt, pix) = self.negotiate(width, height)?;
        if (pix.width, pix.height) != (width, height) {
            return Err(format!(
                "{name} ({card}) gives {}x{} frames, the calibration is for {width}x{height}",
                pix.width, pix.height
            ));
        }
        (self.pixelformat, self.bytes_per_line) = (fmt, pix.bytesperline);
        tracing::info!("{name} ({card}): {width}x{height} {}", fourcc_name(fmt));
        self.map_buffers()?;
        let mut kind = V4L2_BUF_TYPE_VIDEO_CAPTURE as i32;
        // SAFETY: STREAMON takes the buffer type as an int.
        unsafe { xioctl(self.fd, VIDIOC_STREAMON, &mut kind, "VIDIOC_STREAMON") }
            .map_err(|e| format!("{name}: {e}"))
    }

    /// Asks for each of [`FORMATS`] at the size; the driver answers with what it will send.
    fn negotiate(&self, width: u32, height: u32) -> Result<(u32, PixFormat), String> {
        let mut last = String::new();
        for want in FORMATS {
            let mut f = Format {
                kind: V4L2_BUF_TYPE_VIDEO_CAPTURE,
                fmt: FormatUnion { raw: [0; 200] },
            };
            f.fmt.pix = PixFormat {
                width,
                height,
                pixelformat: want,
                field: V4L2_FIELD_NONE,
                ..Default::default()
            };
            // SAFETY: S_FMT reads and writes a v4l2_format, which `f` is.
            match unsafe { xioctl(self.fd, VIDIOC_S_FMT, &mut f, "VIDIOC_S_FMT") } {
                // SAFETY: for a capture type the driver writes the `pix` member.
                Ok(()) if unsafe { f.fmt.pix.pixelformat } == want => {
                    return Ok((want, unsafe { f.fmt.pix }));
                }
                Ok(()) => {
                    last = format!(
                        "it offers {}",
                        fourcc_name(unsafe { f.fmt.pix.pixelformat })
                    )
                }
                Err(e) => last = e,
            }
        }
        Err(format!(
            "{}: none of GREY, YUYV or MJPG frames ({last})",
            self.device
        ))
    }

    fn map_buffers(&mut self) -> Result<(), String> {
        let name = self.device.clone();
        let mut req = RequestBuffers {
            count: BUFFERS,
            kind: V4L2_BUF_TYPE_VIDEO_CAPTURE,
            memory: V4L2_MEMORY_MMAP,
            ..Default::default()
        };
        // SAFETY: REQBUFS reads and writes a v4l2_requestbuffers.
        unsafe { xioctl(self.fd, VIDIOC_REQBUFS, &mut req, "VIDIOC_REQBUFS") }
            .map_err(|e| format!("{name}: {e}"))?;
        if req.count == 0 {
            return Err(format!("{name}: the driver gave no buffers"));
        }
        for index in 0..req.count {
            let mut b = Buffer::mmap(index);
            // SAFETY: QUERYBUF reads and writes a v4l2_buffer.
            unsafe { xioctl(self.fd, VIDIOC_QUERYBUF, &mut b, "VIDIOC_QUERYBUF") }
                .map_err(|e| format!("{name}: {e}"))?;
            // SAFETY: maps the buffer the driver just described; unmapped in Drop.
            let ptr = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    b.length as usize,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    self.fd,
                    b.offset as libc::off_t,
                )
            };
            if ptr == libc::MAP_FAILED {
                return Err(format!("{name}: mmap: {}", std::io::Error::last_os_error()));
            }
            self.buffers.push(Mapped {
                ptr,
                len: b.length as usize,
            });
            // SAFETY: QBUF reads and writes a v4l2_buffer.
            unsafe { xioctl(self.fd, VIDIOC_QBUF, &mut b, "VIDIOC_QBUF") }
                .map_err(|e| format!("{name}: {e}"))?;
        }
        Ok(())
    }

    /// The next frame (blocks until the driver has one): its time (s on CLOCK_MONOTONIC) and
    /// the grey image, or why it could not be had (the frame is then given back and the
    /// capture goes on).
    pub fn next_frame(&mut self) -> Result<(f64, GrayImage), String> {
        let mut b = Buffer::mmap(0);
        // SAFETY: DQBUF reads and writes a v4l2_buffer.
        unsafe { xioctl(self.fd, VIDIOC_DQBUF, &mut b, "VIDIOC_DQBUF") }
            .map_err(|e| format!("{}: {e}", self.device))?;
        let t_s = buffer_time_s(&b);
        let image = match self.buffers.get(b.index as usize) {
            Some(m) => {
                // SAFETY: the driver filled `bytesused` bytes of this mapping, which stays
                // mapped and untouched by it until the buffer is queued again below.
                let data = unsafe {
                    std::slice::from_raw_parts(
                        m.ptr as *const u8,
                        (b.bytesused as usize).min(m.len),
                    )
                };
                grey_from(self.pixelformat, data, self.size, self.bytes_per_line)
            }
            None => Err(format!("buffer {} was never mapped", b.index)),
        };
        // SAFETY: QBUF gives the buffer back to the driver.
        unsafe { xioctl(self.fd, VIDIOC_QBUF, &mut b, "VIDIOC_QBUF") }
            .map_err(|e| format!("{}: {e}", self.device))?;
        image.map(|im| (t_s, im))
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        let mut kind = V4L2_BUF_TYPE_VIDEO_CAPTURE as i32;
        // SAFETY: stops the stream (harmless if it never started), unmaps what was mapped and
        // closes the fd this struct owns.
        unsafe {
            let _ = xioctl(self.fd, VIDIOC_STREAMOFF, &mut kind, "VIDIOC_STREAMOFF");
            for m in &self.buffers {
                libc::munmap(m.ptr, m.len);
            }
            libc::close(self.fd);
        }
    }
}

// SAFETY: the mappings are owned by this struct alone and only touched through &mut self.
unsafe impl Send for Capture {}

/// A buffer's time (s): the driver's stamp, on CLOCK_MONOTONIC where it says so (all current
/// drivers do), at the exposure's start where it stamps that (V4L2_BUF_FLAG_TSTAMP_SRC_SOE),
/// else at the frame's end: up to one exposure late, a few milliseconds at the speeds kinemes
/// are flown.
fn buffer_time_s(b: &Buffer) -> f64 {
    if b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK != V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC {
        tracing::debug!(
            "camera: a timestamp not on CLOCK_MONOTONIC (flags {:#x})",
            b.flags
        );
    }
    b.timestamp.tv_sec as f64 + b.timestamp.tv_usec as f64 * 1e-6
}

/// The grey image in a frame's bytes: GREY rows as they are, YUYV's luma (every other byte),
/// MJPEG's decoded luma. Rows may be padded to `bytes_per_line`.
pub fn grey_from(
    pixelformat: u32,
    data: &[u8],
    (width, height): (u32, u32),
    bytes_per_line: u32,
) -> Result<GrayImage, String> {
    let per_pixel = match pixelformat {
        PIX_GREY => 1,
        PIX_YUYV => 2,
        PIX_MJPEG => {
            let image = super::jpeg::decode_grey(data)?;
            if (image.width, image.height) != (width, height) {
                return Err(format!(
                    "an MJPEG frame of {}x{} from a {width}x{height} stream",
                    image.width, image.height
                ));
            }
            return Ok(image);
        }
        other => return Err(format!("pixel format {} is not read", fourcc_name(other))),
    };
    let (w, h) = (width as usize, height as usize);
    let stride = (bytes_per_line as usize).max(w * per_pixel);
    if data.len() < stride * (h - 1) + w * per_pixel {
        return Err(format!(
            "a short frame: {} bytes for {width}x{height}",
            data.len()
        ));
    }
    let mut pixels = Vec::with_capacity(w * h);
    for row in data.chunks(stride).take(h) {
        pixels.extend(row[..w * per_pixel].iter().step_by(per_pixel));
    }
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

/// A four-character code as text.
fn fourcc_name(code: u32) -> String {
    code.to_le_bytes().iter().map(|&b| b as char).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The structures' sizes and the ioctl numbers they make, against linux/videodev2.h on a
    /// 64-bit target: a wrong layout would make every ioctl fail with ENOTTY on a real camera.
    #[cfg(all(target_os = "linux", target_pointer_width = "64"))]
    #[test]
    fn layouts_and_ioctl_numbers_are_the_kernels() {
        use std::mem::size_of;
        assert_eq!(size_of::<Capability>(), 104);
        assert_eq!(size_of::<Format>(), 208);
        assert_eq!(size_of::<RequestBuffers>(), 20);
        assert_eq!(size_of::<Buffer>(), 88);
        assert_eq!(VIDIOC_QUERYCAP, 0x8068_5600);
        assert_eq!(VIDIOC_S_FMT, 0xc0d0_5605);
        assert_eq!(VIDIOC_REQBUFS, 0xc014_5608);
        assert_eq!(VIDIOC_QUERYBUF, 0xc058_5609);
        assert_eq!(VIDIOC_QBUF, 0xc058_560f);
        assert_eq!(VIDIOC_DQBUF, 0xc058_5611);
        assert_eq!(VIDIOC_STREAMON, 0x4004_5612);
        assert_eq!(VIDIOC_STREAMOFF, 0x4004_5613);
        assert_eq!(PIX_YUYV, 0x5659_5559);
    }

    #[test]
    fn what_is_not_a_camera_says_so() {
        let missing = Capture::open(Path::new("/dev/video-none-here"), 640, 480)
            .err()
            .unwrap();
        assert!(
            missing.starts_with("cannot open /dev/video-none-here"),
            "{missing}"
        );
        let null = Capture::open(Path::new("/dev/null"), 640, 480)
            .err()
            .unwrap();
        assert!(null.contains("/dev/null is not a V4L2 device"), "{null}");
    }

    #[test]
    fn yuyv_frames_give_their_luma_and_padded_rows_are_cut() {
        // 2x2 YUYV with rows padded to 6 bytes: Y0 U Y1 V pad pad
        let data = [10, 128, 20, 128, 0, 0, 30, 128, 40, 128, 0, 0];
        let g = grey_from(PIX_YUYV, &data, (2, 2), 6).unwrap();
        assert_eq!(g.pixels, vec![10, 20, 30, 40]);
        let grey = grey_from(PIX_GREY, &[1, 2, 9, 3, 4, 9], (2, 2), 3).unwrap();
        assert_eq!(grey.pixels, vec![1, 2, 3, 4]);
        let short = grey_from(PIX_GREY, &[1, 2, 3], (2, 2), 2).unwrap_err();
        assert!(short.contains("short frame"), "{short}");
        assert!(grey_from(fourcc(b"NV12"), &data, (2, 2), 4)
            .unwrap_err()
            .contains("NV12"));
    }

    #[test]
    fn mjpeg_frames_give_their_luma_and_a_wrong_or_broken_one_is_refused() {
        let frame = crate::camera::jpeg::tests::test_frame(64, 32);
        let mjpeg = crate::camera::jpeg::tests::uvc_mjpeg(&frame, 90);
        let g = grey_from(PIX_MJPEG, &mjpeg, (64, 32), 0).unwrap();
        assert_eq!((g.width, g.height), (64, 32));
        let diff = g
            .pixels
            .iter()
            .zip(&frame.pixels)
            .map(|(a, b)| a.abs_diff(*b) as u32);
        assert!(diff.max().unwrap() < 40, "the luma is the frame's");
        let size = grey_from(PIX_MJPEG, &mjpeg, (640, 480), 0).unwrap_err();
        assert!(size.contains("64x32 from a 640x480"), "{size}");
        assert!(grey_from(PIX_MJPEG, &[0xFF, 0xD8, 0xFF], (64, 32), 0).is_err());
    }
}
