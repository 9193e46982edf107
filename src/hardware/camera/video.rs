//! Video files through an `ffmpeg` subprocess: `ffprobe` gives the size and frame rate,
//! `ffmpeg` decodes to raw 8-bit grey frames on a pipe. Nothing is linked, so the build
//! needs no codec libraries; without ffmpeg on PATH the error says what to install.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};

use super::{FrameError, GrayFrame, Pixels};

/// A video being decoded, frame by frame.
pub struct VideoFile {
    path: PathBuf,
    child: Child,
    stdout: ChildStdout,
    pub width: usize,
    pub height: usize,
    pub fps: f64,
    next: u64,
}

fn run_probe(path: &Path) -> Result<(usize, usize, f64), FrameError> {
    let output = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=width,height,r_frame_rate",
            "-of",
            "default=noprint_wrappers=1",
        ])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => FrameError::FfmpegMissing { program: "ffprobe" },
            _ => FrameError::Read {
                path: path.to_path_buf(),
                source: e,
            },
        })?;
    let video_error = |problem: String| FrameError::Video {
        path: path.to_path_buf(),
        problem,
    };
    if !output.status.success() {
        return Err(video_error(format!(
            "ffprobe failed: {}",
            String::from_utf8_lossy(&output.stderr).trim()
        )));
    }
    let text = String::from_utf8_lossy(&output.stdout);
    let value = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key)?.strip_prefix('='))
            .map(str::trim)
            .ok_or_else(|| video_error(format!("ffprobe reported no `{key}`: is it a video?")))
    };
    let width: usize = value("width")?
        .parse()
        .map_err(|_| video_error("ffprobe width is not a number".into()))?;
    let height: usize = value("height")?
        .parse()
        .map_err(|_| video_error("ffprobe height is not a number".into()))?;
    let rate = value("r_frame_rate")?;
    let fps = match rate.split_once('/') {
        Some((n, d)) => n
            .parse::<f64>()
            .ok()
            .zip(d.parse::<f64>().ok())
            .map(|(n, d)| n / d),
        None => rate.parse().ok(),
    }
    .filter(|f| f.is_finite() && *f > 0.0)
    .ok_or_else(|| video_error(format!("frame rate `{rate}` is not usable; pass --fps")))?;
    if width == 0 || height == 0 {
        return Err(video_error("the video has no picture".into()));
    }
    Ok((width, height, fps))
}

impl VideoFile {
    /// Starts decoding `path`. `fps` overrides the container's frame rate for the times.
    pub fn open(path: &Path, fps: Option<f64>) -> Result<Self, FrameError> {
        if !path.is_file() {
            return Err(FrameError::Read {
                path: path.to_path_buf(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such video file"),
            });
        }
        let (width, height, probed_fps) = run_probe(path)?;
        let mut child = Command::new("ffmpeg")
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(path)
            .args(["-f", "rawvideo", "-pix_fmt", "gray", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => FrameError::FfmpegMissing { program: "ffmpeg" },
                _ => FrameError::Read {
                    path: path.to_path_buf(),
                    source: e,
                },
            })?;
        let stdout = child.stdout.take().expect("stdout was piped");
        Ok(VideoFile {
            path: path.to_path_buf(),
            child,
            stdout,
            width,
            height,
            fps: fps.unwrap_or(probed_fps),
            next: 0,
        })
    }

    /// The next decoded frame and its time `frame / fps`, or `None` at the end. A frame cut
    /// short by the end of the stream is reported, not returned.
    pub fn read_frame(&mut self) -> Result<Option<(f64, GrayFrame)>, FrameError> {
        let mut buf = vec![0u8; self.width * self.height];
        let mut filled = 0;
        while filled < buf.len() {
            match self.stdout.read(&mut buf[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(FrameError::Read {
                        path: self.path.clone(),
                        source,
                    });
                }
            }
        }
        if filled == 0 {
            let status = self.child.wait().map_err(|source| FrameError::Read {
                path: self.path.clone(),
                source,
            })?;
            if !status.success() && self.next == 0 {
                return Err(FrameError::Video {
                    path: self.path.clone(),
                    problem: format!("ffmpeg could not decode it ({status})"),
                });
            }
            return Ok(None);
        }
        if filled < buf.len() {
            return Err(FrameError::Video {
                path: self.path.clone(),
                problem: format!(
                    "frame {} is truncated ({filled} of {} bytes)",
                    self.next,
                    buf.len()
                ),
            });
        }
        let t_s = self.next as f64 / self.fps;
        self.next += 1;
        Ok(Some((
            t_s,
            GrayFrame {
                width: self.width,
                height: self.height,
                pixels: Pixels::U8(buf),
            },
        )))
    }
}

impl Drop for VideoFile {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
