//! TRUTH.csv, what `accom calibrate` is told of its clip: one row per frame with a known
//! refraction and/or pupil size, read with the `csv` crate by column name; a frame listed
//! twice, or one the clip does not have, is refused with its line.

use std::path::Path;

use serde::Deserialize;

use super::ExtractError;
use crate::base::fields::FieldError;

/// One row of TRUTH.csv: known refraction and/or pupil size of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    pub frame: usize,
    pub refraction_d: Option<f64>,
    pub pupil_mm: Option<f64>,
}

#[derive(Debug, Deserialize)]
struct RawTruthRow {
    frame: String,
    #[serde(default)]
    refraction_d: Option<String>,
    #[serde(default)]
    pupil_mm: Option<String>,
}

/// Most rows a TRUTH.csv may have (a day of 60 Hz video).
const MAX_TRUTH_ROWS: usize = 6_000_000;

/// Reads TRUTH.csv (`frame,refraction_d,pupil_mm`, either value may be empty; other
/// columns are ignored by name; quoting, a byte-order mark and CRLF are fine) for a clip
/// of `frames` frames, when known: a frame listed twice, or one the clip does not have, is
/// refused with its line.
pub fn read_truth(path: &Path, frames: Option<usize>) -> Result<Vec<TruthRow>, ExtractError> {
    let invalid = |line: usize, field: &str, problem: String| {
        ExtractError::Invalid(FieldError::at(path, line, field, problem))
    };
    let file = crate::base::input_file::open(path).map_err(|source| ExtractError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(file);
    let headers = reader
        .headers()
        .map_err(|e| invalid(1, "frame", format!("cannot read the header: {e}")))?
        .clone();
    let has = |name: &str| {
        headers
            .iter()
            .any(|h| h.trim_start_matches('\u{feff}') == name)
    };
    if !has("frame") {
        return Err(invalid(
            1,
            "frame",
            "column is missing from the header (need `frame,refraction_d,pupil_mm`)".into(),
        ));
    }
    if !has("refraction_d") && !has("pupil_mm") {
        return Err(invalid(
            1,
            "refraction_d",
            "and `pupil_mm` are both missing: nothing to calibrate".into(),
        ));
    }
    // A byte-order mark stays on the first header unless it is taken off.
    let cleaned: csv::StringRecord = headers
        .iter()
        .map(|h| h.trim_start_matches('\u{feff}'))
        .collect();
    reader.set_headers(cleaned);
    let mut rows = Vec::new();
    let mut first_line: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    for (i, record) in reader.deserialize::<RawTruthRow>().enumerate() {
        let line = i + 2;
        let raw = record.map_err(|e| invalid(line, "frame", format!("unreadable row: {e}")))?;
        if rows.len() >= MAX_TRUTH_ROWS {
            return Err(invalid(
                line,
                "frame",
                format!("more than {MAX_TRUTH_ROWS} rows; is this a TRUTH.csv?"),
            ));
        }
        let frame = raw.frame.parse::<usize>().map_err(|_| {
            invalid(
                line,
                "frame",
                format!("`{}` is not a whole number", raw.frame),
            )
        })?;
        if let Some(first) = first_line.insert(frame, line) {
            return Err(invalid(
                line,
                "frame",
                format!("frame {frame} is listed again (first on line {first})"),
            ));
        }
        if let Some(n) = frames
            && frame >= n
        {
            return Err(invalid(
                line,
                "frame",
                format!(
                    "frame {frame} is not in the clip, whose frames are 0–{}",
                    n.saturating_sub(1)
                ),
            ));
        }
        let value = |v: &Option<String>, name: &str, lo: f64, hi: f64| match v
            .as_deref()
            .filter(|s| !s.is_empty())
        {
            None => Ok(None),
            Some(s) => s
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && (lo..=hi).contains(x))
                .map(Some)
                .ok_or_else(|| {
                    invalid(
                        line,
                        name,
                        format!("`{s}` is not a number from {lo} to {hi}"),
                    )
                }),
        };
        rows.push(TruthRow {
            frame,
            refraction_d: value(&raw.refraction_d, "refraction_d", -40.0, 40.0)?,
            pupil_mm: value(&raw.pupil_mm, "pupil_mm", 0.1, 20.0)?,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_truth_file_listing_a_frame_twice_or_one_the_clip_lacks_is_refused_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("TRUTH.csv");
        let refused = |text: &str, frames: Option<usize>| {
            std::fs::write(&path, text).unwrap();
            read_truth(&path, frames).unwrap_err().to_string()
        };
        let twice = refused(
            "frame,refraction_d,pupil_mm\n0,-1,4\n1,-1,4\n0,-2,4\n",
            None,
        );
        assert!(
            twice.contains("line 4") && twice.contains("first on line 2"),
            "{twice}"
        );
        let beyond = refused("frame,refraction_d,pupil_mm\n0,-1,4\n51,-1,4\n", Some(51));
        assert!(
            beyond.contains("line 3") && beyond.contains("0–50"),
            "{beyond}"
        );
        std::fs::write(&path, "frame,refraction_d,pupil_mm\n0,-1,4\n50,-1,4\n").unwrap();
        assert_eq!(read_truth(&path, Some(51)).unwrap().len(), 2);
    }
}
