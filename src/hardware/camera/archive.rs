//! A session's frames packed into one lossless file: `SESSION/frames.tiff` beside
//! `SESSION/frames/`, a multi-page TIFF (BigTIFF past 4 GiB), one grey page per frame in
//! the frame index's order, Deflate with the horizontal predictor, each page's
//! ImageDescription the name of the PNG it holds. Python (`tifffile.imread`), MATLAB
//! (`tiffreadVolume`, `Tiff`) and R (`tiff::readTIFF(all = TRUE)`) read it as it is;
//! docs/design.md §6 says why TIFF and what it costs.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use tiff::decoder::{Decoder, DecodingResult};
use tiff::encoder::{Compression, DeflateLevel, Predictor, TiffEncoder, TiffKind, colortype};
use tiff::tags::Tag;

use super::{FrameError, GrayFrame, Pixels};
use crate::base::atomic_file::{self, Survives};

/// What the first page's Software tag says, so a TIFF that happens to sit beside a
/// frame directory is not taken for its archive.
const SOFTWARE: &str = "accom frame archive 1";

/// Where the archive of the frame directory `frames_dir` lives: `frames.tiff` beside it.
pub fn archive_path(frames_dir: &Path) -> PathBuf {
    frames_dir.with_extension("tiff")
}

/// An opened archive: the file names of its pages, readable in any order from any thread.
#[derive(Debug)]
pub struct FrameArchive {
    path: PathBuf,
    names: Vec<String>,
    /// Decoders that know where the pages they have passed start; one per reading thread.
    decoders: Mutex<Vec<Decoder<BufReader<File>>>>,
}

fn tiff_error(path: &Path, e: impl std::fmt::Display) -> FrameError {
    FrameError::Decode {
        path: path.to_path_buf(),
        problem: e.to_string(),
    }
}

impl FrameArchive {
    fn decoder(path: &Path) -> Result<Decoder<BufReader<File>>, FrameError> {
        let file = File::open(path).map_err(|source| FrameError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Decoder::new(BufReader::new(file)).map_err(|e| tiff_error(path, e))
    }

    /// Opens `path` if it is an accom frame archive (`Ok(None)` for a TIFF another tool
    /// wrote), reading the name of every page.
    pub fn open(path: &Path) -> Result<Option<Self>, FrameError> {
        let mut decoder = Self::decoder(path)?;
        let ours = decoder
            .find_tag(Tag::Software)
            .map_err(|e| tiff_error(path, e))?
            .and_then(|v| v.into_string().ok())
            .is_some_and(|s| s == SOFTWARE);
        if !ours {
            return Ok(None);
        }
        let mut names = Vec::new();
        loop {
            let name = decoder
                .get_tag_ascii_string(Tag::ImageDescription)
                .map_err(|e| tiff_error(path, format!("page {}: {e}", names.len())))?;
            names.push(name);
            if !decoder.more_images() {
                break;
            }
            decoder
                .next_image()
                .map_err(|e| tiff_error(path, format!("page {}: {e}", names.len())))?;
        }
        Ok(Some(FrameArchive {
            path: path.to_path_buf(),
            names,
            decoders: Mutex::new(vec![decoder]),
        }))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The PNG file name each page holds, in page order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Reads page `page`.
    pub fn load(&self, page: usize) -> Result<GrayFrame, FrameError> {
        let error = |e: String| tiff_error(&self.path, format!("page {page}: {e}"));
        let pooled = self.decoders.lock().ok().and_then(|mut pool| pool.pop());
        let mut decoder = match pooled {
            Some(d) => d,
            None => Self::decoder(&self.path)?,
        };
        decoder
            .seek_to_image(page)
            .map_err(|e| error(e.to_string()))?;
        let (width, height) = decoder.dimensions().map_err(|e| error(e.to_string()))?;
        let pixels = match decoder.read_image().map_err(|e| error(e.to_string()))? {
            DecodingResult::U8(p) => Pixels::U8(p),
            DecodingResult::U16(p) => Pixels::U16(p),
            _ => return Err(error("not an 8- or 16-bit grey page".into())),
        };
        let (width, height) = (width as usize, height as usize);
        let samples = match &pixels {
            Pixels::U8(p) => p.len(),
            Pixels::U16(p) => p.len(),
        };
        if samples != width * height {
            return Err(error(format!("{samples} samples for {width}×{height}")));
        }
        if let Ok(mut pool) = self.decoders.lock() {
            pool.push(decoder);
        }
        Ok(GrayFrame {
            width,
            height,
            pixels,
        })
    }
}

/// Classic TIFF addresses 4 GiB; past this many bytes of samples (compression is not
/// counted on) the archive is a BigTIFF.
const CLASSIC_LIMIT_BYTES: u64 = 3 << 30;

/// Writes `frames` (each its PNG name and a reader of its pixels), in order, to `path`
/// atomically and synced: a crash leaves no archive or a whole one. `progress` is called
/// with the count of frames written. `bytes_of_samples` decides classic TIFF or BigTIFF.
pub fn write_archive(
    path: &Path,
    names: &[String],
    bytes_of_samples: u64,
    load: &(dyn Fn(usize) -> Result<GrayFrame, FrameError> + Sync),
    progress: &dyn Fn(usize),
) -> Result<(), FrameError> {
    let write_error = |source| FrameError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut failure: Option<FrameError> = None;
    let written = atomic_file::write_with(path, Survives::PowerLoss, |file| {
        let out = BufWriter::with_capacity(1 << 20, file);
        let pages = if bytes_of_samples < CLASSIC_LIMIT_BYTES {
            TiffEncoder::new(out).map(|e| write_pages(e, names, load, progress))
        } else {
            TiffEncoder::new_big(out).map(|e| write_pages(e, names, load, progress))
        };
        match pages {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => {
                failure = Some(e);
                Err(std::io::Error::other("a frame could not be packed"))
            }
            Err(e) => Err(std::io::Error::other(e.to_string())),
        }
    });
    match (written, failure) {
        (_, Some(e)) => Err(e),
        (Err(e), None) => Err(write_error(e)),
        (Ok(()), None) => Ok(()),
    }
}

/// Frames decoded ahead of the encoder, in parallel, so decoding PNG does not wait on
/// compression.
const DECODE_BATCH: usize = 16;

fn write_pages<W: std::io::Write + std::io::Seek, K: TiffKind>(
    encoder: TiffEncoder<W, K>,
    names: &[String],
    load: &(dyn Fn(usize) -> Result<GrayFrame, FrameError> + Sync),
    progress: &dyn Fn(usize),
) -> Result<(), FrameError> {
    use rayon::prelude::*;
    let mut encoder = encoder
        .with_compression(Compression::Deflate(DeflateLevel::Fast))
        .with_predictor(Predictor::Horizontal);
    let encode_error = |name: &str, e: tiff::TiffError| FrameError::Decode {
        path: PathBuf::from(name),
        problem: format!("cannot pack into the archive: {e}"),
    };
    let mut done = 0;
    for batch in (0..names.len()).collect::<Vec<_>>().chunks(DECODE_BATCH) {
        let frames: Vec<Result<GrayFrame, FrameError>> =
            batch.par_iter().map(|&i| load(i)).collect();
        for (&i, frame) in batch.iter().zip(frames) {
            let frame = frame?;
            let name = names[i].as_str();
            let (w, h) = (frame.width as u32, frame.height as u32);
            let e = |e| encode_error(name, e);
            match &frame.pixels {
                Pixels::U8(p) => {
                    let mut image = encoder.new_image::<colortype::Gray8>(w, h).map_err(e)?;
                    tag_page(&mut image, name, i == 0).map_err(e)?;
                    image.rows_per_strip(h).map_err(e)?;
                    image.write_data(p).map_err(e)?;
                }
                Pixels::U16(p) => {
                    let mut image = encoder.new_image::<colortype::Gray16>(w, h).map_err(e)?;
                    tag_page(&mut image, name, i == 0).map_err(e)?;
                    image.rows_per_strip(h).map_err(e)?;
                    image.write_data(p).map_err(e)?;
                }
            }
            done += 1;
            progress(done);
        }
    }
    Ok(())
}

/// The page's PNG name, and on the first page what wrote the file.
fn tag_page<W: std::io::Write + std::io::Seek, C: colortype::ColorType, K: TiffKind>(
    image: &mut tiff::encoder::ImageEncoder<'_, W, C, K>,
    name: &str,
    first: bool,
) -> tiff::TiffResult<()> {
    image.encoder().write_tag(Tag::ImageDescription, name)?;
    if first {
        image.encoder().write_tag(Tag::Software, SOFTWARE)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::camera::image_dir::{ImageDir, list_frame_files, recorder_file_name};

    fn frame(k: usize, deep: bool) -> GrayFrame {
        let (width, height) = (37, 23);
        let value = |i: usize| (i * 7 + k * 13) % 251;
        GrayFrame {
            width,
            height,
            pixels: match deep {
                false => Pixels::U8((0..width * height).map(|i| value(i) as u8).collect()),
                true => Pixels::U16(
                    (0..width * height)
                        .map(|i| (value(i) * 257 + k) as u16)
                        .collect(),
                ),
            },
        }
    }

    fn pack(path: &Path, frames: &[GrayFrame], names: &[String], bytes_of_samples: u64) {
        write_archive(
            path,
            names,
            bytes_of_samples,
            &|i| Ok(frames[i].clone()),
            &|_| {},
        )
        .unwrap();
    }

    #[test]
    fn pages_read_back_as_written_in_classic_and_big_tiff() {
        let dir = tempfile::tempdir().unwrap();
        for (deep, bytes_of_samples) in [(false, 0), (true, 0), (false, CLASSIC_LIMIT_BYTES)] {
            let frames: Vec<GrayFrame> = (0..5).map(|k| frame(k, deep)).collect();
            let names: Vec<String> = (0..5).map(|k| format!("f{k}.png")).collect();
            let path = dir.path().join("frames.tiff");
            pack(&path, &frames, &names, bytes_of_samples);
            let big = std::fs::read(&path).unwrap()[2..4] == [43, 0];
            assert_eq!(
                big,
                bytes_of_samples >= CLASSIC_LIMIT_BYTES,
                "BigTIFF past the limit"
            );
            let archive = FrameArchive::open(&path).unwrap().unwrap();
            assert_eq!(archive.names(), names.as_slice());
            // Out of order, as extraction's parallel chunks read them.
            for k in [3, 0, 4, 1, 2, 4] {
                assert_eq!(
                    archive.load(k).unwrap(),
                    frames[k],
                    "page {k}, 16-bit {deep}"
                );
            }
            assert!(archive.load(5).is_err());
        }
    }

    #[test]
    fn a_tiff_another_tool_wrote_is_not_taken_for_an_archive() {
        let dir = tempfile::tempdir().unwrap();
        let frames_dir = dir.path().join("clip");
        std::fs::create_dir(&frames_dir).unwrap();
        image::GrayImage::from_raw(4, 3, vec![9; 12])
            .unwrap()
            .save(frames_dir.join("a.png"))
            .unwrap();
        image::GrayImage::from_raw(4, 3, vec![1; 12])
            .unwrap()
            .save(archive_path(&frames_dir))
            .unwrap();
        assert!(
            FrameArchive::open(&archive_path(&frames_dir))
                .unwrap()
                .is_none()
        );
        let listed = list_frame_files(&frames_dir).unwrap();
        assert_eq!(listed, [frames_dir.join("a.png")]);
    }

    #[test]
    fn a_directory_reads_removed_frames_from_its_archive() {
        let dir = tempfile::tempdir().unwrap();
        let frames_dir = dir.path().join("frames");
        std::fs::create_dir(&frames_dir).unwrap();
        let frames: Vec<GrayFrame> = (0..6).map(|k| frame(k, false)).collect();
        let names: Vec<String> = (0..6)
            .map(|k| recorder_file_name(k as u64, k as u64 * 33_333_333))
            .collect();
        for (f, name) in frames.iter().zip(&names) {
            let Pixels::U8(p) = &f.pixels else {
                unreachable!()
            };
            image::GrayImage::from_raw(f.width as u32, f.height as u32, p.clone())
                .unwrap()
                .save(frames_dir.join(name))
                .unwrap();
        }
        let before = ImageDir::open(&frames_dir, None).unwrap();
        pack(&archive_path(&frames_dir), &frames, &names, 0);
        // Half the files removed, as an interrupted `--remove-frames` leaves them.
        for name in names.iter().step_by(2) {
            std::fs::remove_file(frames_dir.join(name)).unwrap();
        }
        let after = ImageDir::open(&frames_dir, None).unwrap();
        assert_eq!(after.entries(), before.entries());
        for (k, frame) in frames.iter().enumerate() {
            assert_eq!(after.archived(k), k % 2 == 0);
            assert_eq!(after.load(k).unwrap(), *frame);
        }
    }
}
