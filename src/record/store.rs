//! The session directory: creation (complete, under a temporary name, then renamed into
//! place), `session.toml` provenance, and what a resume needs to know.

use std::path::{Path, PathBuf};

use crate::base::hash::sha256_hex;
use serde::{Deserialize, Serialize};

use super::RecordError;
use super::session_dir::SessionDir;

/// A file as the session used it: where it was, its hash, and its contents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredFile {
    pub path: String,
    pub sha256: String,
    pub text: String,
}

impl StoredFile {
    pub fn read(path: &Path) -> Result<Self, RecordError> {
        let bytes = crate::base::input_file::read(path, crate::base::input_file::TABLE_CAP_BYTES)
            .map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        // Absolute, so a resume from another directory finds the file again.
        let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        Ok(StoredFile {
            path: path.display().to_string(),
            sha256: sha256_hex(&bytes),
            text: String::from_utf8_lossy(&bytes).into_owned(),
        })
    }

    /// Whether the file at its path still has the stored contents.
    pub fn unchanged(&self) -> bool {
        crate::base::input_file::read(
            Path::new(&self.path),
            crate::base::input_file::TABLE_CAP_BYTES,
        )
        .is_ok_and(|bytes| sha256_hex(&bytes) == self.sha256)
    }
}

/// One start or resume of the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    pub started_utc: String,
    pub host: String,
    pub accom_version: String,
    pub git_revision: String,
    /// First trial this run started with.
    pub first_trial: usize,
    /// Session-clock time this run started at (a resume continues after the journal).
    pub clock_start_ns: u64,
    /// Resumed with --force although the protocol, rig or stimuli had changed.
    pub forced: bool,
}

/// `session.toml`'s format version (`format`; a file without one is format 0, read the
/// same).
pub const SESSION_FORMAT: u32 = 1;

/// `session.toml`: provenance of the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionInfo {
    #[serde(default)]
    pub format: u32,
    pub subject: String,
    pub protocol_name: String,
    pub seed: u64,
    /// `virtual` (simulated rig) or `monotonic`.
    pub clock: String,
    pub simulated: bool,
    pub frames_fps: f64,
    /// The display's pixel pitch (arcmin at the eye), which turns a rendered condition's
    /// pixel block into its simulated pixel size; absent for a rig without a display and
    /// in sessions recorded before accom stored it (their resolution figure is omitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub display_pitch_arcmin: Option<f64>,
    pub protocol: StoredFile,
    pub rig: StoredFile,
    pub stimulus_spec: StoredFile,
    pub stimulus_manifest: StoredFile,
    pub runs: Vec<RunRecord>,
}

impl SessionInfo {
    pub fn load(dir: &SessionDir) -> Result<Self, RecordError> {
        dir.require_session()?;
        let path = dir.session_toml();
        let text =
            crate::base::input_file::read_text(&path, crate::base::input_file::TABLE_CAP_BYTES)
                .map_err(|source| RecordError::Io {
                    path: path.clone(),
                    source,
                })?;
        // Before the fields: a newer format may have fields this accom does not know.
        if let Ok(table) = text.parse::<toml::Table>()
            && let Some(format) = table.get("format").and_then(toml::Value::as_integer)
            && format > i64::from(SESSION_FORMAT)
        {
            return Err(RecordError::Parse {
                path: path.clone(),
                line: None,
                message: format!(
                    "`format` {format} is newer than this accom reads ({SESSION_FORMAT}); \
                     open the session with the accom that wrote it (its `runs`) or a later one"
                ),
            });
        }
        let info: SessionInfo = crate::base::fields::parse_toml(&path, &text)?;
        // The subject and protocol name fill table columns and name files on export.
        for (field, name) in [
            ("subject", &info.subject),
            ("protocol_name", &info.protocol_name),
        ] {
            super::protocol_header::check_name(name).map_err(|problem| RecordError::Parse {
                path: path.clone(),
                line: None,
                message: format!("`{field}`: {problem}"),
            })?;
        }
        Ok(info)
    }

    /// The stimulus manifest as the session started with it.
    pub fn stored_manifest(
        &self,
        dir: &SessionDir,
    ) -> Result<crate::stimuli::Manifest, RecordError> {
        serde_json::from_str(&self.stimulus_manifest.text).map_err(|e| RecordError::Parse {
            path: dir.session_toml(),
            line: None,
            message: format!("stored stimulus manifest: {e}"),
        })
    }

    pub fn save(&self, dir: &SessionDir) -> Result<(), RecordError> {
        let text = toml::to_string(self).map_err(|e| RecordError::Write {
            path: dir.session_toml(),
            message: e.to_string(),
        })?;
        write_atomically(&dir.session_toml(), text.as_bytes())
    }
}

/// The calibration file of the camera a session was recorded with (from the rig stored
/// in its `session.toml`), if the rig names one.
pub fn session_calibration(dir: &SessionDir) -> Result<Option<PathBuf>, RecordError> {
    let info = SessionInfo::load(dir)?;
    let rig = crate::hardware::rig::Rig::parse(Path::new(&info.rig.path), &info.rig.text)?;
    Ok(rig.camera.and_then(|c| c.calibration))
}

/// Writes a file under a temporary name, syncs it and renames it into place.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), RecordError> {
    crate::base::atomic_file::write(path, bytes).map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Creates `parent/<name>` holding `session.toml`, `schedule.csv`, an empty journal and
/// `frames/`, all at once: they are written into `<name>.partial` and renamed.
pub fn create_session_dir(
    parent: &Path,
    name: &str,
    info: &SessionInfo,
    schedule_csv: &str,
) -> Result<SessionDir, RecordError> {
    let dir = SessionDir::at(parent.join(name));
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| RecordError::Io { path, source }
    };
    if dir.root().exists() {
        return Err(RecordError::Io {
            path: dir.root().to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "a session directory of that name exists; it is never overwritten",
            ),
        });
    }
    remove_stale_partials(parent);
    let partial = SessionDir::at(parent.join(format!("{name}.partial")));
    if partial.root().exists() {
        // Left by a crash before the rename: it never held a trial.
        std::fs::remove_dir_all(partial.root()).map_err(io(partial.root()))?;
    }
    std::fs::create_dir_all(partial.frames()).map_err(io(partial.root()))?;
    info.save(&partial)?;
    write_atomically(&partial.schedule_csv(), schedule_csv.as_bytes())?;
    write_atomically(
        &crate::base::columns::sidecar_path(&partial.schedule_csv()),
        crate::base::columns::sidecar_json(schedule_csv, super::columns::SCHEDULE).as_bytes(),
    )?;
    super::journal::Journal::create(&partial.events_jsonl())?;
    std::fs::rename(partial.root(), dir.root()).map_err(io(dir.root()))?;
    if let Ok(d) = std::fs::File::open(parent) {
        let _ = d.sync_all();
    }
    Ok(dir)
}

/// Removes `*.partial` directories under `parent` older than a minute: a start killed
/// before its rename left them, and they never held a trial. (A younger one may be
/// another start's, still being written.)
fn remove_stale_partials(parent: &Path) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let stale = entry
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age.as_secs() > 60);
        if stale && entry.file_name().to_string_lossy().ends_with(".partial") {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// The machine's name, for provenance.
pub fn host_name() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .find_map(|p| std::fs::read_to_string(p).ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into())
}

/// Now in UTC: (`20261214T232530Z` for names, `2026-12-14T23:25:30Z` for records).
pub fn utc_now() -> (String, String) {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    utc_from_unix(secs)
}

fn utc_from_unix(secs: u64) -> (String, String) {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let (h, m, s) = (rem / 3600, rem % 3600 / 60, rem % 60);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(mo <= 2);
    (
        format!("{y:04}{mo:02}{d:02}T{h:02}{m:02}{s:02}Z"),
        format!("{y:04}-{mo:02}-{d:02}T{h:02}:{m:02}:{s:02}Z"),
    )
}

pub const GIT_REVISION: &str = env!("ACCOM_GIT_REVISION");
pub const ACCOM_VERSION: &str = env!("CARGO_PKG_VERSION");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates_are_civil_dates() {
        assert_eq!(utc_from_unix(0).1, "1970-01-01T00:00:00Z");
        assert_eq!(utc_from_unix(951_782_400).1, "2000-02-29T00:00:00Z");
        assert_eq!(utc_from_unix(1_797_290_730).0, "20261214T232530Z");
    }

    #[test]
    fn a_session_file_of_a_newer_format_is_refused_before_its_fields() {
        let dir = tempfile::tempdir().unwrap();
        let newer = format!("format = {}\nsome_later_field = 1\n", SESSION_FORMAT + 1);
        let session = SessionDir::at(dir.path());
        std::fs::write(session.session_toml(), newer).unwrap();
        let err = SessionInfo::load(&session).unwrap_err().to_string();
        assert!(err.contains("is newer than this accom reads"), "{err}");
    }
}
