//! The capture loop of a live camera: a thread takes every frame the [`Grabber`] delivers,
//! puts it on the session clock, offers it to a tap (live extraction) and hands it to the
//! recorder without ever waiting for the disk. Gaps in the device's count and frames the
//! recorder could not take are collected as [`FrameDrop`]s, which a session journals as
//! `frame_drop`. [`rehearse`] runs the same path for `accom camera test`.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use super::Frame;
use super::live::Grabber;
use super::recorder::{FrameCompression, FrameRecorder, Pushed, RecorderOptions, rebuild_index};
use crate::hardware::DeviceError;
use crate::hardware::clock::{Clock, MonotonicClock};

/// A frame the camera or the recorder lost.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameDrop {
    pub t_ns: u64,
    pub sequence: u64,
    pub reason: String,
}

/// Where each captured frame is offered before it is recorded (live extraction); it runs
/// on the capture thread, so it must return at once.
pub type FrameTap = Box<dyn Fn(Arc<Frame>) + Send>;

/// What the capture thread tells whoever runs it.
#[derive(Default)]
struct Shared {
    drops: Vec<FrameDrop>,
    failure: Option<DeviceError>,
    captured: u64,
    /// Every frame lost so far (`drops` holds those not yet collected).
    dropped: u64,
    /// Frames stamped when dequeued (the driver's clock was not the machine's).
    dequeue_stamped: u64,
    /// The first frame's size, to refuse a device that changes it mid-session.
    size: Option<(usize, usize)>,
}

/// Live capture into a `frames/` directory.
pub struct LiveCapture {
    recorder: Option<Arc<FrameRecorder>>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    device: String,
    frames_dir: std::path::PathBuf,
    /// Frames on disk when the recorder finished.
    finished_on_disk: Option<u64>,
}

/// What a capture run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CaptureCounts {
    pub captured: u64,
    pub dropped: u64,
    pub dequeue_stamped: u64,
    pub frames_on_disk: u64,
}

fn lock(shared: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

impl LiveCapture {
    /// Starts capturing from `grabber` into `frames_dir` (continuing the sequence of
    /// frames already there, after a resume).
    pub fn start(
        mut grabber: Box<dyn Grabber>,
        device: &str,
        frames_dir: &Path,
        clock: Arc<dyn Clock>,
        compression: FrameCompression,
        tap: Option<FrameTap>,
    ) -> Result<Self, DeviceError> {
        let failed = |reason: String| DeviceError::File {
            device: "frame recorder".into(),
            attempted: "recording".into(),
            path: frames_dir.to_path_buf(),
            reason,
        };
        std::fs::create_dir_all(frames_dir).map_err(|e| failed(e.to_string()))?;
        let base = rebuild_index(frames_dir)
            .map_err(|e| failed(e.to_string()))?
            .iter()
            .map(|e| e.sequence + 1)
            .max()
            .unwrap_or(0);
        let recorder = Arc::new(
            FrameRecorder::create(
                frames_dir,
                RecorderOptions {
                    compression,
                    ..RecorderOptions::default()
                },
            )
            .map_err(|e| failed(e.to_string()))?,
        );
        let shared = Arc::new(Mutex::new(Shared::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (recorder, shared, stop) = (recorder.clone(), shared.clone(), stop.clone());
            let dir = frames_dir.to_path_buf();
            std::thread::Builder::new()
                .name("frame-capture".into())
                .spawn(move || {
                    let mut first_sequence = None;
                    let mut last: Option<(u64, u64)> = None;
                    while !stop.load(Ordering::SeqCst) {
                        let grabbed = match grabber.grab() {
                            Ok(g) => g,
                            Err(e) => {
                                lock(&shared).failure = Some(e);
                                return;
                            }
                        };
                        let stamped = grabbed.host_t_ns.and_then(|t| clock.session_ns_of_host(t));
                        let t_ns = stamped.unwrap_or_else(|| clock.now_ns());
                        let first = *first_sequence.get_or_insert(grabbed.sequence);
                        let sequence = base + grabbed.sequence.saturating_sub(first);
                        let mut s = lock(&shared);
                        s.captured += 1;
                        s.dequeue_stamped += u64::from(stamped.is_none());
                        let size = (grabbed.image.width, grabbed.image.height);
                        if *s.size.get_or_insert(size) != size {
                            s.failure = Some(size_changed(s.size, size));
                            return;
                        }
                        if let Some((last_sequence, last_t_ns)) = last {
                            let gap = gap_drops(last_sequence, last_t_ns, sequence, t_ns);
                            s.dropped += gap.len() as u64;
                            s.drops.extend(gap);
                        }
                        last = Some((sequence, t_ns));
                        drop(s);
                        let frame = Arc::new(Frame {
                            sequence,
                            t_ns,
                            image: grabbed.image,
                        });
                        // Live extraction shares the frame; the tap must not wait.
                        if let Some(tap) = &tap {
                            tap(frame.clone());
                        }
                        match recorder.push(frame) {
                            Ok(Pushed::Queued) => {}
                            Ok(Pushed::Dropped) => {
                                let mut s = lock(&shared);
                                s.dropped += 1;
                                s.drops.push(FrameDrop {
                                    t_ns,
                                    sequence,
                                    reason: "the recorder's queue was full (the disk is not \
                                             keeping up)"
                                        .into(),
                                });
                            }
                            Err(e) => {
                                lock(&shared).failure = Some(failed_write(&dir, e));
                                return;
                            }
                        }
                    }
                })
                .map_err(|e| failed(e.to_string()))?
        };
        Ok(LiveCapture {
            recorder: Some(recorder),
            shared,
            stop,
            thread: Some(thread),
            device: device.to_string(),
            frames_dir: frames_dir.to_path_buf(),
            finished_on_disk: None,
        })
    }

    /// What the capture did so far.
    pub fn counts(&self) -> CaptureCounts {
        let s = lock(&self.shared);
        let on_disk = self.recorder.as_ref().map(|r| r.stats().frames_on_disk);
        CaptureCounts {
            captured: s.captured,
            dropped: s.dropped,
            dequeue_stamped: s.dequeue_stamped,
            frames_on_disk: on_disk.or(self.finished_on_disk).unwrap_or(0),
        }
    }

    /// Drops since the last call, or the capture thread's failure.
    pub fn take_drops(&mut self) -> Result<Vec<FrameDrop>, DeviceError> {
        let mut s = lock(&self.shared);
        if let Some(e) = s.failure.take() {
            return Err(e);
        }
        Ok(std::mem::take(&mut s.drops))
    }

    fn stop_thread(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    /// Frames captured in this run so far.
    pub fn captured(&self) -> u64 {
        lock(&self.shared).captured
    }

    /// Waits until captured frames are on disk; returns how many are.
    pub fn sync(&mut self) -> Result<u64, DeviceError> {
        let r = self.recorder.as_ref().expect("recorder lives until finish");
        r.sync().map_err(|e| failed_write(&self.frames_dir, e))?;
        Ok(r.stats().frames_on_disk)
    }

    /// Stops capturing once every frame is on disk; returns how many are.
    pub fn finish(&mut self) -> Result<u64, DeviceError> {
        self.stop_thread();
        let Some(recorder) = self.recorder.take() else {
            return Ok(0);
        };
        let recorder = Arc::try_unwrap(recorder).map_err(|_| DeviceError::Protocol {
            device: self.device.clone(),
            attempted: "stopping capture".into(),
            problem: "the capture thread still holds the recorder".into(),
        })?;
        let stats = recorder
            .finish()
            .map_err(|e| failed_write(&self.frames_dir, e))?;
        self.finished_on_disk = Some(stats.frames_on_disk);
        Ok(stats.frames_on_disk)
    }
}

fn size_changed(first: Option<(usize, usize)>, now: (usize, usize)) -> DeviceError {
    let (w, h) = first.unwrap_or(now);
    DeviceError::Protocol {
        device: "camera".into(),
        attempted: "capturing".into(),
        problem: format!(
            "the frame size changed from {w}×{h} to {}×{} during the session",
            now.0, now.1
        ),
    }
}

fn failed_write(frames_dir: &Path, e: impl std::fmt::Display) -> DeviceError {
    DeviceError::File {
        device: "frame recorder".into(),
        attempted: "writing frames".into(),
        path: frames_dir.to_path_buf(),
        reason: e.to_string(),
    }
}

/// The frames missing between two captured ones, at times interpolated between theirs.
fn gap_drops(last_sequence: u64, last_t_ns: u64, sequence: u64, t_ns: u64) -> Vec<FrameDrop> {
    let missing = sequence.saturating_sub(last_sequence + 1);
    let step = t_ns.saturating_sub(last_t_ns) as f64 / (missing + 1) as f64;
    (1..=missing)
        .map(|k| FrameDrop {
            t_ns: last_t_ns + (k as f64 * step).round() as u64,
            sequence: last_sequence + k,
            reason: "missing from the device's frame count (lost by the camera or driver)".into(),
        })
        .collect()
}

impl Drop for LiveCapture {
    fn drop(&mut self) {
        self.stop_thread();
    }
}

/// What `accom camera test` measured.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureReport {
    pub counts: CaptureCounts,
    pub seconds: f64,
    /// Intervals between recorded frames, in ms.
    pub interval_mean_ms: f64,
    pub interval_sd_ms: f64,
    pub interval_max_ms: f64,
    /// Mean size of a recorded frame on disk.
    pub bytes_per_frame: f64,
}

/// Records `seconds` of the camera into `frames_dir` as a session would, and measures
/// the frame rate, drops and disk use. `progress` gets the seconds done.
pub fn rehearse(
    grabber: Box<dyn Grabber>,
    device: &str,
    frames_dir: &Path,
    compression: FrameCompression,
    seconds: f64,
    interrupt: &AtomicBool,
    progress: &mut dyn FnMut(f64),
) -> Result<CaptureReport, DeviceError> {
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::starting_at(0));
    let mut capture = LiveCapture::start(
        grabber,
        device,
        frames_dir,
        clock.clone(),
        compression,
        None,
    )?;
    let end_ns = (seconds * 1e9) as u64;
    while clock.now_ns() < end_ns && !interrupt.load(Ordering::SeqCst) {
        capture.take_drops()?;
        progress(clock.now_ns() as f64 * 1e-9);
        clock.sleep_until((clock.now_ns() + 50_000_000).min(end_ns));
    }
    let run_s = clock.now_ns() as f64 * 1e-9;
    capture.finish()?;
    let counts = capture.counts();
    let entries = rebuild_index(frames_dir).map_err(|e| failed_write(frames_dir, e))?;
    let intervals: Vec<f64> = entries
        .windows(2)
        .map(|w| (w[1].t_s - w[0].t_s) * 1e3)
        .collect();
    let n = intervals.len().max(1) as f64;
    let mean = intervals.iter().sum::<f64>() / n;
    let sd = (intervals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    let bytes: u64 = entries
        .iter()
        .filter_map(|e| std::fs::metadata(&e.path).ok())
        .map(|m| m.len())
        .sum();
    Ok(CaptureReport {
        counts,
        seconds: run_s,
        interval_mean_ms: mean,
        interval_sd_ms: sd,
        interval_max_ms: intervals.iter().copied().fold(0.0, f64::max),
        bytes_per_frame: bytes as f64 / entries.len().max(1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::camera::image_dir::ImageDir;
    use crate::hardware::camera::live::Grabbed;
    use crate::hardware::camera::{GrayFrame, Pixels};
    use crate::hardware::clock::host_monotonic_ns;

    /// A camera on the machine's clock that skips the listed device counts, optionally
    /// stamps on another clock, and fails after `fail_after` frames.
    struct ScriptedGrabber {
        next: u64,
        skip: Vec<u64>,
        period_ns: u64,
        due_ns: u64,
        foreign_clock: bool,
        fail_after: Option<u64>,
        delivered: u64,
    }

    impl Grabber for ScriptedGrabber {
        fn grab(&mut self) -> Result<Grabbed, DeviceError> {
            if self.fail_after == Some(self.delivered) {
                return Err(DeviceError::Timeout {
                    device: "scripted".into(),
                    attempted: "capturing a frame".into(),
                    waited: std::time::Duration::from_secs(2),
                    received: 0,
                });
            }
            while self.skip.contains(&self.next) {
                self.next += 1;
                self.due_ns += self.period_ns;
            }
            let now = host_monotonic_ns();
            if self.due_ns > now {
                std::thread::sleep(std::time::Duration::from_nanos(self.due_ns - now));
            }
            let sequence = self.next;
            let t = self.due_ns;
            self.next += 1;
            self.due_ns += self.period_ns;
            self.delivered += 1;
            Ok(Grabbed {
                sequence,
                host_t_ns: (!self.foreign_clock).then_some(t),
                image: GrayFrame {
                    width: 8,
                    height: 6,
                    pixels: Pixels::U8(vec![sequence as u8; 48]),
                },
            })
        }
    }

    fn scripted(
        skip: Vec<u64>,
        foreign_clock: bool,
        fail_after: Option<u64>,
    ) -> Box<ScriptedGrabber> {
        Box::new(ScriptedGrabber {
            next: 1000,
            skip,
            period_ns: 5_000_000,
            due_ns: host_monotonic_ns() + 2_000_000,
            foreign_clock,
            fail_after,
            delivered: 0,
        })
    }

    fn run_for(capture: &mut LiveCapture, clock: &dyn Clock, ms: u64) -> Vec<FrameDrop> {
        let end = clock.now_ns() + ms * 1_000_000;
        let mut drops = Vec::new();
        while clock.now_ns() < end {
            drops.extend(capture.take_drops().unwrap());
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        drops
    }

    #[test]
    fn gaps_in_the_device_count_become_timed_drops_and_frames_land_on_the_session_clock() {
        let dir = tempfile::tempdir().unwrap();
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::starting_at(7_000_000_000));
        let mut capture = LiveCapture::start(
            scripted(vec![1003, 1004, 1010], false, None),
            "scripted",
            dir.path(),
            clock.clone(),
            FrameCompression::Fast,
            None,
        )
        .unwrap();
        let mut drops = run_for(&mut capture, clock.as_ref(), 150);
        let on_disk = capture.finish().unwrap();
        drops.extend(capture.take_drops().unwrap());
        let seqs: Vec<u64> = drops.iter().map(|d| d.sequence).collect();
        // Recorded numbers start at 0 for the device's 1000.
        assert_eq!(seqs, vec![3, 4, 10], "{drops:?}");
        let frames = ImageDir::open(dir.path(), None).unwrap();
        assert_eq!(frames.len() as u64, on_disk);
        assert!(on_disk >= 15, "{on_disk} frames in 150 ms at 200 Hz");
        let entries = frames.entries();
        assert!(entries.iter().all(|e| ![3, 4, 10].contains(&e.sequence)));
        // Driver stamps are 5 ms apart on the session clock, which began at 7 s.
        for pair in entries.windows(2) {
            let dt = pair[1].t_s - pair[0].t_s;
            let steps = (pair[1].sequence - pair[0].sequence) as f64;
            assert!(
                (dt - 0.005 * steps).abs() < 2e-6,
                "{dt} s for {steps} frames"
            );
        }
        assert!(
            entries[0].t_s > 7.0 && entries[0].t_s < 7.05,
            "{}",
            entries[0].t_s
        );
        // A dropped frame's time lies between its neighbours'.
        let d = &drops[0];
        assert!((d.t_ns as f64 * 1e-9 - (entries[0].t_s + 0.015)).abs() < 1e-5);
        assert_eq!(capture.counts().captured, on_disk);
    }

    #[test]
    fn a_resumed_recording_continues_the_sequence_and_foreign_stamps_are_counted() {
        let dir = tempfile::tempdir().unwrap();
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::starting_at(0));
        let mut first = LiveCapture::start(
            scripted(vec![], false, None),
            "a",
            dir.path(),
            clock.clone(),
            FrameCompression::Fast,
            None,
        )
        .unwrap();
        run_for(&mut first, clock.as_ref(), 40);
        let n1 = first.finish().unwrap();
        let mut second = LiveCapture::start(
            scripted(vec![], true, None),
            "b",
            dir.path(),
            clock.clone(),
            FrameCompression::Fast,
            None,
        )
        .unwrap();
        run_for(&mut second, clock.as_ref(), 40);
        let n2 = second.finish().unwrap();
        assert!(n2 > n1);
        let counts = second.counts();
        assert_eq!(counts.dequeue_stamped, counts.captured);
        let seqs: Vec<u64> = ImageDir::open(dir.path(), None)
            .unwrap()
            .entries()
            .iter()
            .map(|e| e.sequence)
            .collect();
        assert_eq!(
            seqs,
            (0..n2).collect::<Vec<_>>(),
            "one unbroken count over both runs"
        );
    }

    #[test]
    fn a_camera_that_stops_answering_fails_the_session_with_its_error() {
        let dir = tempfile::tempdir().unwrap();
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::starting_at(0));
        let mut capture = LiveCapture::start(
            scripted(vec![], false, Some(5)),
            "stalled",
            dir.path(),
            clock.clone(),
            FrameCompression::Fast,
            None,
        )
        .unwrap();
        let end = clock.now_ns() + 500_000_000;
        let error = loop {
            match capture.take_drops() {
                Err(e) => break e,
                Ok(_) if clock.now_ns() > end => panic!("no failure reported"),
                Ok(_) => std::thread::sleep(std::time::Duration::from_millis(5)),
            }
        };
        assert_eq!(error.kind(), crate::hardware::DeviceErrorKind::Timeout);
        // What was captured before the failure is on disk.
        assert_eq!(capture.finish().unwrap(), 5);
    }

    #[test]
    fn gap_drops_interpolate_times() {
        let d = gap_drops(9, 1_000, 13, 5_000);
        assert_eq!(
            d.iter().map(|d| d.sequence).collect::<Vec<_>>(),
            vec![10, 11, 12]
        );
        assert_eq!(
            d.iter().map(|d| d.t_ns).collect::<Vec<_>>(),
            vec![2_000, 3_000, 4_000]
        );
        assert!(gap_drops(9, 1_000, 10, 2_000).is_empty());
    }
}
