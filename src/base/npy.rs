//! NumPy `.npy` files (docs/design.md §6) through the maintained `ndarray-npy` crate:
//! float64 or float32, either byte order, C or Fortran order, 1-D or 2-D, and (for
//! [`read_npy_planes`]) H×W×C stacks of planes such as an RGB image. A 1-D array is read
//! as one row and written back 1-D.
//!
//! The file is read under a size cap and its header checked against the bytes that follow
//! before anything the header declares is allocated, so a 200-byte file claiming a
//! 10¹²-element shape is an error, not an allocation abort.

use std::borrow::Borrow;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use ndarray::Array2;
use ndarray_npy::npy::header::{Header, Layout};
use ndarray_npy::{WritableElement, WriteNpyExt};
use rayon::prelude::*;

use super::atomic_file::{self, Survives};
use super::file_error::FileError;
use super::input_file;

/// Largest `.npy` file read (an 8192 × 8192 float64 array).
const ARRAY_CAP_BYTES: u64 = 512 << 20;

/// What is wrong with an `.npy` file.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error(transparent)]
    File(#[from] FileError),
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

/// How a file's planes sit in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NpyShape {
    /// A 1-D array: one plane of one row.
    Row,
    /// A 2-D array: one plane.
    Matrix,
    /// An H×W×C array: C planes, interleaved pixel by pixel.
    Stack,
}

/// A file's planes in the element type the caller computes in, and how they sat in it.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyPlanes<T> {
    pub planes: Vec<Array2<T>>,
    pub shape: NpyShape,
}

/// An element type the planes are decoded into, straight from the file's bytes.
pub trait NpyElement: Copy + Default + Send + Sync {
    fn from_f64(value: f64) -> Self;
    fn from_f32(value: f32) -> Self;
}

impl NpyElement for f64 {
    fn from_f64(value: f64) -> f64 {
        value
    }
    fn from_f32(value: f32) -> f64 {
        f64::from(value)
    }
}

impl NpyElement for f32 {
    fn from_f64(value: f64) -> f32 {
        value as f32
    }
    fn from_f32(value: f32) -> f32 {
        value
    }
}

/// The element encodings read.
#[derive(Clone, Copy)]
enum Dtype {
    F8 { big_endian: bool },
    F4 { big_endian: bool },
}

impl Dtype {
    fn width(self) -> usize {
        match self {
            Dtype::F8 { .. } => 8,
            Dtype::F4 { .. } => 4,
        }
    }

    #[inline(always)]
    fn element<T: NpyElement>(self, data: &[u8], index: usize) -> T {
        match self {
            Dtype::F8 { big_endian } => {
                let b: [u8; 8] = data[index * 8..index * 8 + 8].try_into().expect("8 bytes");
                T::from_f64(if big_endian {
                    f64::from_be_bytes(b)
                } else {
                    f64::from_le_bytes(b)
                })
            }
            Dtype::F4 { big_endian } => {
                let b: [u8; 4] = data[index * 4..index * 4 + 4].try_into().expect("4 bytes");
                T::from_f32(if big_endian {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                })
            }
        }
    }
}

/// Reads a 1-D or 2-D array.
pub fn read_npy(path: &Path) -> Result<NpyArray, NpyError> {
    let NpyPlanes { mut planes, shape } = read_npy_planes::<f64>(path)?;
    match shape {
        NpyShape::Stack => Err(NpyError::Format {
            path: path.to_path_buf(),
            problem: "a 3-D array is not supported here; use 1-D or 2-D".into(),
        }),
        NpyShape::Row | NpyShape::Matrix => Ok(NpyArray {
            values: planes.remove(0),
            one_dimensional: shape == NpyShape::Row,
        }),
    }
}

/// Reads a 1-D, 2-D or H×W×C array as planes of `T`, decoded straight from the file's
/// bytes into each plane's row-major layout. A C-order file is read a band of rows at a
/// time (never held whole), a Fortran-order one whole.
pub fn read_npy_planes<T: NpyElement>(path: &Path) -> Result<NpyPlanes<T>, NpyError> {
    let (file, len) =
        input_file::open_capped(path, ARRAY_CAP_BYTES).map_err(|e| Decode::Io(e).at(path))?;
    decode_npy(file.take(len + 1), len).map_err(|e| e.at(path))
}

/// Why a decode failed: the reader, or what it read.
enum Decode {
    Io(std::io::Error),
    Format(String),
}

impl Decode {
    fn at(self, path: &Path) -> NpyError {
        let path = path.to_path_buf();
        match self {
            Decode::Io(source) => NpyError::File(FileError::read(&path, source)),
            Decode::Format(problem) => NpyError::Format { path, problem },
        }
    }
}

impl From<std::io::Error> for Decode {
    fn from(e: std::io::Error) -> Decode {
        Decode::Io(e)
    }
}

impl From<String> for Decode {
    fn from(problem: String) -> Decode {
        Decode::Format(problem)
    }
}

/// Counts the bytes read through it (the header's length, which the header does not say).
struct Counting<R> {
    inner: R,
    count: u64,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count += n as u64;
        Ok(n)
    }
}

/// What a file's header says, checked against the length of the data that follows it.
struct FileLayout {
    dtype: Dtype,
    /// Rows, columns and planes.
    size: PlanesSize,
    shape: NpyShape,
    fortran: bool,
    data_bytes: u64,
}

/// Rows, columns and planes of an array.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlanesSize {
    pub h: usize,
    pub w: usize,
    pub planes: usize,
}

/// The header of a file of `len` bytes from `reader`, which is left at its data.
fn read_header<R: Read>(reader: &mut Counting<R>, len: u64) -> Result<FileLayout, Decode> {
    let header = Header::from_reader(&mut *reader).map_err(|e| e.to_string())?;
    let dtype = match header.type_descriptor.to_string().as_str() {
        "'<f8'" => Dtype::F8 { big_endian: false },
        "'>f8'" => Dtype::F8 { big_endian: true },
        "'<f4'" => Dtype::F4 { big_endian: false },
        "'>f4'" => Dtype::F4 { big_endian: true },
        other => {
            return Err(format!("dtype {other} is not supported; use float64 or float32").into());
        }
    };
    let (h, w, c, shape) = match header.shape[..] {
        [n] => (1, n, 1, NpyShape::Row),
        [h, w] => (h, w, 1, NpyShape::Matrix),
        [h, w, c] => (h, w, c, NpyShape::Stack),
        ref other => {
            return Err(format!(
                "{}-D arrays are not supported; use 1-D, 2-D or H×W×C",
                other.len()
            )
            .into());
        }
    };
    let expected = header
        .shape
        .iter()
        .try_fold(dtype.width(), |acc: usize, &n| acc.checked_mul(n));
    let following = len.saturating_sub(reader.count);
    if expected.map(|n| n as u64) != Some(following) {
        return Err(format!(
            "the header declares shape {:?} ({} bytes of data) but {following} bytes follow it",
            header.shape,
            expected.map_or("too many".to_string(), |n| n.to_string()),
        )
        .into());
    }
    Ok(FileLayout {
        dtype,
        size: PlanesSize { h, w, planes: c },
        shape,
        fortran: header.layout.is_fortran(),
        data_bytes: following,
    })
}

/// The size of the array in `path` from its header alone (checked against the file's
/// length), for a caller that prepares its work while [`read_npy_planes`] reads.
pub fn read_npy_size(path: &Path) -> Result<PlanesSize, NpyError> {
    let (file, len) =
        input_file::open_capped(path, ARRAY_CAP_BYTES).map_err(|e| Decode::Io(e).at(path))?;
    let mut reader = Counting {
        inner: std::io::BufReader::new(file),
        count: 0,
    };
    read_header(&mut reader, len)
        .map(|layout| layout.size)
        .map_err(|e| e.at(path))
}

/// Decodes an `.npy` of `len` bytes from `reader`.
fn decode_npy<T: NpyElement>(reader: impl Read, len: u64) -> Result<NpyPlanes<T>, Decode> {
    let mut reader = Counting {
        inner: reader,
        count: 0,
    };
    let FileLayout {
        dtype,
        size: PlanesSize { h, w, planes: c },
        shape,
        fortran,
        data_bytes,
    } = read_header(&mut reader, len)?;
    // Only now, with the data's size known to be the file's, is anything allocated.
    let mut planes: Vec<Vec<T>> = (0..c).map(|_| vec![T::default(); h * w]).collect();
    let row_bytes = w * c * dtype.width();
    if fortran {
        // Element (r, col, k) at r + col·h + k·h·w: r runs fastest, so no band of rows is
        // contiguous; read whole.
        let mut data = vec![0u8; data_bytes as usize];
        reader.read_exact(&mut data)?;
        for (k, plane) in planes.iter_mut().enumerate() {
            plane
                .par_chunks_mut(w.max(1))
                .enumerate()
                .for_each(|(r, row)| {
                    for (col, value) in row.iter_mut().enumerate() {
                        *value = dtype.element(&data, r + col * h + k * h * w);
                    }
                });
        }
    } else if row_bytes > 0 {
        // Element (r, col, k) at (r·w + col)·c + k: a band of rows is contiguous. (No
        // band when rows are empty: nothing to read.)
        let band_rows = band_rows(row_bytes, h);
        let mut band = vec![0u8; band_rows * row_bytes];
        for r0 in (0..h).step_by(band_rows) {
            let band = &mut band[..band_rows.min(h - r0) * row_bytes];
            reader.read_exact(band)?;
            decode_rows(&mut planes, dtype, (w, c), r0, band);
        }
    }
    // The file must end where the header said: one that grew while it was read is not
    // the file whose length was checked.
    if reader.read(&mut [0u8; 1])? != 0 {
        return Err(
            "the file grew while it was read; read it again when it is complete"
                .to_string()
                .into(),
        );
    }
    let planes = planes
        .into_iter()
        .map(|plane| Array2::from_shape_vec((h, w), plane).map_err(|e| e.to_string()))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(NpyPlanes { planes, shape })
}

/// Rows `r0..` of a C-order file's planes from `band`, the bytes of whole rows of `w`
/// pixels of `c` elements.
fn decode_rows<T: NpyElement>(
    planes: &mut [Vec<T>],
    dtype: Dtype,
    (w, c): (usize, usize),
    r0: usize,
    band: &[u8],
) {
    let row_bytes = w * c * dtype.width();
    let rows = band.len() / row_bytes;
    let mut out: Vec<Vec<&mut [T]>> = (0..rows).map(|_| Vec::with_capacity(c)).collect();
    for plane in planes.iter_mut() {
        for (i, row) in plane[r0 * w..(r0 + rows) * w].chunks_mut(w).enumerate() {
            out[i].push(row);
        }
    }
    out.par_iter_mut()
        .zip(band.par_chunks(row_bytes))
        .for_each(|(row, bytes)| {
            for col in 0..w {
                for (k, plane_row) in row.iter_mut().enumerate() {
                    plane_row[col] = dtype.element(bytes, col * c + k);
                }
            }
        });
}

/// Writes planes of one shape as little-endian float64, replacing `path` whole or not at
/// all (not synced: a result made again from its inputs, see [`Survives::KilledWriter`]):
/// one plane as 1-D (`Row`, of one row) or 2-D, C planes as H×W×C. Encoded a band of
/// rows at a time into the file, so the array is never held whole a second time.
pub fn write_npy_planes<T: Copy + Into<f64> + Sync, P: Borrow<Array2<T>>>(
    path: &Path,
    planes: &[P],
    shape: NpyShape,
) -> Result<(), NpyError> {
    let error = |source| NpyError::File(FileError::write(path, source));
    let planes: Vec<&Array2<T>> = planes.iter().map(Borrow::borrow).collect();
    let first = planes
        .first()
        .ok_or_else(|| error(std::io::Error::other("no planes to write")))?;
    let (h, w) = first.dim();
    if let Some(other) = planes.iter().find(|p| p.dim() != (h, w)) {
        return Err(error(std::io::Error::other(format!(
            "planes of different shapes: {h}×{w} and {}×{}",
            other.nrows(),
            other.ncols()
        ))));
    }
    let c = planes.len();
    let dims = match shape {
        NpyShape::Row if h == 1 && c == 1 => vec![w],
        NpyShape::Row | NpyShape::Matrix if c == 1 => vec![h, w],
        NpyShape::Stack => vec![h, w, c],
        NpyShape::Row | NpyShape::Matrix => {
            return Err(error(std::io::Error::other(format!(
                "{c} planes cannot be written as one {shape:?}"
            ))));
        }
    };
    let header = Header {
        type_descriptor: <f64 as WritableElement>::type_descriptor(),
        layout: Layout::Standard,
        shape: dims,
    };
    let planes: Vec<_> = planes.iter().map(|p| p.as_standard_layout()).collect();
    let pixels: Vec<&[T]> = planes
        .iter()
        .map(|p| p.as_slice().expect("a standard-layout plane"))
        .collect();
    let row_bytes = w * c * 8;
    let band_rows = band_rows(row_bytes, h);
    atomic_file::write_with(path, Survives::KilledWriter, |file| {
        header
            .write(&mut *file)
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        let mut band = vec![0u8; band_rows * row_bytes];
        for r0 in (0..h).step_by(band_rows) {
            let band = &mut band[..band_rows.min(h - r0) * row_bytes];
            band.par_chunks_mut(row_bytes.max(1))
                .enumerate()
                .for_each(|(i, out)| {
                    let r = r0 + i;
                    for (pixel, out) in out.chunks_exact_mut(c * 8).enumerate() {
                        for (plane, out) in pixels.iter().zip(out.chunks_exact_mut(8)) {
                            out.copy_from_slice(&plane[r * w + pixel].into().to_le_bytes());
                        }
                    }
                });
            file.write_all(band)?;
        }
        Ok(())
    })
    .map_err(error)
}

/// Bytes decoded or encoded per read or write of a band of rows.
const BAND_BYTES: usize = 4 << 20;

/// Rows of `row_bytes` each in a band: as many as fit in [`BAND_BYTES`], at least one, at
/// most the array's `h` (at least 1).
fn band_rows(row_bytes: usize, h: usize) -> usize {
    (BAND_BYTES / row_bytes.max(1)).clamp(1, h.max(1))
}

/// Writes little-endian float64, replacing `path` whole or not at all.
pub fn write_npy(path: &Path, array: &NpyArray) -> Result<(), NpyError> {
    let write_error = |source| NpyError::File(FileError::write(path, source));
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
mod tests;
