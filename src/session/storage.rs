//! The disk a session needs, checked before it starts or resumes: recorded frames are
//! most of it (a stored 640×480 PNG is 307,768 bytes; 12 GB for the 252-trial study).
//!
//! A frame is counted at the size of a stored (uncompressed-deflate) PNG, which is exact for
//! `frame_compression = "none"` and a bound for `"fast"` (deflate never grows data by more
//! than its stored form). Session time is the trials' time plus a quarter for breaks and
//! re-run trials. A shortfall is refused with the numbers, before anything is created.

use std::path::{Path, PathBuf};

use super::error::SessionError;
use crate::hardware::camera::live::PixelLayout;
use crate::hardware::rig::{CameraSettings, CameraSource};

/// Breaks and re-run trials, on top of the trials' own time.
const TIME_MARGIN: f64 = 1.25;
/// A capture device with no size in the rig file is counted at NTSC's 720×480, the largest
/// an autorefractor's analog video gives.
const ASSUMED_DEVICE_SIZE: (usize, usize) = (720, 480);
/// The frame index's row per frame, and the journal, tables and derived files besides.
const INDEX_BYTES_PER_FRAME: u64 = 64;
const FIXED_BYTES: u64 = 64 << 20;

/// What a session will write.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiskNeed {
    pub frames: u64,
    pub bytes_per_frame: u64,
    pub bytes: u64,
    /// The frame size the estimate used, and whether it was assumed (no size in the rig).
    pub frame_px: (usize, usize),
    pub assumed_size: bool,
}

/// Bytes of a stored PNG of a `width × height` grey frame with `bytes_per_pixel` samples:
/// one filter byte per row, 5 bytes per 65,535-byte stored deflate block, and the PNG and
/// zlib framing (signature, IHDR, one IDAT, IEND, zlib header and checksum).
fn stored_png_bytes(width: usize, height: usize, bytes_per_pixel: usize) -> u64 {
    let raw = (height * (1 + width * bytes_per_pixel)) as u64;
    raw + 5 * raw.div_ceil(65_535).max(1) + 8 + 25 + 12 + 12 + 6
}

/// What `camera` records over `trial_time_s` of trials.
pub fn need(camera: &CameraSettings, trial_time_s: f64) -> DiskNeed {
    let (frame_px, bytes_per_pixel, assumed_size) = match &camera.source {
        CameraSource::Simulated { instrument, .. } => {
            ((instrument.width, instrument.height), 1, false)
        }
        CameraSource::Device { request, .. } => {
            let depth = if request.layout == Some(PixelLayout::Y16) {
                2
            } else {
                1
            };
            match (request.width_px, request.height_px) {
                (Some(w), Some(h)) => ((w, h), depth, false),
                _ => (ASSUMED_DEVICE_SIZE, depth, true),
            }
        }
        CameraSource::Clip { dir } => match first_frame_size(dir) {
            Some(size) => (size, 2, false),
            None => (ASSUMED_DEVICE_SIZE, 2, true),
        },
    };
    let frames = (camera.fps * trial_time_s * TIME_MARGIN).ceil() as u64;
    let bytes_per_frame = stored_png_bytes(frame_px.0, frame_px.1, bytes_per_pixel);
    DiskNeed {
        frames,
        bytes_per_frame,
        bytes: frames * (bytes_per_frame + INDEX_BYTES_PER_FRAME) + FIXED_BYTES,
        frame_px,
        assumed_size,
    }
}

/// The size of the first image of a clip (a clip may be 16-bit, so it is counted so).
fn first_frame_size(dir: &Path) -> Option<(usize, usize)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| image::ImageFormat::from_path(p).is_ok())
        .collect();
    files.sort();
    let (w, h) = image::image_dimensions(files.first()?).ok()?;
    Some((w as usize, h as usize))
}

/// Bytes free to an unprivileged writer on the file system that holds `path` (or its
/// nearest existing ancestor: the session's folder does not exist yet).
pub fn available_bytes(path: &Path) -> std::io::Result<u64> {
    let mut at = path;
    while !at.exists() {
        at = at.parent().unwrap_or(Path::new("."));
        if at.as_os_str().is_empty() {
            at = Path::new(".");
        }
    }
    let c_path = std::ffi::CString::new(at.as_os_str().as_encoded_bytes())
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let mut stats: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: a NUL-terminated path and a statvfs the call fills in.
    if unsafe { libc::statvfs(c_path.as_ptr(), &mut stats) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(stats.f_bavail as u64 * stats.f_frsize as u64)
}

/// Refuses a session that `available` bytes under `out` cannot hold.
pub fn check(need: &DiskNeed, available: u64, out: &Path) -> Result<(), SessionError> {
    if need.bytes <= available {
        return Ok(());
    }
    let gb = |b: u64| b as f64 / 1e9;
    let (w, h) = need.frame_px;
    Err(SessionError::NoDisk {
        out: out.to_path_buf(),
        message: format!(
            "needs about {:.2} GB ({} frames of {w}×{h}{} at up to {} bytes each, with {:.0} % \
             margin for breaks and re-runs) and {:.2} GB are free",
            gb(need.bytes),
            need.frames,
            if need.assumed_size {
                " (assumed: give camera.width_px and camera.height_px)"
            } else {
                ""
            },
            need.bytes_per_frame,
            (TIME_MARGIN - 1.0) * 100.0,
            gb(available)
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::camera::recorder::{FrameCompression, encode_png};
    use crate::hardware::camera::{GrayFrame, Pixels};

    #[test]
    fn the_stored_png_size_is_what_the_recorder_writes() {
        for (w, h) in [(640, 480), (720, 480), (17, 3), (1920, 1080)] {
            let frame = GrayFrame {
                width: w,
                height: h,
                pixels: Pixels::U8((0..w * h).map(|i| (i * 7 % 251) as u8).collect()),
            };
            let png = encode_png(&frame, FrameCompression::Stored).unwrap();
            assert_eq!(png.len() as u64, stored_png_bytes(w, h, 1), "{w}×{h}");
            let fast = encode_png(&frame, FrameCompression::Fast).unwrap();
            assert!(
                fast.len() as u64 <= stored_png_bytes(w, h, 1),
                "{w}×{h} fast"
            );
        }
        // The size measured on the demo's recorded frames.
        assert_eq!(stored_png_bytes(640, 480, 1), 307_768);
    }

    #[test]
    fn a_shortfall_is_refused_with_the_numbers() {
        let need = DiskNeed {
            frames: 1000,
            bytes_per_frame: 307_768,
            bytes: 400_000_000,
            frame_px: (640, 480),
            assumed_size: false,
        };
        assert!(check(&need, 400_000_000, Path::new("out")).is_ok());
        let err = check(&need, 100_000_000, Path::new("out"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("0.40 GB")
                && err.contains("0.10 GB are free")
                && err.contains("1000 frames"),
            "{err}"
        );
    }

    #[test]
    fn free_space_is_found_for_a_folder_that_does_not_exist_yet() {
        let dir = tempfile::tempdir().unwrap();
        let free = available_bytes(&dir.path().join("sessions/s1")).unwrap();
        assert!(free > 0);
    }
}
