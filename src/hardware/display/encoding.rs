//! The display's transfer function, undone: stimuli are computed in linear light (16-bit
//! PNGs), so before they reach the screen each primary's linear level is turned into the
//! 8-bit code that makes the display emit it — through a gamma per primary or through a
//! table measured with a photometer (`accom display lut`).

use std::path::{Path, PathBuf};

/// Relative luminance of each code of one primary, from a photometer: `(code, level)`
/// with codes increasing and levels rising, normalised so the last level is 1.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasuredCurve {
    points: Vec<(f64, f64)>,
}

/// What is wrong with a transfer function, and what to do about it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodingError {
    #[error("gamma of {primary} must be a finite number between 0.5 and 5, got {gamma}")]
    Gamma { primary: char, gamma: f64 },
    #[error(
        "{}: the {primary} curve {problem}; measure again (`accom display lut`) or fix the file",
        path.display()
    )]
    Curve {
        path: PathBuf,
        primary: char,
        problem: String,
    },
    #[error("{}: {problem}", path.display())]
    File { path: PathBuf, problem: String },
}

impl MeasuredCurve {
    /// Checks and normalises readings: at least two, codes 0–255 increasing, levels
    /// finite and strictly rising (a display whose output does not rise with its code
    /// cannot be inverted).
    pub fn new(points: Vec<(f64, f64)>) -> Result<Self, String> {
        if points.len() < 2 {
            return Err("needs at least two (code, reading) points".into());
        }
        if points
            .iter()
            .any(|&(c, l)| !c.is_finite() || !l.is_finite() || !(0.0..=255.0).contains(&c))
        {
            return Err("every code must be 0–255 and every reading a finite number".into());
        }
        if points.windows(2).any(|w| w[1].0 <= w[0].0) {
            return Err("codes must increase from row to row".into());
        }
        if points.windows(2).any(|w| w[1].1 <= w[0].1) {
            return Err("readings must rise with the code".into());
        }
        let (black, white) = (points[0].1, points[points.len() - 1].1);
        Ok(MeasuredCurve {
            points: points
                .into_iter()
                .map(|(c, l)| (c, (l - black) / (white - black)))
                .collect(),
        })
    }

    /// The code whose output is `level` (0..1 above black), by linear interpolation.
    fn code_for(&self, level: f64) -> f64 {
        let p = &self.points;
        let i = p
            .windows(2)
            .position(|w| level <= w[1].1)
            .unwrap_or(p.len() - 2);
        let ((c0, l0), (c1, l1)) = (p[i], p[i + 1]);
        c0 + (c1 - c0) * ((level - l0) / (l1 - l0)).clamp(0.0, 1.0)
    }

    /// The output at `code`, by linear interpolation.
    fn level_at(&self, code: f64) -> f64 {
        let p = &self.points;
        let i = p
            .windows(2)
            .position(|w| code <= w[1].0)
            .unwrap_or(p.len() - 2);
        let ((c0, l0), (c1, l1)) = (p[i], p[i + 1]);
        l0 + (l1 - l0) * ((code - c0) / (c1 - c0)).clamp(0.0, 1.0)
    }
}

/// How linear levels become codes, per primary (R, G, B).
#[derive(Debug, Clone, PartialEq)]
pub enum DisplayEncoding {
    /// `level = (code / 255)^γ`.
    Gamma([f64; 3]),
    /// Measured curves, read from a CSV with columns `code,R,G,B` (`accom display lut`).
    Measured(Box<[MeasuredCurve; 3]>),
}

const PRIMARIES: [char; 3] = ['R', 'G', 'B'];

impl DisplayEncoding {
    pub fn gamma(gamma: [f64; 3]) -> Result<Self, EncodingError> {
        for (g, primary) in gamma.iter().zip(PRIMARIES) {
            if !(g.is_finite() && (0.5..=5.0).contains(g)) {
                return Err(EncodingError::Gamma { primary, gamma: *g });
            }
        }
        Ok(DisplayEncoding::Gamma(gamma))
    }

    /// Reads a measured table: a header `code,R,G,B`, then one row per measured code with
    /// the photometer's reading of each primary alone (any unit; `#` starts a comment).
    pub fn load_table(path: &Path) -> Result<Self, EncodingError> {
        let text =
            crate::base::input_file::read_text(path, crate::base::input_file::CONFIG_CAP_BYTES)
                .map_err(|e| EncodingError::File {
                    path: path.to_path_buf(),
                    problem: e.to_string(),
                })?;
        Self::parse_table(path, &text)
    }

    pub fn parse_table(path: &Path, text: &str) -> Result<Self, EncodingError> {
        let bad = |line: usize, problem: String| EncodingError::File {
            path: path.to_path_buf(),
            problem: format!("line {line}: {problem}"),
        };
        // `#` starts a comment anywhere on a line; the lines stay, so rows keep their
        // line numbers.
        let cleaned: String = text
            .lines()
            .map(|l| l.split('#').next().unwrap_or("").trim())
            .collect::<Vec<_>>()
            .join("\n");
        if cleaned.trim().is_empty() {
            return Err(bad(1, "empty; expected the header code,R,G,B".into()));
        }
        #[derive(serde::Deserialize)]
        #[allow(non_snake_case)]
        struct Row {
            code: f64,
            R: f64,
            G: f64,
            B: f64,
        }
        let rows = crate::base::table::read_rows::<Row>(path, &cleaned, &["code", "R", "G", "B"])
            .map_err(|e| bad(e.line, e.problem))?;
        let mut columns: [Vec<(f64, f64)>; 3] = Default::default();
        for row in rows {
            let Row { code, R, G, B } = row.value;
            for (column, level) in columns.iter_mut().zip([R, G, B]) {
                column.push((code, level));
            }
        }
        let curve = |k: usize| {
            MeasuredCurve::new(columns[k].clone()).map_err(|problem| EncodingError::Curve {
                path: path.to_path_buf(),
                primary: PRIMARIES[k],
                problem,
            })
        };
        Ok(DisplayEncoding::Measured(Box::new([
            curve(0)?,
            curve(1)?,
            curve(2)?,
        ])))
    }

    /// The display's output (0..1) at `code` of `primary`.
    pub fn level_at(&self, primary: usize, code: f64) -> f64 {
        match self {
            DisplayEncoding::Gamma(g) => (code / 255.0).clamp(0.0, 1.0).powf(g[primary]),
            DisplayEncoding::Measured(curves) => curves[primary].level_at(code),
        }
    }

    /// The nearest 8-bit code to the one that emits `level` (0..1, clamped) of `primary`.
    pub fn code_for(&self, primary: usize, level: f64) -> u8 {
        let level = if level.is_nan() {
            0.0
        } else {
            level.clamp(0.0, 1.0)
        };
        let code = match self {
            DisplayEncoding::Gamma(g) => 255.0 * level.powf(1.0 / g[primary]),
            DisplayEncoding::Measured(curves) => curves[primary].code_for(level),
        };
        code.round().clamp(0.0, 255.0) as u8
    }

    /// Lookup tables from 16-bit linear levels to codes, one per primary, so encoding an
    /// image costs one table read per sample.
    pub fn tables(&self) -> [Vec<u8>; 3] {
        std::array::from_fn(|p| {
            (0..=u16::MAX)
                .map(|v| self.code_for(p, f64::from(v) / f64::from(u16::MAX)))
                .collect()
        })
    }
}

/// A measured table as `DisplayEncoding::parse_table` reads it: one row per code with
/// the reading of each primary alone.
pub fn table_csv(codes: &[u8], readings: &[[f64; 3]]) -> String {
    let rows = codes.iter().zip(readings).map(|(code, [r, g, b])| {
        [
            code.to_string(),
            r.to_string(),
            g.to_string(),
            b.to_string(),
        ]
    });
    format!(
        "# Photometer readings of each primary alone at each code (accom display lut)\n{}",
        crate::base::table::write_records(&["code", "R", "G", "B"], rows)
    )
}

impl DisplayEncoding {
    /// The measured curves, if this encoding is a table.
    pub fn curves(&self) -> Option<&[MeasuredCurve; 3]> {
        match self {
            DisplayEncoding::Measured(curves) => Some(curves),
            DisplayEncoding::Gamma(_) => None,
        }
    }
}

/// Fits a gamma per primary to photometer readings by least squares in log–log space
/// over the readings above black (the summary `accom display lut` prints beside the table).
pub fn fit_gamma(curve: &MeasuredCurve) -> Option<f64> {
    let logs: Vec<(f64, f64)> = curve
        .points
        .iter()
        .filter(|&&(c, l)| c > 0.0 && l > 1e-4)
        .map(|&(c, l)| ((c / 255.0).ln(), l.ln()))
        .filter(|(x, _)| *x < -1e-9)
        .collect();
    // Through the origin in log–log: level = (code/255)^γ ⇒ ln l = γ ln c.
    let (sxy, sxx) = logs
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x * y, b + x * x));
    (sxx > 0.0).then(|| sxy / sxx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_encoding_inverts_the_display_to_within_half_a_code() {
        let e = DisplayEncoding::gamma([2.2, 2.4, 1.8]).unwrap();
        for p in 0..3 {
            for code in 0..=255u8 {
                let level = e.level_at(p, f64::from(code));
                assert_eq!(e.code_for(p, level), code, "primary {p} code {code}");
            }
        }
        assert_eq!(e.code_for(0, f64::NAN), 0);
        assert_eq!(e.code_for(0, 7.0), 255);
        assert_eq!(e.code_for(0, -1.0), 0);
        // Mid-grey in linear light is well above code 128 on a gamma-2.2 display.
        assert_eq!(e.code_for(0, 0.5), 186);
        assert!(matches!(
            DisplayEncoding::gamma([2.2, f64::NAN, 2.2]),
            Err(EncodingError::Gamma { primary: 'G', .. })
        ));
    }

    #[test]
    fn a_measured_table_is_normalised_inverted_and_fitted() {
        // Readings of a gamma-2.0 display with a black level of 0.5 cd/m².
        let mut text = String::from("# photometer, cd/m²\ncode,R,G,B\n");
        for code in (0..=255).step_by(17) {
            let l = (f64::from(code) / 255.0).powi(2);
            text.push_str(&format!(
                "{code},{},{},{}\n",
                0.5 + 30.0 * l,
                0.5 + 90.0 * l,
                0.5 + 10.0 * l
            ));
        }
        let e = DisplayEncoding::parse_table(Path::new("lut.csv"), &text).unwrap();
        for p in 0..3 {
            assert_eq!(e.code_for(p, 0.0), 0);
            assert_eq!(e.code_for(p, 1.0), 255);
            // Between samples the curve is interpolated linearly: within 2 codes of exact.
            let exact = 255.0 * 0.3f64.sqrt();
            assert!((f64::from(e.code_for(p, 0.3)) - exact).abs() <= 2.0);
        }
        let DisplayEncoding::Measured(curves) = &e else {
            unreachable!()
        };
        assert!((fit_gamma(&curves[1]).unwrap() - 2.0).abs() < 0.05);
        let tables = e.tables();
        assert_eq!(tables[0].len(), 65536);
        assert!(tables[0].windows(2).all(|w| w[1] >= w[0]));
    }

    #[test]
    fn bad_tables_are_refused_with_file_line_and_reason() {
        let path = Path::new("lut.csv");
        let error = |text: &str| {
            DisplayEncoding::parse_table(path, text)
                .unwrap_err()
                .to_string()
        };
        assert!(error("code,R,G\n0,1,1\n").contains("missing column `B`"));
        assert!(error("code,R,G,B\n0,1,1,1\n255,x,2,2\n").contains("line 3"));
        assert!(error("code,R,G,B\n0,1,1,1\n255,0.5,2,2\n").contains("R curve readings must rise"));
        assert!(error("code,R,G,B\n0,1,1,1\n").contains("at least two"));
        assert!(error("").contains("empty"));
    }
}
