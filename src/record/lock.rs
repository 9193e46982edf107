//! One writer per session: an exclusive `flock` on `SESSION/session.lock`, held for as
//! long as the [`SessionLock`] lives. The kernel releases it when the holder exits in any
//! way (kill -9 included), so a stale lock file never blocks a resume; the file's text
//! names the holder (pid, host, start time) for the one refused.
//!
//! A command that only reads a session (extract, export, replay writing to `--out`) also
//! takes the lock, so it never reads a half-written session; on a medium it cannot write
//! (a read-only mount, an archive it has no write permission on) it reads without it:
//! nothing can be writing there, which a shared lock on an existing lock file confirms.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

use super::RecordError;
use super::session_dir::SessionDir;

/// Holds a session's write lock until dropped.
#[derive(Debug)]
pub struct SessionLock {
    _file: File,
    pub path: PathBuf,
}

impl SessionLock {
    /// Takes the session's lock for `what` (the command, for the holder line), or says who
    /// holds it.
    pub fn acquire(dir: &SessionDir, what: &str) -> Result<SessionLock, RecordError> {
        let path = dir.lock_file();
        let io = |source| RecordError::Io {
            path: path.clone(),
            source,
        };
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        try_lock(&mut file, libc::LOCK_EX, dir.root())?.map_err(io)?;
        let (_, started_utc) = super::store::utc_now();
        let line = format!(
            "pid {} on {} since {started_utc}: accom {what}\n",
            std::process::id(),
            super::store::host_name()
        );
        file.set_len(0).map_err(io)?;
        file.rewind().map_err(io)?;
        file.write_all(line.as_bytes()).map_err(io)?;
        file.sync_data().map_err(io)?;
        Ok(SessionLock { _file: file, path })
    }
}

/// Takes `operation` (`LOCK_EX` or `LOCK_SH`) on `file` without waiting: `Err` naming the
/// holder (the file's text) when another process holds it, `Ok(Err)` for any other
/// failure of the call.
fn try_lock(
    file: &mut File,
    operation: libc::c_int,
    dir: &Path,
) -> Result<std::io::Result<()>, RecordError> {
    // SAFETY: flock on a descriptor the caller owns; no memory is passed.
    if unsafe { libc::flock(file.as_raw_fd(), operation | libc::LOCK_NB) } == 0 {
        return Ok(Ok(()));
    }
    let error = std::io::Error::last_os_error();
    if error.raw_os_error() == Some(libc::EWOULDBLOCK) {
        let mut holder = String::new();
        let _ = file.read_to_string(&mut holder);
        return Err(RecordError::Locked {
            dir: dir.to_path_buf(),
            holder: holder.trim().to_string(),
        });
    }
    Ok(Err(error))
}

/// What a reader of a session holds while it reads.
#[derive(Debug)]
pub enum ReadAccess {
    /// The session's lock: no writer runs while it is held.
    Locked(SessionLock),
    /// The session is on a medium this process cannot write; it is read without its
    /// lock (`reason` says why the lock could not be taken), holding a shared lock on the
    /// lock file when there is one, so no writer can start meanwhile.
    ReadOnly {
        reason: String,
        shared: Option<File>,
    },
}

impl ReadAccess {
    /// Takes the lock of a session to be read by `what`; on a medium this process cannot
    /// write, checks that no writer holds the lock and reads without it.
    pub fn acquire(dir: &SessionDir, what: &str) -> Result<ReadAccess, RecordError> {
        let error = match SessionLock::acquire(dir, what) {
            Ok(lock) => return Ok(ReadAccess::Locked(lock)),
            Err(RecordError::Io { source, .. })
                if matches!(
                    source.raw_os_error(),
                    Some(libc::EROFS | libc::EACCES | libc::EPERM)
                ) =>
            {
                source
            }
            Err(other) => return Err(other),
        };
        let path = dir.lock_file();
        // A writer on another mount of the same files would hold the lock: a shared lock
        // on the existing file says whether one does, and keeps one from starting.
        let mut shared = File::open(&path).ok();
        if let Some(file) = shared.as_mut() {
            // Only a holder refuses; a lock the medium cannot take is no writer.
            let _ = try_lock(file, libc::LOCK_SH, dir.root())?;
        }
        Ok(ReadAccess::ReadOnly {
            reason: format!("{}: {error}", path.display()),
            shared,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_with_the_holder_and_the_lock_dies_with_its_holder() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = SessionDir::at(tmp.path());
        let first = SessionLock::acquire(&dir, "run --resume").unwrap();
        let refused = SessionLock::acquire(&dir, "export").unwrap_err();
        let text = refused.to_string();
        assert!(
            text.contains(&format!("pid {}", std::process::id())) && text.contains("run --resume"),
            "{text}"
        );
        drop(first);
        // The file stays; the lock went with its holder.
        assert!(dir.lock_file().exists());
        SessionLock::acquire(&dir, "export").unwrap();
    }
}
