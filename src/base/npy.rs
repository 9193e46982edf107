//! NumPy `.npy` files (docs/design.md §6) through the maintained `ndarray-npy` crate:
//! float64 or float32, either byte order, C or Fortran order, 1-D or 2-D. A 1-D array is
//! read as one row and written back 1-D.
//!
//! The file is read under a size cap and its header checked against the bytes that follow
//! before anything the header declares is allocated, so a 200-byte file claiming a
//! 10¹²-element shape is an error, not an allocation abort.

use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayD, Axis, Ix2};
use ndarray_npy::npy::header::Header;
use ndarray_npy::{ReadNpyExt, WriteNpyExt};

use super::{atomic_file, input_file};

/// Largest `.npy` file read (an 8192 × 8192 float64 array).
pub const ARRAY_CAP_BYTES: u64 = 512 << 20;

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

/// A 2-D float64 array as read from or written to a file (a 1-D file becomes 1 × n).
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    pub values: Array2<f64>,
    /// Whether the file was 1-D (written back the same way).
    pub one_dimensional: bool,
}

pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    let bytes = input_file::read(path, ARRAY_CAP_BYTES).map_err(|source| NpyError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_npy(&bytes).map_err(|problem| NpyError::Format {
        path: path.to_path_buf(),
        problem,
    })
}

fn parse_npy(bytes: &[u8]) -> Result<NpyArray, String> {
    let mut after_header = bytes;
    let header = Header::from_reader(&mut after_header).map_err(|e| e.to_string())?;
    let descriptor = header.type_descriptor.to_string();
    let width = match descriptor.as_str() {
        "'<f8'" | "'>f8'" => 8,
        "'<f4'" | "'>f4'" => 4,
        other => {
            return Err(format!(
                "dtype {other} is not supported; use float64 or float32"
            ));
        }
    };
    let one_dimensional = match header.shape.len() {
        1 => true,
        2 => false,
        n => return Err(format!("{n}-D arrays are not supported; use 1-D or 2-D")),
    };
    let expected = header
        .shape
        .iter()
        .try_fold(width, |acc: usize, &n| acc.checked_mul(n));
    if expected != Some(after_header.len()) {
        return Err(format!(
            "the header declares shape {:?} ({} bytes of data) but {} bytes follow it",
            header.shape,
            expected.map_or("too many".to_string(), |n| n.to_string()),
            after_header.len()
        ));
    }
    let values = if width == 8 {
        ArrayD::<f64>::read_npy(bytes).map_err(|e| e.to_string())?
    } else {
        ArrayD::<f32>::read_npy(bytes)
            .map_err(|e| e.to_string())?
            .mapv(f64::from)
    };
    let values = if one_dimensional {
        values.insert_axis(Axis(0))
    } else {
        values
    };
    let values = values
        .into_dimensionality::<Ix2>()
        .map_err(|e| e.to_string())?
        .as_standard_layout()
        .into_owned();
    Ok(NpyArray {
        values,
        one_dimensional,
    })
}

/// Writes little-endian float64, replacing `path` whole or not at all.
pub fn write_npy(path: &Path, array: &NpyArray) -> Result<(), NpyError> {
    let write_error = |source| NpyError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::with_capacity(128 + array.values.len() * 8);
    let encoded = if array.one_dimensional && array.values.nrows() == 1 {
        array.values.row(0).write_npy(&mut bytes)
    } else {
        array.values.write_npy(&mut bytes)
    };
    encoded.map_err(|e| write_error(std::io::Error::other(e.to_string())))?;
    atomic_file::write(path, &bytes).map_err(write_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numpy_file(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(data);
        bytes
    }

    /// The same file with `'fortran_order': True` (same length: "True " for "False").
    fn in_fortran_order(mut bytes: Vec<u8>) -> Vec<u8> {
        let at = bytes.windows(5).position(|w| w == b"False").unwrap();
        bytes.splice(at..at + 5, *b"True ");
        bytes
    }

    #[test]
    fn round_trip_2d_and_1d() {
        let dir = tempfile::tempdir().unwrap();
        for (rows, cols, one) in [(3, 5, false), (1, 7, true), (1, 7, false)] {
            let a = NpyArray {
                values: Array2::from_shape_fn((rows, cols), |(r, c)| {
                    (r * cols + c) as f64 * 0.5 - 1.0
                }),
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
        let data: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let a = parse_npy(&numpy_file("<f4", "(2, 2)", &data)).unwrap();
        assert_eq!(a.values, ndarray::array![[1.0, 2.0], [3.0, 4.0]]);
        assert!(!a.one_dimensional);
    }

    #[test]
    fn reads_big_endian_and_fortran_order() {
        // Column-major [1, 3, 2, 4] is the matrix [[1, 2], [3, 4]].
        let data: Vec<u8> = [1.0f64, 3.0, 2.0, 4.0]
            .iter()
            .flat_map(|v| v.to_be_bytes())
            .collect();
        let bytes = in_fortran_order(numpy_file(">f8", "(2, 2)", &data));
        let a = parse_npy(&bytes).unwrap();
        assert_eq!(a.values, ndarray::array![[1.0, 2.0], [3.0, 4.0]]);
    }

    #[test]
    fn bad_files_say_why() {
        assert!(parse_npy(b"hello").is_err());
        let err = parse_npy(&numpy_file("<i8", "(2,)", &[0; 16])).unwrap_err();
        assert!(err.contains("not supported"), "{err}");
        let err = parse_npy(&numpy_file("<f8", "(2, 2, 2)", &[0; 64])).unwrap_err();
        assert!(err.contains("3-D"), "{err}");
        let err = parse_npy(&numpy_file("<f8", "(3,)", &[0; 16])).unwrap_err();
        assert!(err.contains("16 bytes follow"), "{err}");
        let err = parse_npy(&numpy_file("<f8", "(2, 2)", &[0; 40])).unwrap_err();
        assert!(err.contains("40 bytes follow"), "{err}");
    }

    #[test]
    fn a_huge_declared_shape_is_refused_before_allocation() {
        let err = parse_npy(&numpy_file("<f8", "(1000000, 1000000)", &[0; 8])).unwrap_err();
        assert!(err.contains("8000000000000 bytes"), "{err}");
        let err = parse_npy(&numpy_file(
            "<f8",
            "(18446744073709551615, 18446744073709551615)",
            &[0; 8],
        ))
        .unwrap_err();
        assert!(err.contains("too many"), "{err}");
    }
}
