//! Field checks for every config file accom reads (rig, protocol, stimulus spec, target
//! sidecar, calibration): a raw serde value with its span in, a typed value in range out,
//! or a [`FieldError`] naming the file, the line and the field. One implementation, so
//! every file's errors read alike.

use std::marker::PhantomData;
use std::ops::Range;
use std::path::{Path, PathBuf};

use toml::Spanned;

/// Byte offset → 1-based line number (for errors that name the line of a field).
fn line_at(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// A field's value is malformed or out of range: where, and what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}, line {line}, field `{field}`: {problem}", path.display())]
pub struct FieldError {
    pub path: PathBuf,
    pub line: usize,
    pub field: String,
    pub problem: String,
}

impl FieldError {
    /// A problem at a known line (a table's row, a field found earlier).
    pub fn at(path: &Path, line: usize, field: &str, problem: String) -> Self {
        FieldError {
            path: path.to_path_buf(),
            line,
            field: field.to_string(),
            problem,
        }
    }
}

/// A config file that does not parse into its schema (bad TOML, a missing or unknown
/// field, a wrong type): the file, the line, and what the parser said.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{}: {message}", path.display(), line.map(|l| format!(", line {l}")).unwrap_or_default())]
pub struct TomlError {
    pub path: PathBuf,
    pub line: Option<usize>,
    pub message: String,
}

/// Parses `text` (the contents of `path`) into the raw schema `T`.
pub fn parse_toml<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T, TomlError> {
    toml::from_str(text).map_err(|e| toml_error(path, text, &e))
}

/// The parser's error `e` on `text` (the contents of `path`), with its line.
pub fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> TomlError {
    TomlError {
        path: path.to_path_buf(),
        line: e.span().map(|s| line_at(text, s.start)),
        message: e.message().trim().to_string(),
    }
}

/// The fields of one file: its path and text (to turn spans into lines), and the error
/// type the reader returns (any that a [`FieldError`] converts into).
pub struct Fields<'a, E> {
    path: &'a Path,
    text: &'a str,
    error: PhantomData<fn() -> E>,
}

impl<'a, E: From<FieldError>> Fields<'a, E> {
    pub fn new(path: &'a Path, text: &'a str) -> Self {
        Fields {
            path,
            text,
            error: PhantomData,
        }
    }

    pub fn path(&self) -> &'a Path {
        self.path
    }

    pub fn text(&self) -> &'a str {
        self.text
    }

    pub fn line(&self, span: Range<usize>) -> usize {
        line_at(self.text, span.start)
    }

    pub fn invalid(&self, span: Range<usize>, field: &str, problem: String) -> E {
        E::from(FieldError::at(self.path, self.line(span), field, problem))
    }

    /// A number of `unit` in `lo..=hi` (what the thing described can be), checked before
    /// anything is built from it. `unit` may be empty for a ratio.
    pub fn within(
        &self,
        value: &Spanned<f64>,
        field: &str,
        unit: &str,
        (lo, hi): (f64, f64),
    ) -> Result<f64, E> {
        let v = *value.get_ref();
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            let unit = if unit.is_empty() {
                String::new()
            } else {
                format!(" {unit}")
            };
            return Err(self.invalid(
                value.span(),
                field,
                format!("must be {lo} to {hi}{unit}, got {v}"),
            ));
        }
        Ok(v)
    }

    /// A positive finite number of `unit`.
    pub fn positive(&self, value: &Spanned<f64>, field: &str, unit: &str) -> Result<f64, E> {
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

    /// A whole number in `lo..=hi`.
    pub fn count(
        &self,
        value: &Spanned<i64>,
        field: &str,
        (lo, hi): (i64, i64),
    ) -> Result<usize, E> {
        let n = *value.get_ref();
        if !(lo..=hi).contains(&n) || n < 0 {
            return Err(self.invalid(
                value.span(),
                field,
                format!("must be {lo} to {hi}, got {n}"),
            ));
        }
        Ok(n as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    struct Raw {
        x: Spanned<f64>,
        n: Spanned<i64>,
    }

    #[test]
    fn a_field_out_of_range_names_its_line_and_the_range() {
        let text = "# a comment\nx = 7.5\nn = -2\n";
        let raw: Raw = toml::from_str(text).unwrap();
        let f = Fields::<FieldError>::new(Path::new("rig.toml"), text);
        let e = f.within(&raw.x, "x", "mm", (0.0, 5.0)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "rig.toml, line 2, field `x`: must be 0 to 5 mm, got 7.5"
        );
        let e = f.within(&raw.x, "x", "", (0.0, 5.0)).unwrap_err();
        assert!(e.problem.ends_with("must be 0 to 5, got 7.5"), "{e}");
        assert_eq!(f.within(&raw.x, "x", "mm", (0.0, 10.0)), Ok(7.5));
        let e = f.count(&raw.n, "n", (1, 9)).unwrap_err();
        assert_eq!((e.line, e.field.as_str()), (3, "n"));
        assert!(f.positive(&raw.x, "x", "mm").is_ok());
    }

    #[test]
    fn non_finite_numbers_are_refused() {
        let text = "x = nan\nn = 1\n";
        let raw: Raw = toml::from_str(text).unwrap();
        let f = Fields::<FieldError>::new(Path::new("p.toml"), text);
        assert!(f.within(&raw.x, "x", "D", (-1e9, 1e9)).is_err());
        assert!(f.positive(&raw.x, "x", "D").is_err());
        assert_eq!(line_at("a\nb\nc", 100), 3);
    }
}
