//! The session folder's layout: every path inside a session comes from `SessionDir`, so
//! the names a reader and a writer use cannot drift apart (docs/design.md §6).

use std::path::{Path, PathBuf};

use super::RecordError;

const SESSION_TOML: &str = "session.toml";
const SCHEDULE_CSV: &str = "schedule.csv";
const EVENTS_JSONL: &str = "events.jsonl";
const FRAMES_DIR: &str = "frames";
const TRIALS_CSV: &str = "trials.csv";
const LOCK_FILE: &str = "session.lock";
const DERIVED_DIR: &str = "derived";
const EXTRACTED_FRAMES_CSV: &str = "frames.csv";

/// A session folder, named by its root; its files are named by the methods below.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionDir {
    root: PathBuf,
}

impl SessionDir {
    /// The folder `root`, whether or not it holds a session yet (a writer creating one, a
    /// reader that checks later).
    pub fn at(root: impl Into<PathBuf>) -> Self {
        SessionDir { root: root.into() }
    }

    /// The session at `root`; refuses a folder that holds none (no `session.toml`) before
    /// anything in it is locked, read or written.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, RecordError> {
        let dir = SessionDir::at(root);
        dir.require_session()?;
        Ok(dir)
    }

    /// Refuses a folder that holds no session, before anything in it is read or written.
    pub fn require_session(&self) -> Result<(), RecordError> {
        if self.holds_session() {
            Ok(())
        } else {
            Err(RecordError::NotASession {
                dir: self.root.clone(),
            })
        }
    }

    /// Whether the folder holds a session (its provenance file is there).
    pub fn holds_session(&self) -> bool {
        self.session_toml().is_file()
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The folder's own name (the session's name in tables).
    pub fn name(&self) -> String {
        self.root
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    }

    /// Provenance: protocol, rig, stimuli and runs (`store::SessionInfo`).
    pub fn session_toml(&self) -> PathBuf {
        self.root.join(SESSION_TOML)
    }

    /// The randomized schedule, written before trial 1.
    pub fn schedule_csv(&self) -> PathBuf {
        self.root.join(SCHEDULE_CSV)
    }

    /// The journal.
    pub fn events_jsonl(&self) -> PathBuf {
        self.root.join(EVENTS_JSONL)
    }

    /// The autorefractor's frames (and `index.csv`).
    pub fn frames(&self) -> PathBuf {
        self.root.join(FRAMES_DIR)
    }

    /// The per-trial table rebuilt from the journal at the end of each run.
    pub fn trials_csv(&self) -> PathBuf {
        self.root.join(TRIALS_CSV)
    }

    /// The one-writer lock.
    pub fn lock_file(&self) -> PathBuf {
        self.root.join(LOCK_FILE)
    }

    /// What analysis derives from the record (never part of it).
    pub fn derived(&self) -> PathBuf {
        self.root.join(DERIVED_DIR)
    }

    /// The per-frame extraction `accom extract SESSION` writes.
    pub fn extracted_frames_csv(&self) -> PathBuf {
        self.derived().join(EXTRACTED_FRAMES_CSV)
    }

    /// Where `accom export --reanalyse` of this session alone at `stamp` writes.
    pub fn reanalysis_dir(&self, stamp: &str) -> PathBuf {
        self.derived().join(format!("reanalysis-{stamp}"))
    }

    /// Where a replay at `stamp` writes its own journal and reports.
    pub fn replay_dir(&self, stamp: &str) -> PathBuf {
        self.derived().join(format!("replay-{stamp}"))
    }

    /// Where the simulated subject's hidden state for the session in `<out>/<subject>/<name>`
    /// goes: `<out>/.sim-truth/<subject>/<name>.csv`, a tree beside the sessions that a glob
    /// over them (`sessions/s1/*`) does not meet and that no command reads. None for a
    /// folder without a subject folder above it.
    pub fn sim_truth_csv(&self) -> Option<PathBuf> {
        let name = self.root.file_name()?;
        let subject_dir = self.root.parent()?;
        let subject = subject_dir.file_name()?;
        let out = subject_dir.parent()?;
        Some(
            out.join(".sim-truth")
                .join(subject)
                .join(format!("{}.csv", name.to_string_lossy())),
        )
    }

    /// Beside [`SessionDir::sim_truth_csv`], `<name>-depth.csv`: what the simulated subject
    /// made of the depth of each image it compared.
    pub fn sim_depth_truth_csv(&self) -> Option<PathBuf> {
        let truth = self.sim_truth_csv()?;
        let name = truth.file_stem()?.to_string_lossy().into_owned();
        Some(truth.with_file_name(format!("{name}-depth.csv")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_without_provenance_is_not_a_session() {
        let tmp = tempfile::tempdir().unwrap();
        let err = SessionDir::open(tmp.path()).unwrap_err();
        assert!(matches!(err, RecordError::NotASession { .. }), "{err}");
        std::fs::write(SessionDir::at(tmp.path()).session_toml(), "").unwrap();
        let dir = SessionDir::open(tmp.path()).unwrap();
        assert_eq!(dir.events_jsonl(), tmp.path().join("events.jsonl"));
        assert_eq!(
            dir.extracted_frames_csv(),
            tmp.path().join("derived/frames.csv")
        );
        assert_eq!(
            crate::hardware::camera::archive::archive_path(&dir.frames()),
            tmp.path().join("frames.tiff")
        );
        let session = SessionDir::at("/data/sessions/s1/20261224T120000Z_demo");
        assert_eq!(
            session.sim_truth_csv().unwrap(),
            Path::new("/data/sessions/.sim-truth/s1/20261224T120000Z_demo.csv")
        );
        assert_eq!(
            session.sim_depth_truth_csv().unwrap(),
            Path::new("/data/sessions/.sim-truth/s1/20261224T120000Z_demo-depth.csv")
        );
    }
}
