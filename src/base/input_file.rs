//! Reading an input file with limits: it must be a regular file (not a device such as
//! `/dev/zero`, a pipe, a socket or a directory), checked on the open file before anything
//! is read (a FIFO is opened without blocking, so naming one cannot hang a command), and
//! no larger than a cap for its kind, so no input can grow a read without bound.

use std::fs::File;
use std::io::{BufReader, Error, ErrorKind, Read};
use std::path::Path;

/// Protocols, rigs, stimulus specs, calibrations: a few kB in practice.
pub const CONFIG_CAP_BYTES: u64 = 4 << 20;
/// Tables and journals (a 252-trial session's `frames.csv` is about 8 MB).
pub const TABLE_CAP_BYTES: u64 = 512 << 20;

/// Images (textures, targets, recorded frames): a 1920×1080 float TIFF is 25 MB.
pub const IMAGE_CAP_BYTES: u64 = 1 << 30;

/// `path` opened for reading, if it is a regular file. The open does not block (a FIFO
/// with no writer would hold a plain `open` forever); the file is then checked and put
/// back in blocking mode.
pub fn open(path: &Path) -> Result<File, Error> {
    use std::os::unix::fs::OpenOptionsExt;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)?;
    if !file.metadata()?.is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            "not a regular file (a device, pipe, socket or directory cannot be an input)",
        ));
    }
    // SAFETY: F_GETFL/F_SETFL on a descriptor this function owns; no memory is passed.
    let fd = std::os::fd::AsRawFd::as_raw_fd(&file);
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    if flags < 0 || unsafe { libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK) } < 0 {
        return Err(Error::last_os_error());
    }
    Ok(file)
}

/// A decoder for the image at `path` (a regular file), its format from the extension or,
/// failing that, from its first bytes.
pub fn image_reader(path: &Path) -> Result<image::ImageReader<BufReader<File>>, Error> {
    let file = open(path)?;
    let mut reader = image::ImageReader::new(BufReader::new(file));
    match image::ImageFormat::from_path(path) {
        Ok(format) => reader.set_format(format),
        Err(_) => reader = reader.with_guessed_format()?,
    }
    reader.limits(image_limits());
    Ok(reader)
}

/// The decoder's limits: no image may allocate more than the image cap.
fn image_limits() -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(IMAGE_CAP_BYTES);
    limits
}

/// The bytes of `path`, if it is a regular file of at most `cap_bytes`.
pub fn read(path: &Path, cap_bytes: u64) -> Result<Vec<u8>, Error> {
    let (file, len) = open_capped(path, cap_bytes)?;
    // The size can change while it is read: never read past the cap.
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(cap_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > cap_bytes {
        return Err(too_large(bytes.len() as u64, cap_bytes));
    }
    Ok(bytes)
}

/// `path` opened as [`open`] does, with its length, if that is at most `cap_bytes`: for
/// a reader that decodes as it reads (and must itself stop at the length it was given).
pub fn open_capped(path: &Path, cap_bytes: u64) -> Result<(File, u64), Error> {
    let file = open(path)?;
    let len = file.metadata()?.len();
    if len > cap_bytes {
        return Err(too_large(len, cap_bytes));
    }
    Ok((file, len))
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

    #[test]
    fn a_fifo_or_a_socket_is_refused_at_once_not_waited_on() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("protocol.toml");
        let c_path = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a NUL-terminated path this test owns.
        assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
        // No writer ever opens it: a blocking open would hang this test.
        let err = read_text(&fifo, CONFIG_CAP_BYTES).unwrap_err();
        assert!(err.to_string().contains("not a regular file"), "{err}");
        assert!(image_reader(&fifo).is_err());
        let socket = dir.path().join("frame.png");
        let _listener = std::os::unix::net::UnixListener::bind(&socket).unwrap();
        assert!(open(&socket).is_err());
        let png = dir.path().join("frame");
        image::GrayImage::new(3, 2)
            .save_with_format(&png, image::ImageFormat::Png)
            .unwrap();
        let decoded = image_reader(&png).unwrap().decode().unwrap();
        assert_eq!((decoded.width(), decoded.height()), (3, 2));
    }
}
