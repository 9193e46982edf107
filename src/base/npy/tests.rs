//! The `.npy` reader and writer against files as numpy writes them.

use super::*;

/// The planes of an in-memory file, or what is wrong with it.
fn parse_npy<T: NpyElement>(bytes: &[u8]) -> Result<NpyPlanes<T>, String> {
    decode_npy(bytes, bytes.len() as u64).map_err(|e| match e {
        Decode::Io(e) => e.to_string(),
        Decode::Format(problem) => problem,
    })
}

/// The one plane of a 1-D or 2-D file.
fn plane(planes: NpyPlanes<f64>) -> Array2<f64> {
    assert_ne!(planes.shape, NpyShape::Stack, "a stack, not a plane");
    planes.planes.into_iter().next().unwrap()
}

fn numpy_file(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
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
            values: Array2::from_shape_fn((rows, cols), |(r, c)| (r * cols + c) as f64 * 0.5 - 1.0),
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
    let planes = parse_npy::<f64>(&numpy_file("<f4", "(2, 2)", &data)).unwrap();
    assert_eq!(planes.shape, NpyShape::Matrix);
    assert_eq!(plane(planes), ndarray::array![[1.0, 2.0], [3.0, 4.0]]);
    // Read as f32 too, for a solver that computes in it.
    let planes = parse_npy::<f32>(&numpy_file("<f4", "(2, 2)", &data)).unwrap();
    assert_eq!(planes.planes[0], ndarray::array![[1.0f32, 2.0], [3.0, 4.0]]);
}

#[test]
fn reads_big_endian_and_fortran_order() {
    // Column-major [1, 3, 2, 4] is the matrix [[1, 2], [3, 4]].
    let data: Vec<u8> = [1.0f64, 3.0, 2.0, 4.0]
        .iter()
        .flat_map(|v| v.to_be_bytes())
        .collect();
    let bytes = in_fortran_order(numpy_file(">f8", "(2, 2)", &data));
    assert_eq!(
        plane(parse_npy(&bytes).unwrap()),
        ndarray::array![[1.0, 2.0], [3.0, 4.0]]
    );
    // A Fortran-order H×W×C stack: element (r, c, k) at r + 2c + 4k.
    let data: Vec<u8> = (0..12).flat_map(|v| f64::from(v).to_le_bytes()).collect();
    let bytes = in_fortran_order(numpy_file("<f8", "(2, 2, 3)", &data));
    let stack = parse_npy::<f64>(&bytes).unwrap();
    assert_eq!(stack.planes[2], ndarray::array![[8.0, 10.0], [9.0, 11.0]]);
}

#[test]
fn a_stack_larger_than_a_band_is_decoded_band_by_band() {
    // 700 rows of 1000 × 3 float64 (24 kB a row) span several 4 MiB bands, the last
    // one short.
    let (h, w, c) = (700usize, 1000usize, 3usize);
    let value = |r: usize, col: usize, k: usize| (r * 7 + col * 3 + k) as f64 * 0.25;
    let mut data = Vec::with_capacity(h * w * c * 8);
    for r in 0..h {
        for col in 0..w {
            for k in 0..c {
                data.extend_from_slice(&value(r, col, k).to_le_bytes());
            }
        }
    }
    let stack = parse_npy::<f64>(&numpy_file("<f8", "(700, 1000, 3)", &data)).unwrap();
    for (k, p) in stack.planes.iter().enumerate() {
        assert_eq!(
            *p,
            Array2::from_shape_fn((h, w), |(r, col)| value(r, col, k))
        );
    }
}

#[test]
fn a_file_that_grew_after_its_length_was_taken_is_refused() {
    let data: Vec<u8> = [1.0f64, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    let mut bytes = numpy_file("<f8", "(2,)", &data);
    let len = bytes.len() as u64;
    bytes.extend_from_slice(&[0; 8]);
    let Err(Decode::Format(problem)) = decode_npy::<f64>(&bytes[..], len) else {
        panic!("a grown file was read")
    };
    assert!(problem.contains("grew"), "{problem}");
}

#[test]
fn an_rgb_stack_is_read_as_planes_and_written_back_whole() {
    // numpy.save of np.arange(12.).reshape(2, 2, 3): pixel (r, c) holds 6r + 3c + k.
    let data: Vec<u8> = (0..12).flat_map(|v| f64::from(v).to_le_bytes()).collect();
    let stack = parse_npy::<f32>(&numpy_file("<f8", "(2, 2, 3)", &data)).unwrap();
    assert_eq!(stack.shape, NpyShape::Stack);
    assert_eq!(stack.planes.len(), 3);
    assert_eq!(stack.planes[1], ndarray::array![[1.0f32, 4.0], [7.0, 10.0]]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rgb.npy");
    write_npy_planes(&path, &stack.planes, NpyShape::Stack).unwrap();
    // Written as numpy.save writes it: C order, float64, the same data bytes.
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.ends_with(&data));
    assert_eq!(parse_npy::<f32>(&bytes).unwrap(), stack);
    // The plain reader refuses a stack with the reason.
    let err = read_npy(&path).unwrap_err().to_string();
    assert!(err.contains("3-D array is not supported here"), "{err}");
    // One plane goes back 1-D or 2-D as it came.
    let row = parse_npy::<f32>(&numpy_file("<f8", "(3,)", &data[..24])).unwrap();
    write_npy_planes(&path, &row.planes, row.shape).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.ends_with(&data[..24]));
    assert_eq!(parse_npy::<f32>(&bytes).unwrap(), row);
    assert!(read_npy(&path).unwrap().one_dimensional);
}

#[test]
fn bad_files_say_why() {
    assert!(parse_npy::<f64>(b"hello").is_err());
    let err = parse_npy::<f64>(&numpy_file("<i8", "(2,)", &[0; 16])).unwrap_err();
    assert!(err.contains("not supported"), "{err}");
    let err = parse_npy::<f64>(&numpy_file("<f8", "(2, 2, 2, 1)", &[0; 64])).unwrap_err();
    assert!(err.contains("4-D"), "{err}");
    let err = parse_npy::<f64>(&numpy_file("<f8", "(3,)", &[0; 16])).unwrap_err();
    assert!(err.contains("16 bytes follow"), "{err}");
    let err = parse_npy::<f64>(&numpy_file("<f8", "(2, 2)", &[0; 40])).unwrap_err();
    assert!(err.contains("40 bytes follow"), "{err}");
}

#[test]
fn a_huge_declared_shape_is_refused_before_allocation() {
    let err = parse_npy::<f64>(&numpy_file("<f8", "(1000000, 1000000)", &[0; 8])).unwrap_err();
    assert!(err.contains("8000000000000 bytes"), "{err}");
    let err = parse_npy::<f64>(&numpy_file(
        "<f8",
        "(18446744073709551615, 18446744073709551615)",
        &[0; 8],
    ))
    .unwrap_err();
    assert!(err.contains("too many"), "{err}");
}
