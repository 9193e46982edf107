//! Reading an input file with limits: it must be a regular file (not a device such as
//! `/dev/zero`, a pipe or a directory) and no larger than a cap for its kind, checked
//! before its contents are read, so no input can grow a read without bound.

use std::io::{Error, ErrorKind, Read};
use std::path::Path;

/// Protocols, rigs, stimulus specs, calibrations: a few kB in practice.
pub const CONFIG_CAP_BYTES: u64 = 4 << 20;
/// Tables and journals (a 252-trial session's `frames.csv` is about 8 MB).
pub const TABLE_CAP_BYTES: u64 = 512 << 20;

/// The bytes of `path`, if it is a regular file of at most `cap_bytes`.
pub fn read(path: &Path, cap_bytes: u64) -> Result<Vec<u8>, Error> {
    let file = std::fs::File::open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            "not a regular file (a device, pipe or directory cannot be an input)",
        ));
    }
    if meta.len() > cap_bytes {
        return Err(too_large(meta.len(), cap_bytes));
    }
    // The size can change while it is read: never read past the cap.
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > cap_bytes {
        return Err(too_large(bytes.len() as u64, cap_bytes));
    }
    Ok(bytes)
}

/// The text of `path` under the same limits; invalid UTF-8 is an error.
pub fn read_text(path: &Path, cap_bytes: u64) -> Result<String, Error> {
    String::from_utf8(read(path, cap_bytes)?)
        .map_err(|e| Error::new(ErrorKind::InvalidData, format!("not UTF-8 text: {e}")))
}

fn too_large(len: u64, cap_bytes: u64) -> Error {
    Error::new(
        ErrorKind::InvalidInput,
        format!(
            "{len} bytes, more than the {} MiB this kind of file may have",
            cap_bytes >> 20
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_directories_and_oversized_files_are_refused() {
        let err = read(Path::new("/dev/zero"), CONFIG_CAP_BYTES).unwrap_err();
        assert!(err.to_string().contains("not a regular file"), "{err}");
        let dir = tempfile::tempdir().unwrap();
        assert!(read(dir.path(), CONFIG_CAP_BYTES).is_err());
        let big = dir.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; 2048]).unwrap();
        let err = read(&big, 1024).unwrap_err();
        assert!(err.to_string().contains("2048 bytes"), "{err}");
        assert_eq!(read(&big, 4096).unwrap().len(), 2048);
        std::fs::write(&big, [0xff, 0xfe]).unwrap();
        assert!(read_text(&big, 4096).is_err());
    }
}
