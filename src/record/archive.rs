//! A whole session's frames packed into one file (`SESSION/frames.tiff`, the format in
//! `hardware::camera::archive`), checked page by page against the frame files, and the
//! files removed only when asked and only after every page matched its file.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::RecordError;
use super::integrity::{Incomplete, check_session};
use super::schedule::read_csv;
use super::session_dir::SessionDir;
use super::store::SessionInfo;
use crate::hardware::camera::archive::{FrameArchive, archive_path, write_archive};
use crate::hardware::camera::image_dir::ImageDir;
use crate::hardware::camera::{FrameError, Pixels};

/// What [`archive_session`] is doing, for a progress bar: (stage, done, of).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArchiveStage {
    Packing,
    Verifying,
    Removing,
}

/// What an archive run did.
#[derive(Debug, Clone, PartialEq)]
pub struct ArchiveReport {
    pub archive: PathBuf,
    pub frames: usize,
    /// Whether the archive was written now (false: one that already held every frame in
    /// the index's order was kept).
    pub packed: bool,
    /// The frame files on disk before removal, and their bytes.
    pub files: usize,
    pub files_bytes: u64,
    pub archive_bytes: u64,
    /// Pages decoded and found equal to their file (or, for a frame whose file is already
    /// gone, decoded).
    pub verified: usize,
    /// Frame files removed.
    pub removed: usize,
}

const HINT: &str = "archive a whole session only: resume it with `accom run --resume`, or \
                    keep its frames as files";

fn name_of(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Packs the frames of the whole session `dir` into `frames.tiff` (unless an archive there
/// already holds them all, in order), verifies every page against its frame file, and with
/// `remove_files` removes the files then. The caller holds the session's lock.
pub fn archive_session(
    dir: &SessionDir,
    remove_files: bool,
    progress: &(dyn Fn(ArchiveStage, usize, usize) + Sync),
) -> Result<ArchiveReport, RecordError> {
    SessionInfo::load(dir)?;
    let schedule = read_csv(&dir.schedule_csv())?;
    let (_, problems) = check_session(dir, schedule.len())?;
    if !problems.is_empty() {
        return Err(Incomplete {
            dir: dir.root().to_path_buf(),
            problems,
            hint: HINT.into(),
        }
        .into());
    }
    let frames_dir = dir.frames();
    let frames = ImageDir::open(&frames_dir, None)?;
    let n = frames.len();
    let names: Vec<String> = frames.entries().iter().map(|e| name_of(&e.path)).collect();
    let on_disk: Vec<bool> = (0..n).map(|i| !frames.archived(i)).collect();
    let files_bytes = frames
        .entries()
        .iter()
        .zip(&on_disk)
        .filter(|(_, d)| **d)
        .map(|(e, _)| std::fs::metadata(&e.path).map_or(0, |m| m.len()))
        .sum();
    let path = archive_path(&frames_dir);
    let pack = || -> Result<(), RecordError> {
        let first = frames.load(0)?;
        let sample_bytes = match first.pixels {
            Pixels::U8(_) => 1,
            Pixels::U16(_) => 2,
        };
        write_archive(
            &path,
            &names,
            (first.width * first.height * sample_bytes * n) as u64,
            &|i| frames.load(i),
            &|done| progress(ArchiveStage::Packing, done, n),
        )?;
        Ok(())
    };
    let verify = || -> Result<(), FrameError> {
        let archive = FrameArchive::open(&path)?.ok_or_else(|| FrameError::Decode {
            path: path.clone(),
            problem: "not an accom frame archive".into(),
        })?;
        if archive.names() != names.as_slice() {
            return Err(FrameError::Decode {
                path: path.clone(),
                problem: format!(
                    "{} pages for {n} frames, or not in the index's order",
                    archive.names().len()
                ),
            });
        }
        let done = std::sync::atomic::AtomicUsize::new(0);
        let mismatches: Vec<&String> = (0..n)
            .into_par_iter()
            .filter(|&i| {
                let page = archive.load(i);
                let same = match (&page, on_disk[i]) {
                    (Ok(page), true) => frames.load(i).is_ok_and(|file| file == *page),
                    (Ok(_), false) => true,
                    (Err(_), _) => false,
                };
                let count = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(ArchiveStage::Verifying, count, n);
                !same
            })
            .map(|i| &names[i])
            .collect();
        match mismatches.first() {
            None => Ok(()),
            Some(first) => Err(FrameError::Decode {
                path: path.clone(),
                problem: format!(
                    "{} pages differ from their frame files or do not decode (first: {first}); \
                     no frame file was removed",
                    mismatches.len()
                ),
            }),
        }
    };
    // An archive already there is kept when it holds every frame and each page checks
    // out; one from an interrupted or damaged run is packed again while the files are
    // still there.
    let kept = path.is_file() && verify().is_ok();
    if !kept {
        pack()?;
        verify()?;
    }
    let files = on_disk.iter().filter(|d| **d).count();
    let mut removed = 0;
    if remove_files {
        for (entry, _) in frames.entries().iter().zip(&on_disk).filter(|(_, d)| **d) {
            std::fs::remove_file(&entry.path).map_err(|source| RecordError::Io {
                path: entry.path.clone(),
                source,
            })?;
            removed += 1;
            progress(ArchiveStage::Removing, removed, files);
        }
    }
    let archive_bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
    Ok(ArchiveReport {
        archive: path,
        frames: n,
        packed: !kept,
        files,
        files_bytes,
        archive_bytes,
        verified: n,
        removed,
    })
}
