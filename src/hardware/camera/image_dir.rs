//! A directory of frame images (docs/design.md §6): PNG, PGM or TIFF, 8- or 16-bit grey, sorted by
//! name; `frame` is the 0-based position in that order. Capture times come from
//! `timestamps.csv` (`frame,t_s`, more columns allowed), from the recorder's file names,
//! or from a frame rate. Frames packed into the directory's archive (`DIR.tiff`, see
//! [`super::archive`]) whose files were removed are listed and read as if still there.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::archive::{FrameArchive, archive_path};
use super::{FrameError, GrayFrame, Pixels};

pub const TIMESTAMPS_FILE: &str = "timestamps.csv";

/// The recorder's file name for a frame.
pub fn recorder_file_name(sequence: u64, t_ns: u64) -> String {
    format!("{sequence:09}_{t_ns:016}.png")
}

/// `(sequence, t_ns)` from a recorder file name, or `None` for any other name.
pub fn parse_recorder_name(name: &str) -> Option<(u64, u64)> {
    let stem = name.strip_suffix(".png")?;
    let (seq, t) = stem.split_once('_')?;
    if seq.len() != 9 || t.len() != 16 {
        return None;
    }
    Some((seq.parse().ok()?, t.parse().ok()?))
}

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
    entries: Vec<FrameEntry>,
    /// Per entry, its page in `archive` when its file is not on disk.
    pages: Vec<Option<usize>>,
    archive: Option<Arc<FrameArchive>>,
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

/// The frames of a directory: its frame files and, for frames packed into its archive
/// whose files are gone, their would-be paths and pages.
struct Listing {
    /// Sorted by name.
    files: Vec<PathBuf>,
    archive: Option<Arc<FrameArchive>>,
    pages: HashMap<String, usize>,
}

fn listing(dir: &Path) -> Result<Listing, FrameError> {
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
    let mut pages = HashMap::new();
    let packed = archive_path(dir);
    let archive = match packed.is_file() {
        true => FrameArchive::open(&packed)?.map(Arc::new),
        false => None,
    };
    if let Some(archive) = &archive {
        let on_disk: HashSet<&std::ffi::OsStr> =
            files.iter().filter_map(|p| p.file_name()).collect();
        let mut missing = Vec::new();
        for (page, name) in archive.names().iter().enumerate() {
            if !on_disk.contains(std::ffi::OsStr::new(name)) {
                pages.insert(name.clone(), page);
                missing.push(dir.join(name));
            }
        }
        files.extend(missing);
    }
    files.sort();
    Ok(Listing {
        files,
        archive,
        pages,
    })
}

/// The frames of `dir` by path, sorted by name: its frame files, and the frames of its
/// archive whose files were removed after packing.
pub fn list_frame_files(dir: &Path) -> Result<Vec<PathBuf>, FrameError> {
    Ok(listing(dir)?.files)
}

/// One row of a `timestamps.csv`: the frame's position and time, and, in directories the
/// recorder wrote, its sequence number and file name.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct IndexRow {
    pub frame: usize,
    pub t_s: f64,
    #[serde(default)]
    pub sequence: Option<u64>,
    #[serde(default)]
    pub file: Option<String>,
    /// The row's line in the file (the header is line 1).
    #[serde(skip)]
    pub line: usize,
}

/// The rows of a `timestamps.csv`, in order, checked: frames numbered 0, 1, 2, … and
/// finite times. A last line without its newline (the recorder was killed while writing
/// it) is ignored.
pub fn read_index(path: &Path) -> Result<Vec<IndexRow>, FrameError> {
    let text = crate::base::input_file::read_text(path, crate::base::input_file::TABLE_CAP_BYTES)
        .map_err(|e| FrameError::Index {
        path: path.to_path_buf(),
        line: 0,
        problem: e.to_string(),
    })?;
    let index_error = |line: usize, problem: String| FrameError::Index {
        path: path.to_path_buf(),
        line,
        problem,
    };
    let rows = crate::base::table::read_rows::<IndexRow>(
        path,
        crate::base::table::complete_lines(&text),
        &["frame", "t_s"],
    )
    .map_err(|e| index_error(e.line, e.problem))?;
    let mut out = Vec::with_capacity(rows.len());
    for crate::base::table::Row { line, mut value } in rows {
        if value.frame != out.len() {
            return Err(index_error(
                line,
                format!(
                    "frame {} where frame {} was expected",
                    value.frame,
                    out.len()
                ),
            ));
        }
        if !value.t_s.is_finite() {
            return Err(index_error(line, "`t_s` is not finite".into()));
        }
        value.line = line;
        out.push(value);
    }
    Ok(out)
}

/// The times of a `timestamps.csv` by position (see [`read_index`]).
pub fn read_timestamps(path: &Path) -> Result<Vec<f64>, FrameError> {
    Ok(read_index(path)?.into_iter().map(|r| r.t_s).collect())
}

impl ImageDir {
    /// Lists the frames of `dir`. Times come from `timestamps.csv` when present (frames the
    /// recorder wrote after the last complete row take their time from their names), else
    /// from the recorder's file names, else from `fps`.
    pub fn open(dir: &Path, fps: Option<f64>) -> Result<Self, FrameError> {
        let Listing {
            files,
            archive,
            pages,
        } = listing(dir)?;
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
        let rows = if index_path.exists() && fps.is_none() {
            read_index(&index_path)?
        } else {
            Vec::new()
        };
        let entries = if !rows.is_empty() && rows.iter().all(|r| r.file.is_some()) {
            by_name(&index_path, &rows, files, &from_names)?
        } else {
            by_position(&index_path, &rows, files, &from_names, fps)?
        };
        let pages = entries
            .iter()
            .map(|e| {
                let name = e.path.file_name()?.to_str()?;
                pages.get(name).copied()
            })
            .collect();
        Ok(ImageDir {
            entries,
            pages,
            archive,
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

    /// Reads frame `index` (its position in name order), from its file or its page.
    pub fn load(&self, index: usize) -> Result<GrayFrame, FrameError> {
        match (self.pages[index], &self.archive) {
            (Some(page), Some(archive)) => archive.load(page),
            _ => load_gray(&self.entries[index].path),
        }
    }

    /// Whether frame `index` is read from the archive (its file was removed).
    pub fn archived(&self, index: usize) -> bool {
        self.pages[index].is_some()
    }
}

/// Reads one grey image (PNG, PGM or TIFF, 8 or 16 bits); colour images are converted to
/// their luma.
pub fn load_gray(path: &Path) -> Result<GrayFrame, FrameError> {
    let decode = |problem: String| FrameError::Decode {
        path: path.to_path_buf(),
        problem,
    };
    let reader =
        crate::base::input_file::image_reader(path).map_err(|source| FrameError::Read {
            path: path.to_path_buf(),
            source,
        })?;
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

/// Entries of an index that names each frame's file (the recorder's): a row whose file is
/// missing, or a file without a row (other than frames the recorder wrote after its last
/// row, which take their time from their names), is an error naming it.
fn by_name(
    index_path: &Path,
    rows: &[IndexRow],
    files: Vec<PathBuf>,
    from_names: &[Option<(u64, u64)>],
) -> Result<Vec<FrameEntry>, FrameError> {
    let position: std::collections::HashMap<&str, usize> = files
        .iter()
        .enumerate()
        .filter_map(|(i, p)| Some((p.file_name()?.to_str()?, i)))
        .collect();
    let mut listed = vec![false; files.len()];
    let mut entries = Vec::with_capacity(files.len());
    for row in rows {
        let name = row.file.as_deref().unwrap_or_default();
        let Some(&i) = position.get(name) else {
            return Err(FrameError::Index {
                path: index_path.to_path_buf(),
                line: row.line,
                problem: format!(
                    "names {name:?}, which is not in the directory (a frame file was removed \
                     or renamed)"
                ),
            });
        };
        if std::mem::replace(&mut listed[i], true) {
            return Err(FrameError::Index {
                path: index_path.to_path_buf(),
                line: row.line,
                problem: format!("names {name:?} a second time"),
            });
        }
        entries.push(FrameEntry {
            path: files[i].clone(),
            t_s: row.t_s,
            sequence: row
                .sequence
                .or(from_names[i].map(|n| n.0))
                .unwrap_or(i as u64),
        });
    }
    let last_sequence = entries.last().map_or(0, |e| e.sequence);
    for (i, path) in files.into_iter().enumerate().filter(|(i, _)| !listed[*i]) {
        match from_names[i] {
            Some((sequence, t_ns)) if sequence > last_sequence => entries.push(FrameEntry {
                path,
                t_s: t_ns as f64 * 1e-9,
                sequence,
            }),
            _ => {
                return Err(FrameError::Unindexed {
                    path,
                    index: index_path.to_path_buf(),
                });
            }
        }
    }
    Ok(entries)
}

/// Entries of an index of times only (`frame,t_s`): row k is the k-th file in name
/// order; files past its end take their time from their names or from `fps`.
fn by_position(
    index_path: &Path,
    rows: &[IndexRow],
    files: Vec<PathBuf>,
    from_names: &[Option<(u64, u64)>],
    fps: Option<f64>,
) -> Result<Vec<FrameEntry>, FrameError> {
    if rows.len() > files.len() {
        return Err(FrameError::Index {
            path: index_path.to_path_buf(),
            line: rows[files.len()].line,
            problem: format!(
                "{} rows but only {} frame files: frames are missing from the directory",
                rows.len(),
                files.len()
            ),
        });
    }
    let mut entries = Vec::with_capacity(files.len());
    for (i, path) in files.into_iter().enumerate() {
        let named = from_names[i];
        let sequence = named.map_or(i as u64, |(seq, _)| seq);
        let t_s = if let Some(row) = rows.get(i) {
            row.t_s
        } else if let Some(f) = fps {
            i as f64 / f
        } else if let Some((_, t_ns)) = named {
            t_ns as f64 * 1e-9
        } else {
            let problem = if rows.is_empty() {
                format!(
                    "no {TIMESTAMPS_FILE} and the file names carry no times; \
                     pass --fps F (t_s = frame / F)"
                )
            } else {
                format!(
                    "{TIMESTAMPS_FILE} has {} rows for {} frames; add the missing rows or \
                     pass --fps F",
                    rows.len(),
                    from_names.len()
                )
            };
            return Err(FrameError::Index {
                path: index_path.to_path_buf(),
                line: rows.len() + 2,
                problem,
            });
        };
        entries.push(FrameEntry {
            path,
            t_s,
            sequence,
        });
    }
    Ok(entries)
}
