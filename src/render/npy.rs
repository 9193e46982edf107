//! NumPy `.npy` files (docs/design.md §6): little-endian f64 or f32, C order, 1-D or 2-D.
//! A 1-D array is read as one row.

use std::io::Write;
use std::path::{Path, PathBuf};

/// What is wrong with an `.npy` file.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {problem}; write it with numpy.save(path, array.astype('<f8'))", path.display())]
    Format { path: PathBuf, problem: String },
}

/// A 2-D array of f64 (a 1-D file becomes 1 × n).
#[derive(Debug, Clone, PartialEq)]
pub struct Array2 {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
    /// Whether the file was 1-D (written back the same way).
    pub one_dimensional: bool,
}

pub fn read_npy(path: &Path) -> Result<Array2, NpyError> {
    let bytes = std::fs::read(path).map_err(|source| NpyError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_npy(&bytes).map_err(|problem| NpyError::Format {
        path: path.to_path_buf(),
        problem,
    })
}

fn parse_npy(bytes: &[u8]) -> Result<Array2, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (no \\x93NUMPY magic)".into());
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated header".into());
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = std::str::from_utf8(
        bytes
            .get(start..start + header_len)
            .ok_or("truncated header")?,
    )
    .map_err(|_| "header is not text")?;
    let field = |name: &str| -> Result<&str, String> {
        let key = format!("'{name}':");
        let at = header.find(&key).ok_or(format!("header has no {name}"))? + key.len();
        Ok(header[at..].trim_start())
    };
    let descr = field("descr")?;
    let width = if descr.starts_with("'<f8'") {
        8
    } else if descr.starts_with("'<f4'") {
        4
    } else {
        return Err(format!(
            "dtype {} is not supported; use little-endian float64 or float32",
            descr.split(',').next().unwrap_or("")
        ));
    };
    if field("fortran_order")?.starts_with("True") {
        return Err("Fortran order is not supported; save a C-ordered array".into());
    }
    let shape_text = field("shape")?;
    let close = shape_text.find(')').ok_or("bad shape")?;
    let dims: Vec<usize> = shape_text[1..close]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape entry {s:?}"))
        })
        .collect::<Result<_, _>>()?;
    let (rows, cols, one_dimensional) = match dims.as_slice() {
        [n] => (1, *n, true),
        [r, c] => (*r, *c, false),
        _ => {
            return Err(format!(
                "{}-D arrays are not supported; use 1-D or 2-D",
                dims.len()
            ));
        }
    };
    let body = &bytes[start + header_len..];
    if body.len() < rows * cols * width {
        return Err(format!(
            "data is truncated: {} bytes for {rows}×{cols} values",
            body.len()
        ));
    }
    let data = (0..rows * cols)
        .map(|i| {
            let b = &body[i * width..(i + 1) * width];
            if width == 8 {
                f64::from_le_bytes(b.try_into().expect("8 bytes"))
            } else {
                f64::from(f32::from_le_bytes(b.try_into().expect("4 bytes")))
            }
        })
        .collect();
    Ok(Array2 {
        rows,
        cols,
        data,
        one_dimensional,
    })
}

/// Writes little-endian f64, version 1.0, written to a temporary file and renamed so a
/// crash never leaves half a file.
pub fn write_npy(path: &Path, array: &Array2) -> Result<(), NpyError> {
    let shape = if array.one_dimensional {
        format!("({},)", array.cols)
    } else {
        format!("({}, {})", array.rows, array.cols)
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
    // Pad so the data starts at a multiple of 64 bytes; the header ends in a newline.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + array.data.len() * 8);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in &array.data {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let write = || -> std::io::Result<()> {
        let tmp = path.with_extension("npy.partial");
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|source| NpyError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_2d_and_1d() {
        let dir = tempfile::tempdir().unwrap();
        for (rows, cols, one) in [(3, 5, false), (1, 7, true)] {
            let a = Array2 {
                rows,
                cols,
                data: (0..rows * cols).map(|i| i as f64 * 0.5 - 1.0).collect(),
                one_dimensional: one,
            };
            let p = dir.path().join("a.npy");
            write_npy(&p, &a).unwrap();
            assert_eq!(read_npy(&p).unwrap(), a);
        }
    }

    #[test]
    fn reads_numpy_written_f4() {
        // numpy.save of np.array([[1, 2], [3, 4]], dtype='<f4').
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        let mut header = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2), }".to_string();
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        for v in [1.0f32, 2.0, 3.0, 4.0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let a = parse_npy(&bytes).unwrap();
        assert_eq!((a.rows, a.cols), (2, 2));
        assert_eq!(a.data, vec![1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn bad_files_say_why() {
        assert!(parse_npy(b"hello").unwrap_err().contains("magic"));
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        let header = "{'descr': '<i8', 'fortran_order': False, 'shape': (2,), }\n";
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        assert!(parse_npy(&bytes).unwrap_err().contains("not supported"));
    }
}
