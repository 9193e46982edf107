//! Frame sources for the autorefractor's video: image directories, video files through
//! ffmpeg, live V4L2 capture (feature `v4l2`), and the recorder that writes a session's
//! `frames/` directory.
//!
//! Recorded frames are read by index ([`image_dir::ImageDir`], [`video::VideoFile`]); a
//! live camera is the one frame trait, [`live::Grabber`], run by the capture loop
//! ([`capture`]). Every [`Frame`] has a sequence number and a capture time, so gaps in
//! the sequence are counted as dropped frames.

pub mod archive;
pub mod capture;
pub mod image_dir;
pub mod live;
pub mod recorder;
#[cfg(feature = "v4l2")]
pub mod v4l2;
pub mod video;

use std::path::PathBuf;

/// A grey image as captured: 8 or 16 bits per pixel, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayFrame {
    pub width: usize,
    pub height: usize,
    pub pixels: Pixels,
}

/// The samples of a [`GrayFrame`], at the depth they were captured with.
#[derive(Debug, Clone, PartialEq)]
pub enum Pixels {
    U8(Vec<u8>),
    U16(Vec<u16>),
}

impl GrayFrame {
    /// Intensities on a 0..1 scale (full scale of the bit depth), row-major.
    pub fn to_unit_f32(&self) -> Vec<f32> {
        match &self.pixels {
            Pixels::U8(p) => p.iter().map(|v| f32::from(*v) / 255.0).collect(),
            Pixels::U16(p) => p.iter().map(|v| f32::from(*v) / 65535.0).collect(),
        }
    }

    /// An 8-bit frame from 0..1 intensities (clipped, rounded).
    pub fn from_unit_f32(width: usize, height: usize, unit: &[f32]) -> Self {
        assert_eq!(unit.len(), width * height, "frame size mismatch");
        GrayFrame {
            width,
            height,
            pixels: Pixels::U8(
                unit.iter()
                    .map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as i32 as u8)
                    .collect(),
            ),
        }
    }
}

/// One captured frame: its place in the capture sequence and its time on the session clock.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Counts every frame the device produced, so a gap means frames were dropped.
    pub sequence: u64,
    /// Capture time on the session's monotonic clock, in ns.
    pub t_ns: u64,
    pub image: GrayFrame,
}

/// What went wrong with frame files, indexes or video import.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}; check the disk space and permissions", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a readable image ({problem}); re-export the frame as PNG, PGM or TIFF", path.display())]
    Decode { path: PathBuf, problem: String },
    #[error("{}: no frames (PNG, PGM or TIFF files) in this directory", path.display())]
    Empty { path: PathBuf },
    #[error("{}:{line}: {problem}", path.display())]
    Index {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error(
        "{}: a frame file with no row in {} (a stray copy?); move it out of the frames \
         directory",
        path.display(),
        index.display()
    )]
    Unindexed { path: PathBuf, index: PathBuf },
    #[error(
        "{program} is not on PATH; install ffmpeg (Debian: apt-get install ffmpeg) or convert \
         the video to a directory of PNG frames"
    )]
    FfmpegMissing { program: &'static str },
    #[error("{}: {problem}", path.display())]
    Video { path: PathBuf, problem: String },
}
