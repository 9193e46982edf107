//! Records frames into a session's `frames/` directory, append-only and crash-safe.
//!
//! Each frame becomes one PNG named `{sequence:09}_{t_ns:016}.png`, written under a hidden
//! temporary name and renamed when complete, then appended to `timestamps.csv`. A killed
//! recording therefore loses at most the frame in flight, and because the names carry the
//! sequence number and capture time, [`rebuild_index`] can restore the index by scanning.
//! Durability: a batch of frames (what waited in the queue, up to 16) is written, made
//! durable by one flush of the file system, then renamed; the index and the directory are
//! synced at every [`FrameRecorder::sync`] (each trial's end), so a power cut loses at
//! most the frames since the last trial boundary.
//! Encoding runs on a worker thread behind a bounded queue, so the capture loop never
//! blocks on the disk; a full queue drops the frame and counts it.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use rayon::prelude::*;

use crate::base::columns::{Column, sidecar_json, sidecar_path};

use super::image_dir::{
    FrameEntry, TIMESTAMPS_FILE, list_frame_files, parse_recorder_name, recorder_file_name,
};
use super::{Frame, FrameError, GrayFrame, Pixels};

/// A `timestamps.csv` row as the recorder writes it (read back as
/// [`super::image_dir::IndexRow`]).
#[derive(serde::Serialize)]
struct IndexRecord<'a> {
    frame: u64,
    /// Seconds to the nanosecond.
    t_s: String,
    sequence: u64,
    file: &'a str,
}

impl<'a> IndexRecord<'a> {
    fn new(frame: u64, t_ns: u64, sequence: u64, file: &'a str) -> Self {
        IndexRecord {
            frame,
            t_s: format!("{:.9}", t_ns as f64 * 1e-9),
            sequence,
            file,
        }
    }
}

const INDEX_HEADER: &str = "frame,t_s,sequence,file\n";
/// The index's columns, for its sidecar `timestamps.json`.
const INDEX_COLUMNS: &[Column] = &[
    Column::plain("frame", "Position of the frame in name order, from 0."),
    Column::with_units(
        "t_s",
        "s",
        "Capture time on the session clock (0 at session start).",
    ),
    Column::plain(
        "sequence",
        "The camera's frame counter; a gap is a frame the camera or the recorder dropped.",
    ),
    Column::plain("file", "The frame's file name in this folder."),
];
/// Frames encoded together on the worker (in parallel) when the queue has backed up.
const MAX_BATCH: usize = 16;

/// How recorded frames are stored: both are PNG any viewer opens.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum FrameCompression {
    /// The fast deflate setting: about 57 % of the raw size, but decoding a 640×480 frame
    /// (0.6–0.8 ms) costs more than measuring it.
    Fast,
    /// Stored (deflate without compression): the raw size plus headers, decoded at memory
    /// speed (0.05 ms), so extraction runs as fast as the detector.
    #[default]
    Stored,
}

/// Encodes a frame as PNG (the recorder must keep up with 30 Hz while a session runs; see
/// docs/extraction.md for the size each setting costs).
pub fn encode_png(
    image: &GrayFrame,
    compression: FrameCompression,
) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::with_capacity(image.width * image.height / 2);
    let (level, filter) = match compression {
        FrameCompression::Fast => (CompressionType::Fast, FilterType::Sub),
        FrameCompression::Stored => (CompressionType::Uncompressed, FilterType::NoFilter),
    };
    let encoder = PngEncoder::new_with_quality(&mut out, level, filter);
    let (w, h) = (image.width as u32, image.height as u32);
    match &image.pixels {
        Pixels::U8(p) => encoder.write_image(p, w, h, image::ExtendedColorType::L8)?,
        Pixels::U16(p) => {
            let bytes: Vec<u8> = p.iter().flat_map(|v| v.to_ne_bytes()).collect();
            encoder.write_image(&bytes, w, h, image::ExtendedColorType::L16)?
        }
    }
    Ok(out)
}

/// Restores `timestamps.csv` from the frame files' names (after a crash, or to check a
/// copied directory), deleting half-written temporary files. Returns the entries in order.
pub fn rebuild_index(dir: &Path) -> Result<Vec<FrameEntry>, FrameError> {
    crate::base::atomic_file::remove_temporaries(dir).map_err(|source| FrameError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut entries = Vec::new();
    let mut text = String::from(INDEX_HEADER);
    for (frame, path) in list_frame_files(dir)?.into_iter().enumerate() {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let (sequence, t_ns) = parse_recorder_name(name).ok_or_else(|| FrameError::Index {
            path: path.clone(),
            line: 0,
            problem: "not a recorder file name ({sequence:09}_{t_ns:016}.png); the index \
                      can only be rebuilt for directories the recorder wrote"
                .into(),
        })?;
        text.push_str(&crate::base::table::record_line(&IndexRecord::new(
            frame as u64,
            t_ns,
            sequence,
            name,
        )));
        entries.push(FrameEntry {
            path,
            t_s: t_ns as f64 * 1e-9,
            sequence,
        });
    }
    let index = dir.join(TIMESTAMPS_FILE);
    let sidecar = sidecar_path(&index);
    for (path, bytes) in [
        (&index, text.into_bytes()),
        (
            &sidecar,
            sidecar_json(INDEX_HEADER, INDEX_COLUMNS).into_bytes(),
        ),
    ] {
        crate::base::atomic_file::write(path, &bytes).map_err(|source| FrameError::Write {
            path: path.clone(),
            source,
        })?;
    }
    sync_dir(dir)?;
    Ok(entries)
}

/// Makes everything written to the file system holding `file` durable (`syncfs`).
fn flush_file_system(file: &File) -> std::io::Result<()> {
    // SAFETY: syncfs on a descriptor `file` owns; no memory is passed.
    if unsafe { libc::syncfs(std::os::fd::AsRawFd::as_raw_fd(file)) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn sync_dir(dir: &Path) -> Result<(), FrameError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|source| FrameError::Write {
            path: dir.to_path_buf(),
            source,
        })
}

/// How the recorder buffers.
#[derive(Debug, Clone, Copy)]
pub struct RecorderOptions {
    /// Frames that may wait for the disk before new ones are dropped (90 = 3 s at 30 Hz).
    pub queue_frames: usize,
    pub compression: FrameCompression,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            queue_frames: 90,
            compression: FrameCompression::default(),
        }
    }
}

/// What the recorder has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecorderStats {
    /// Frames in the directory, including those of earlier runs (resume).
    pub frames_on_disk: u64,
    /// Frames written by this recorder.
    pub written: u64,
    /// Frames dropped because the queue was full.
    pub dropped: u64,
    /// Bytes of PNG written by this recorder.
    pub bytes: u64,
}

/// Whether a pushed frame will be written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pushed {
    Queued,
    /// The queue was full (the disk is not keeping up); the frame is lost and counted.
    Dropped,
}

/// A frame to write: still to be encoded, or already encoded by the caller.
enum Queued {
    Image(Arc<Frame>),
    Png {
        sequence: u64,
        t_ns: u64,
        png: Vec<u8>,
    },
}

enum Message {
    Frame(Queued),
    Sync(std::sync::mpsc::Sender<()>),
}

#[derive(Default)]
struct Counters {
    on_disk: AtomicU64,
    written: AtomicU64,
    dropped: AtomicU64,
    bytes: AtomicU64,
}

/// Appends frames to a `frames/` directory from a background thread.
pub struct FrameRecorder {
    dir: PathBuf,
    tx: Option<SyncSender<Message>>,
    worker: Option<JoinHandle<()>>,
    counters: Arc<Counters>,
    failure: Arc<Mutex<Option<FrameError>>>,
}

impl FrameRecorder {
    /// Opens `dir` for recording, creating it, or continuing a directory an earlier
    /// (possibly killed) recording left behind: its index is rebuilt first.
    pub fn create(dir: &Path, options: RecorderOptions) -> Result<Self, FrameError> {
        std::fs::create_dir_all(dir).map_err(|source| FrameError::Write {
            path: dir.to_path_buf(),
            source,
        })?;
        let existing = rebuild_index(dir)?;
        let index_path = dir.join(TIMESTAMPS_FILE);
        let index = OpenOptions::new()
            .append(true)
            .open(&index_path)
            .map_err(|source| FrameError::Write {
                path: index_path.clone(),
                source,
            })?;
        let counters = Arc::new(Counters::default());
        counters
            .on_disk
            .store(existing.len() as u64, Ordering::SeqCst);
        let failure = Arc::new(Mutex::new(None));
        let (tx, rx) = std::sync::mpsc::sync_channel(options.queue_frames.max(1));
        let worker = {
            let (dir, counters, failure) = (dir.to_path_buf(), counters.clone(), failure.clone());
            std::thread::Builder::new()
                .name("frame-recorder".into())
                .spawn(move || {
                    let mut writer = Writer {
                        dir,
                        index,
                        index_path,
                        counters,
                        compression: options.compression,
                    };
                    if let Err(e) = writer.run(rx) {
                        *failure.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                    }
                })
                .map_err(|source| FrameError::Write {
                    path: PathBuf::from("frame-recorder thread"),
                    source,
                })?
        };
        Ok(FrameRecorder {
            dir: dir.to_path_buf(),
            tx: Some(tx),
            worker: Some(worker),
            counters,
            failure,
        })
    }

    fn stopped_error(&self) -> FrameError {
        self.failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take()
            .unwrap_or_else(|| FrameError::Write {
                path: self.dir.clone(),
                source: std::io::Error::other("the recorder stopped after an earlier error"),
            })
    }

    /// Queues a frame without blocking; a full queue drops it (counted in the stats).
    pub fn push(&self, frame: Arc<Frame>) -> Result<Pushed, FrameError> {
        let tx = self.tx.as_ref().expect("sender lives until finish");
        match tx.try_send(Message::Frame(Queued::Image(frame))) {
            Ok(()) => Ok(Pushed::Queued),
            Err(TrySendError::Full(_)) => {
                self.counters.dropped.fetch_add(1, Ordering::SeqCst);
                Ok(Pushed::Dropped)
            }
            Err(TrySendError::Disconnected(_)) => Err(self.stopped_error()),
        }
    }

    /// Queues a frame the caller already encoded with [`encode_png`], waiting for room: a
    /// simulated camera on a virtual clock waits for the disk instead of losing frames, and
    /// encodes where it renders, while the frame is in cache.
    pub fn push_encoded_wait(
        &self,
        sequence: u64,
        t_ns: u64,
        png: Vec<u8>,
    ) -> Result<(), FrameError> {
        let tx = self.tx.as_ref().expect("sender lives until finish");
        tx.send(Message::Frame(Queued::Png {
            sequence,
            t_ns,
            png,
        }))
        .map_err(|_| self.stopped_error())
    }

    /// Waits until every queued frame is on disk and the index is synced (call it at trial
    /// boundaries).
    pub fn sync(&self) -> Result<(), FrameError> {
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let tx = self.tx.as_ref().expect("sender lives until finish");
        if tx.send(Message::Sync(done_tx)).is_err() || done_rx.recv().is_err() {
            return Err(self.stopped_error());
        }
        Ok(())
    }

    pub fn stats(&self) -> RecorderStats {
        let c = &self.counters;
        RecorderStats {
            frames_on_disk: c.on_disk.load(Ordering::SeqCst),
            written: c.written.load(Ordering::SeqCst),
            dropped: c.dropped.load(Ordering::SeqCst),
            bytes: c.bytes.load(Ordering::SeqCst),
        }
    }

    /// Writes what is queued, syncs, and stops the worker.
    pub fn finish(mut self) -> Result<RecorderStats, FrameError> {
        let synced = self.sync();
        self.tx = None;
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
        synced?;
        if let Some(e) = self
            .failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .take()
        {
            return Err(e);
        }
        Ok(self.stats())
    }
}

impl Drop for FrameRecorder {
    fn drop(&mut self) {
        // Closing the channel lets the worker write what is queued and exit.
        self.tx = None;
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

struct Writer {
    dir: PathBuf,
    index: File,
    index_path: PathBuf,
    counters: Arc<Counters>,
    compression: FrameCompression,
}

impl Writer {
    fn run(&mut self, rx: Receiver<Message>) -> Result<(), FrameError> {
        while let Ok(first) = rx.recv() {
            let mut batch = Vec::new();
            let mut sync_reply = None;
            match first {
                Message::Frame(f) => batch.push(f),
                Message::Sync(reply) => sync_reply = Some(reply),
            }
            // Take what else is waiting, so a backlog is encoded in parallel.
            while sync_reply.is_none() && batch.len() < MAX_BATCH {
                match rx.try_recv() {
                    Ok(Message::Frame(f)) => batch.push(f),
                    Ok(Message::Sync(reply)) => sync_reply = Some(reply),
                    Err(_) => break,
                }
            }
            self.write_batch(&batch)?;
            if let Some(reply) = sync_reply {
                self.index.sync_data().map_err(|source| FrameError::Write {
                    path: self.index_path.clone(),
                    source,
                })?;
                sync_dir(&self.dir)?;
                let _ = reply.send(());
            }
        }
        Ok(())
    }

    fn write_batch(&mut self, batch: &[Queued]) -> Result<(), FrameError> {
        let encoded: Vec<_> = batch
            .par_iter()
            .map(|q| match q {
                Queued::Image(f) => (
                    f.sequence,
                    f.t_ns,
                    encode_png(&f.image, self.compression).map(std::borrow::Cow::Owned),
                ),
                Queued::Png {
                    sequence,
                    t_ns,
                    png,
                } => (
                    *sequence,
                    *t_ns,
                    Ok(std::borrow::Cow::Borrowed(png.as_slice())),
                ),
            })
            .collect();
        // The batch's frames under temporary names, their data made durable by one flush
        // of the file system (one journal commit for the batch, however large), then
        // renamed: a name on disk never points at data a power cut could lose. The names
        // are made durable with the index, at sync.
        let mut written: Vec<(u64, u64, String, PathBuf, usize)> =
            Vec::with_capacity(encoded.len());
        for (sequence, t_ns, png) in encoded {
            let name = recorder_file_name(sequence, t_ns);
            let tmp = self.dir.join(format!(".{name}.tmp"));
            let write = |source| FrameError::Write {
                path: tmp.clone(),
                source,
            };
            let png = png.map_err(|e| write(std::io::Error::other(e.to_string())))?;
            std::fs::write(&tmp, &png).map_err(write)?;
            written.push((sequence, t_ns, name, tmp, png.len()));
        }
        flush_file_system(&self.index).map_err(|source| FrameError::Write {
            path: self.dir.clone(),
            source,
        })?;
        for (sequence, t_ns, name, tmp, bytes) in written {
            let path = self.dir.join(&name);
            std::fs::rename(&tmp, &path).map_err(|source| FrameError::Write {
                path: path.clone(),
                source,
            })?;
            let position = self.counters.on_disk.load(Ordering::SeqCst);
            let line =
                crate::base::table::record_line(&IndexRecord::new(position, t_ns, sequence, &name));
            self.index
                .write_all(line.as_bytes())
                .map_err(|source| FrameError::Write {
                    path: self.index_path.clone(),
                    source,
                })?;
            self.counters.on_disk.fetch_add(1, Ordering::SeqCst);
            self.counters.written.fetch_add(1, Ordering::SeqCst);
            self.counters
                .bytes
                .fetch_add(bytes as u64, Ordering::SeqCst);
        }
        Ok(())
    }
}
