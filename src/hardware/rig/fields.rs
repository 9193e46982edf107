//! The rig file's field checks: a value of a field in range, or an error naming the file,
//! the line and the field.

use std::path::Path;

use toml::Spanned;

use super::RigError;

/// Byte offset → 1-based line number (for errors that name the line of a TOML field).
pub(crate) fn line_at(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

pub(crate) struct Checker<'a> {
    pub(crate) path: &'a Path,
    pub(crate) text: &'a str,
}

impl Checker<'_> {
    pub(crate) fn invalid(
        &self,
        span: std::ops::Range<usize>,
        field: &str,
        problem: String,
    ) -> RigError {
        RigError::Invalid {
            path: self.path.to_path_buf(),
            line: line_at(self.text, span.start),
            field: field.to_string(),
            problem,
        }
    }

    pub(crate) fn positive(
        &self,
        value: &Spanned<f64>,
        field: &str,
        unit: &str,
    ) -> Result<f64, RigError> {
        let v = *value.get_ref();
        if !(v.is_finite() && v > 0.0) {
            return Err(self.invalid(
                value.span(),
                field,
                format!("must be a positive number of {unit}, got {v}"),
            ));
        }
        Ok(v)
    }

    /// A number of `unit` in `lo..=hi` (what a device can be), checked before anything is
    /// built from it.
    pub(crate) fn within(
        &self,
        value: &Spanned<f64>,
        field: &str,
        unit: &str,
        (lo, hi): (f64, f64),
    ) -> Result<f64, RigError> {
        let v = *value.get_ref();
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(self.invalid(
                value.span(),
                field,
                format!("must be {lo} to {hi} {unit}, got {v}"),
            ));
        }
        Ok(v)
    }
}
