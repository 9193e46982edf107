//! What every protocol file has, whichever its schema (accommodation or comparison): its
//! name and description, where it is and its text, its stimulus set and its seed; and the
//! rule for names that become file names and table values.

use std::path::{Path, PathBuf};

use toml::Spanned;

use super::RecordError;
use crate::base::fields::Fields;

/// What every protocol file has, whichever its schema.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolHeader {
    pub name: String,
    pub description: String,
    pub path: PathBuf,
    /// The file's text, stored in the session for provenance and resume.
    pub text: String,
    /// The stimulus set's spec, from the file's folder.
    pub stimuli_spec: PathBuf,
    pub seed: u64,
    pub(super) stimuli_line: usize,
}

impl ProtocolHeader {
    /// The header from its raw fields, the name and seed checked.
    pub(super) fn parse(
        f: &Fields<'_, RecordError>,
        name: &Spanned<String>,
        description: String,
        stimuli: &Spanned<String>,
        seed: &Spanned<i64>,
    ) -> Result<ProtocolHeader, RecordError> {
        let checked_name = name.get_ref().trim().to_string();
        check_name(&checked_name).map_err(|problem| f.invalid(name.span(), "name", problem))?;
        let seed_value = *seed.get_ref();
        if seed_value < 0 {
            return Err(f.invalid(
                seed.span(),
                "seed",
                format!("must be 0 or more, got {seed_value}"),
            ));
        }
        let base = f.path().parent().unwrap_or(Path::new("."));
        Ok(ProtocolHeader {
            name: checked_name,
            description,
            path: f.path().to_path_buf(),
            text: f.text().to_string(),
            stimuli_spec: base.join(stimuli.get_ref()),
            seed: seed_value as u64,
            stimuli_line: f.line(stimuli.span()),
        })
    }
}

/// A name that becomes part of a directory or file name and a value in every table
/// (protocols, conditions, stimulus ids): 1–64 ASCII letters, digits, `-`, `_`, `.` or
/// `+`, not starting with `.`. Checked where protocols and schedules are read.
pub fn check_name(name: &str) -> Result<(), String> {
    let allowed = |c: char| c.is_ascii_alphanumeric() || "-_.+".contains(c);
    if name.is_empty() || name.len() > 64 || name.starts_with('.') || !name.chars().all(allowed) {
        return Err(format!(
            "{name:?} must be 1–64 letters, digits, '-', '_', '.' or '+', not starting with '.' \
             (it names files and fills table columns)"
        ));
    }
    Ok(())
}
