//! Files replaced whole or not at all: written under a temporary name, synced, renamed.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The temporary name [`write`] uses for `path`'s new contents.
fn temporary(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}

/// Whether a file name is one of [`write`]'s temporaries (`.NAME.tmp`).
fn is_temporary(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

/// Removes the temporaries in `dir` that a killed writer left (call it while no one else
/// writes there).
pub fn remove_temporaries(dir: &Path) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if is_temporary(&entry.file_name().to_string_lossy()) {
            std::fs::remove_file(entry.path())?;
        }
    }
    Ok(())
}

/// Writes `bytes` to `path` (creating its directory) so that a crash leaves either the
/// old file or the new one, never half of one.
pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_with(path, Survives::PowerLoss, |file| file.write_all(bytes))
}

/// What a file written by [`write_with`] survives besides a killed writer (which always
/// leaves the old file or the new one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Survives {
    /// The machine losing power too: synced to the disk before it replaces the old file.
    /// Records: journals, session files, manifests, calibrations, stimuli.
    PowerLoss,
    /// Only a killed writer: left to the kernel to write back (on a machine that loses
    /// power in the next seconds it may be lost). Results a command makes again from the
    /// same inputs (`accom solve`'s arrays), where syncing 50 MB would cost more than
    /// the work.
    KilledWriter,
}

/// [`write()`] for contents made as they are written (a large array encoded a band at a
/// time rather than held whole in memory a second time): `fill` writes them into the
/// temporary file; an error from it leaves `path` as it was.
pub fn write_with(
    path: &Path,
    survives: Survives,
    fill: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> std::io::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    let tmp = temporary(path);
    let mut file = std::fs::File::create(&tmp)?;
    let filled = fill(&mut file).and_then(|()| match survives {
        Survives::PowerLoss => file.sync_all(),
        Survives::KilledWriter => Ok(()),
    });
    if let Err(e) = filled {
        drop(file);
        // A temporary left behind would be removed by the next `remove_temporaries`.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path)
}
