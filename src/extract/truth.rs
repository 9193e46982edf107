//! TRUTH.csv, what `accom calibrate` is told of its clip: one row per frame with a known
//! refraction (ocular, or as the trial lens in front of the eye, converted at its vertex
//! distance) and/or pupil size, read with the `csv` crate by column name; a frame listed
//! twice, or one the clip does not have, is refused with its line.

use std::path::Path;

use serde::Deserialize;

use super::ExtractError;
use crate::base::fields::FieldError;
use crate::base::file_error::FileError;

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
    trial_lens_d: Option<String>,
    #[serde(default)]
    pupil_mm: Option<String>,
}

/// How a `trial_lens_d` column becomes the eye's refraction: the lens's distance from the
/// cornea and the eye's own refraction without it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialLenses {
    pub vertex_mm: f64,
    /// The eye's refraction with no lens (0 for a model eye or an emmetrope).
    pub base_refraction_d: f64,
}

/// Vertex distances accepted (spectacle and trial frames sit at 10–14 mm).
pub const VERTEX_MM_RANGE: (f64, f64) = (0.0, 30.0);
/// Trial-lens powers accepted.
const TRIAL_LENS_D_RANGE: (f64, f64) = (-25.0, 25.0);

/// The ocular refraction (at the cornea) a trial lens of `trial_lens_d` at `vertex_mm` in
/// front of an emmetropic eye gives it: the lens's effective power at the cornea,
/// `F / (1 − d·F)`, with the sign of the refractive error it induces (a plus lens makes
/// the eye myopic). A +2 D lens at 12 mm gives −2.049 D, a −4 D lens +3.817 D.
fn ocular_refraction_d(trial_lens_d: f64, vertex_mm: f64) -> f64 {
    -trial_lens_d / (1.0 - vertex_mm * 1e-3 * trial_lens_d)
}

/// Most rows a TRUTH.csv may have (a day of 60 Hz video).
const MAX_TRUTH_ROWS: usize = 6_000_000;

/// Reads TRUTH.csv (`frame,refraction_d,pupil_mm`, either value may be empty; other
/// columns are ignored by name; quoting, a byte-order mark and CRLF are fine) for a clip
/// of `frames` frames, when known: a frame listed twice, or one the clip does not have, is
/// refused with its line. A `trial_lens_d` column in place of `refraction_d` gives the
/// power of the trial lens in front of the eye; with `lenses` it is converted to ocular
/// refraction (`ocular_refraction_d`, plus the eye's own), without them refused.
pub fn read_truth(
    path: &Path,
    frames: Option<usize>,
    lenses: Option<TrialLenses>,
) -> Result<Vec<TruthRow>, ExtractError> {
    let invalid = |line: usize, field: &str, problem: String| {
        ExtractError::Invalid(FieldError::at(path, line, field, problem))
    };
    let file = crate::base::input_file::open(path)
        .map_err(|source| ExtractError::File(FileError::read(path, source)))?;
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
    if !has("refraction_d") && !has("trial_lens_d") && !has("pupil_mm") {
        return Err(invalid(
            1,
            "refraction_d",
            "and `pupil_mm` are both missing: nothing to calibrate".into(),
        ));
    }
    if has("refraction_d") && has("trial_lens_d") {
        return Err(invalid(
            1,
            "trial_lens_d",
            "and `refraction_d` are both given; give one: the ocular refraction, or the \
             trial lens with --vertex-mm"
                .into(),
        ));
    }
    if has("trial_lens_d") && lenses.is_none() {
        return Err(invalid(
            1,
            "trial_lens_d",
            "gives trial-lens powers, which need the lens's distance from the cornea: \
             give --vertex-mm (12 for most trial frames), or give the ocular refraction \
             as `refraction_d`"
                .into(),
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
        let (lens_lo, lens_hi) = TRIAL_LENS_D_RANGE;
        let from_lens = value(&raw.trial_lens_d, "trial_lens_d", lens_lo, lens_hi)?
            .zip(lenses)
            .map(|(f, l)| l.base_refraction_d + ocular_refraction_d(f, l.vertex_mm));
        rows.push(TruthRow {
            frame,
            refraction_d: match from_lens {
                Some(r) => Some(r),
                None => value(&raw.refraction_d, "refraction_d", -40.0, 40.0)?,
            },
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
            read_truth(&path, frames, None).unwrap_err().to_string()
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
        assert_eq!(read_truth(&path, Some(51), None).unwrap().len(), 2);
    }

    #[test]
    fn trial_lenses_become_ocular_refraction_at_their_vertex_distance() {
        // The vertex formula's values (issue 38): +2 D at 12 mm is −2.05 D, −4 D +3.82 D.
        assert!((ocular_refraction_d(2.0, 12.0) + 2.049).abs() < 1e-3);
        assert!((ocular_refraction_d(-4.0, 12.0) - 3.817).abs() < 1e-3);
        assert_eq!(ocular_refraction_d(1.5, 0.0), -1.5);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("TRUTH.csv");
        std::fs::write(&path, "frame,trial_lens_d,pupil_mm\n0,2,4\n1,-4,\n2,,4\n").unwrap();
        let lenses = TrialLenses {
            vertex_mm: 12.0,
            base_refraction_d: -0.25,
        };
        let rows = read_truth(&path, None, Some(lenses)).unwrap();
        assert!((rows[0].refraction_d.unwrap() + 2.299).abs() < 1e-3);
        assert!((rows[1].refraction_d.unwrap() - 3.567).abs() < 1e-3);
        assert_eq!((rows[2].refraction_d, rows[2].pupil_mm), (None, Some(4.0)));
        // Without a vertex distance, or with both columns, refused with what to do.
        let err = read_truth(&path, None, None).unwrap_err().to_string();
        assert!(err.contains("--vertex-mm"), "{err}");
        std::fs::write(&path, "frame,trial_lens_d,refraction_d\n0,2,-2\n").unwrap();
        let err = read_truth(&path, None, Some(lenses))
            .unwrap_err()
            .to_string();
        assert!(err.contains("give one"), "{err}");
    }
}
