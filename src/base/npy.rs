//! NumPy `.npy` files (docs/design.md §6) through the maintained `ndarray-npy` crate:
//! float64 or float32, either byte order, C or Fortran order, 1-D or 2-D, and (for
//! [`read_npy_planes`]) H×W×C stacks of planes such as an RGB image. A 1-D array is read
//! as one row and written back 1-D.
//!
//! The file is read under a size cap and its header checked against the bytes that follow
//! before anything the header declares is allocated, so a 200-byte file claiming a
//! 10¹²-element shape is an error, not an allocation abort.

use std::path::{Path, PathBuf};

use ndarray::{Array2, ArrayD, Axis, Ix2, Ix3};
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

/// A file's array: one plane (1-D or 2-D), or an H×W×C stack of C planes.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyPlanes {
    Plane(NpyArray),
    Stack(Vec<Array2<f64>>),
}

/// Reads a 1-D or 2-D array.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    match read_npy_planes(path)? {
        NpyPlanes::Plane(array) => Ok(array),
        NpyPlanes::Stack(_) => Err(NpyError::Format {
            path: path.to_path_buf(),
            problem: "a 3-D array is not supported here; use 1-D or 2-D".into(),
        }),
    }
}

/// Reads a 1-D, 2-D or H×W×C array.
pub fn read_npy_planes(path: &Path) -> Result<NpyPlanes, NpyError> {
    let bytes = input_file::read(path, ARRAY_CAP_BYTES).map_err(|source| NpyError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_npy(&bytes).map_err(|problem| NpyError::Format {
        path: path.to_path_buf(),
        problem,
    })
}

fn parse_npy(bytes: &[u8]) -> Result<NpyPlanes, String> {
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
    let dimensions = header.shape.len();
    if !(1..=3).contains(&dimensions) {
        return Err(format!(
            "{dimensions}-D arrays are not supported; use 1-D, 2-D or H×W×C"
        ));
    }
    let one_dimensional = dimensions == 1;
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
    if dimensions == 3 {
        let stack = values
            .into_dimensionality::<Ix3>()
            .map_err(|e| e.to_string())?;
        return Ok(NpyPlanes::Stack(
            stack
                .axis_iter(Axis(2))
                .map(|plane| plane.as_standard_layout().into_owned())
                .collect(),
        ));
    }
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
    Ok(NpyPlanes::Plane(NpyArray {
        values,
        one_dimensional,
    }))
}

/// Writes C planes of one shape as one H×W×C little-endian float64 array, atomically.
pub fn write_npy_stack(path: &Path, planes: &[Array2<f64>]) -> Result<(), NpyError> {
    let views: Vec<_> = planes.iter().map(|p| p.view()).collect();
    let stack = ndarray::stack(Axis(2), &views).map_err(|e| NpyError::Write {
        path: path.to_path_buf(),
        source: std::io::Error::other(format!("planes of different shapes: {e}")),
    })?;
    write_encoded(path, stack.len(), |bytes| stack.write_npy(bytes))
}

/// Encodes into memory, then replaces `path` whole or not at all.
fn write_encoded(
    path: &Path,
    elements: usize,
    encode: impl FnOnce(&mut Vec<u8>) -> Result<(), ndarray_npy::WriteNpyError>,
) -> Result<(), NpyError> {
    let write_error = |source| NpyError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::with_capacity(128 + elements * 8);
    encode(&mut bytes).map_err(|e| write_error(std::io::Error::other(e.to_string())))?;
    atomic_file::write(path, &bytes).map_err(write_error)
}

/// Writes little-endian float64, replacing `path` whole or not at all.
pub fn write_npy(path: &Path, array: &NpyArray) -> Result<(), NpyError> {
    write_encoded(path, array.values.len(), |bytes| {
        if array.one_dimensional && array.values.nrows() == 1 {
            array.values.row(0).write_npy(bytes)
        } else {
            array.values.write_npy(bytes)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(planes: NpyPlanes) -> NpyArray {
        match planes {
            NpyPlanes::Plane(a) => a,
            NpyPlanes::Stack(_) => panic!("a stack, not a plane"),
        }
    }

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
        let a = plane(parse_npy(&numpy_file("<f4", "(2, 2)", &data)).unwrap());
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
        let a = plane(parse_npy(&bytes).unwrap());
        assert_eq!(a.values, ndarray::array![[1.0, 2.0], [3.0, 4.0]]);
    }

    #[test]
    fn an_rgb_stack_is_read_as_planes_and_written_back_whole() {
        // numpy.save of np.arange(12.).reshape(2, 2, 3): pixel (r, c) holds 6r + 3c + k.
        let data: Vec<u8> = (0..12).flat_map(|v| f64::from(v).to_le_bytes()).collect();
        let NpyPlanes::Stack(planes) = parse_npy(&numpy_file("<f8", "(2, 2, 3)", &data)).unwrap()
        else {
            panic!("a plane, not a stack")
        };
        assert_eq!(planes.len(), 3);
        assert_eq!(planes[1], ndarray::array![[1.0, 4.0], [7.0, 10.0]]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rgb.npy");
        write_npy_stack(&path, &planes).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(parse_npy(&bytes).unwrap(), NpyPlanes::Stack(planes));
        // The plain reader refuses a stack with the reason.
        let err = read_npy(&path).unwrap_err().to_string();
        assert!(err.contains("3-D array is not supported here"), "{err}");
    }

    #[test]
    fn bad_files_say_why() {
        assert!(parse_npy(b"hello").is_err());
        let err = parse_npy(&numpy_file("<i8", "(2,)", &[0; 16])).unwrap_err();
        assert!(err.contains("not supported"), "{err}");
        let err = parse_npy(&numpy_file("<f8", "(2, 2, 2, 1)", &[0; 64])).unwrap_err();
        assert!(err.contains("4-D"), "{err}");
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
