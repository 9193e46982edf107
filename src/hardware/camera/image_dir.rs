//! A directory of frame images (DESIGN §6): PNG, PGM or TIFF, 8- or 16-bit grey, sorted by
//! name; `frame` is the 0-based position in that order. Capture times come from
//! `timestamps.csv` (`frame,t_s`, more columns allowed), from the recorder's file names,
//! or from a frame rate.

use std::path::{Path, PathBuf};

use super::recorder::parse_recorder_name;
use super::{Frame, FrameError, FrameSource, GrayFrame, Pixels};
use crate::hardware::DeviceError;

pub const TIMESTAMPS_FILE: &str = "timestamps.csv";

/// One frame file and its capture time.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameEntry {
    pub path: PathBuf,
    pub t_s: f64,
    /// The device's sequence number when known (recorded sessions), else the position.
    pub sequence: u64,
}

/// Frame files of one directory, in name order, readable in any order.
#[derive(Debug, Clone)]
pub struct ImageDir {
    dir: PathBuf,
    entries: Vec<FrameEntry>,
    next: usize,
}

fn is_frame_file(path: &Path) -> bool {
    let hidden = path
        .file_name()
        .and_then(|n| n.to_str())
        .is_none_or(|n| n.starts_with('.'));
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    !hidden && matches!(ext.as_deref(), Some("png" | "pgm" | "tif" | "tiff"))
}

/// The frame files of `dir`, sorted by name.
pub fn list_frame_files(dir: &Path) -> Result<Vec<PathBuf>, FrameError> {
    let read = |source| FrameError::Read {
        path: dir.to_path_buf(),
        source,
    };
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(read)? {
        let path = entry.map_err(read)?.path();
        if path.is_file() && is_frame_file(&path) {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// Rows of a `timestamps.csv`: `t_s` by position. A last line without its newline (the
/// recorder was killed while writing it) is ignored.
pub fn read_timestamps(path: &Path) -> Result<Vec<f64>, FrameError> {
    let text = std::fs::read_to_string(path).map_err(|source| FrameError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let index_error = |line: usize, problem: String| FrameError::Index {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let complete = match text.rfind('\n') {
        Some(end) => &text[..end],
        None => "",
    };
    let mut lines = complete.lines().enumerate();
    let header: Vec<&str> = match lines.next() {
        Some((_, h)) => h.split(',').map(str::trim).collect(),
        None => return Ok(Vec::new()),
    };
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| index_error(1, format!("missing column `{name}` (need `frame,t_s`)")))
    };
    let (frame_col, t_col) = (column("frame")?, column("t_s")?);
    let mut times = Vec::new();
    for (i, line) in lines {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |col: usize, name: &str| {
            fields
                .get(col)
                .ok_or_else(|| index_error(line_no, format!("no `{name}` value")))
        };
        let frame: usize = get(frame_col, "frame")?
            .parse()
            .map_err(|_| index_error(line_no, "`frame` is not a whole number".into()))?;
        if frame != times.len() {
            return Err(index_error(
                line_no,
                format!("frame {frame} where frame {} was expected", times.len()),
            ));
        }
        let t_s: f64 = get(t_col, "t_s")?
            .parse()
            .map_err(|_| index_error(line_no, "`t_s` is not a number".into()))?;
        if !t_s.is_finite() {
            return Err(index_error(line_no, "`t_s` is not finite".into()));
        }
        times.push(t_s);
    }
    Ok(times)
}

impl ImageDir {
    /// Lists the frames of `dir`. Times come from `timestamps.csv` when present (frames the
    /// recorder wrote after the last complete row take their time from their names), else
    /// from the recorder's file names, else from `fps`.
    pub fn open(dir: &Path, fps: Option<f64>) -> Result<Self, FrameError> {
        let files = list_frame_files(dir)?;
        if files.is_empty() {
            return Err(FrameError::Empty {
                path: dir.to_path_buf(),
            });
        }
        let from_names: Vec<Option<(u64, u64)>> = files
            .iter()
            .map(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .and_then(parse_recorder_name)
            })
            .collect();
        let index_path = dir.join(TIMESTAMPS_FILE);
        let listed = if index_path.exists() && fps.is_none() {
            read_timestamps(&index_path)?
        } else {
            Vec::new()
        };
        if listed.len() > files.len() {
            return Err(FrameError::Index {
                path: index_path,
                line: files.len() + 2,
                problem: format!(
                    "{} rows but only {} frame files: frames are missing from the directory",
                    listed.len(),
                    files.len()
                ),
            });
        }
        let mut entries = Vec::with_capacity(files.len());
        for (i, path) in files.into_iter().enumerate() {
            let named = from_names[i];
            let sequence = named.map_or(i as u64, |(seq, _)| seq);
            let t_s = if let Some(t) = listed.get(i) {
                *t
            } else if let Some(f) = fps {
                i as f64 / f
            } else if let Some((_, t_ns)) = named {
                t_ns as f64 * 1e-9
            } else {
                let problem = if listed.is_empty() {
                    format!(
                        "no {TIMESTAMPS_FILE} and the file names carry no times; \
                         pass --fps F (t_s = frame / F)"
                    )
                } else {
                    format!(
                        "{TIMESTAMPS_FILE} has {} rows for {} frames; add the missing rows or \
                         pass --fps F",
                        listed.len(),
                        from_names.len()
                    )
                };
                return Err(FrameError::Index {
                    path: index_path,
                    line: listed.len() + 2,
                    problem,
                });
            };
            entries.push(FrameEntry {
                path,
                t_s,
                sequence,
            });
        }
        Ok(ImageDir {
            dir: dir.to_path_buf(),
            entries,
            next: 0,
        })
    }

    pub fn entries(&self) -> &[FrameEntry] {
        &self.entries
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Reads frame `index` (its position in name order).
    pub fn load(&self, index: usize) -> Result<GrayFrame, FrameError> {
        load_gray(&self.entries[index].path)
    }
}

/// Reads one grey image (PNG, PGM or TIFF, 8 or 16 bits); colour images are converted to
/// their luma.
pub fn load_gray(path: &Path) -> Result<GrayFrame, FrameError> {
    let decode = |problem: String| FrameError::Decode {
        path: path.to_path_buf(),
        problem,
    };
    let reader = image::ImageReader::open(path)
        .map_err(|source| FrameError::Read {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|e| decode(e.to_string()))?;
    let img = reader.decode().map_err(|e| decode(e.to_string()))?;
    let (width, height) = (img.width() as usize, img.height() as usize);
    if width == 0 || height == 0 {
        return Err(decode("the image is empty".into()));
    }
    let pixels = match img {
        image::DynamicImage::ImageLuma8(g) => Pixels::U8(g.into_raw()),
        image::DynamicImage::ImageLuma16(g) => Pixels::U16(g.into_raw()),
        other if other.color().bytes_per_pixel() / other.color().channel_count() > 1 => {
            Pixels::U16(other.to_luma16().into_raw())
        }
        other => Pixels::U8(other.to_luma8().into_raw()),
    };
    Ok(GrayFrame {
        width,
        height,
        pixels,
    })
}

impl FrameSource for ImageDir {
    fn next_frame(&mut self) -> Result<Option<Frame>, DeviceError> {
        let Some(entry) = self.entries.get(self.next) else {
            return Ok(None);
        };
        let index = self.next;
        self.next += 1;
        let image = self.load(index).map_err(|e| DeviceError::Protocol {
            device: format!("frames {}", self.dir.display()),
            attempted: format!("read frame {index}"),
            problem: e.to_string(),
        })?;
        Ok(Some(Frame {
            sequence: entry.sequence,
            t_ns: (entry.t_s.max(0.0) * 1e9).round() as u64,
            image,
        }))
    }
}
