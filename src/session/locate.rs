//! Where the simulated rig is when `--sim` names no rig file, so that
//! `accom run PATH/protocols/demo.toml --sim` works from any folder and from an installed
//! binary: nothing is looked up relative to the current directory.
//!
//! In order: `$ACCOM_HOME/hardware/sim-rig.toml` when `ACCOM_HOME` is set; the rig the
//! protocol's stimulus set names, when it is a simulated rig; `sim-rig.toml` in that rig's
//! folder (the repository's `hardware/`). A replay uses the simulated rig the session was
//! recorded with.

use std::path::{Path, PathBuf};

use super::devices::SessionPlan;
use super::error::SessionError;
use crate::hardware::rig::Rig;
use crate::record::protocol::Protocol;
use crate::record::session_dir::SessionDir;
use crate::record::store::SessionInfo;
use crate::stimuli::StimulusSpec;

/// The environment variable naming a folder laid out like the repository (`hardware/`).
const HOME_VAR: &str = "ACCOM_HOME";
/// The simulated rig's file name.
const SIM_RIG_FILE: &str = "sim-rig.toml";

/// The simulated rig for the protocol at `protocol_path`.
pub fn simulated_rig(protocol_path: &Path) -> Result<PathBuf, SessionError> {
    simulated_rig_with_home(protocol_path, std::env::var_os(HOME_VAR).map(PathBuf::from))
}

/// [`simulated_rig`] with `ACCOM_HOME`'s value given.
fn simulated_rig_with_home(
    protocol_path: &Path,
    home: Option<PathBuf>,
) -> Result<PathBuf, SessionError> {
    if let Some(home) = home.filter(|h| !h.as_os_str().is_empty()) {
        let rig = home.join("hardware").join(SIM_RIG_FILE);
        return if rig.is_file() {
            Ok(rig)
        } else {
            Err(SessionError::NoSimulatedRig {
                looked: vec![rig],
                why: format!("{HOME_VAR} is set to {}", home.display()),
            })
        };
    }
    let protocol = Protocol::load(protocol_path)?;
    let spec = StimulusSpec::load(&protocol.header.stimuli_spec)?;
    let named = spec.rig_path;
    if is_simulated(&named) {
        return Ok(named);
    }
    let beside = named.parent().unwrap_or(Path::new(".")).join(SIM_RIG_FILE);
    if beside.is_file() {
        return Ok(beside);
    }
    Err(SessionError::NoSimulatedRig {
        looked: vec![named, beside],
        why: format!(
            "the stimulus set {} names a rig that is not simulated",
            protocol.header.stimuli_spec.display()
        ),
    })
}

/// The simulated rig to replay the session in `dir` on: the rig it was recorded with when
/// that was simulated and is still there, else the one [`simulated_rig`] finds for its
/// protocol.
pub fn simulated_rig_for_session(dir: &SessionDir) -> Result<PathBuf, SessionError> {
    let info = SessionInfo::load(dir)?;
    let recorded = PathBuf::from(&info.rig.path);
    if info.simulated && recorded.is_file() {
        return Ok(recorded);
    }
    simulated_rig(Path::new(&info.protocol.path))
}

/// Whether the rig at `path` runs every device simulated (a rig that cannot run a session
/// at all is not; the run reports why when it loads the rig chosen).
fn is_simulated(path: &Path) -> bool {
    Rig::load(path)
        .ok()
        .and_then(|rig| SessionPlan::of(&rig).ok())
        .is_some_and(|plan| !plan.real())
}
