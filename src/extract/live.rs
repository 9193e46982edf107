//! Live extraction: frames measured as they arrive, on a worker thread that capture
//! never waits for. Capture *offers* each frame; the offer is refused at once when the
//! bounded queue is full, and the refusal is counted as a skipped frame. The worker
//! measures one frame at a time with [`measure_frame`], tracking the pupil from the
//! frame before when that was the previous frame of the device's count.
//!
//! What differs from `accom extract` (the reference, whose output this does not touch):
//! no static-overlay mask is learned (the calibration's instrument prior still narrows
//! the search), and the temporal rules, which need the frames after a frame, are not
//! applied, so a frame can be valid here and rejected offline (e.g. next to a blink).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::pipeline::{ExtractOptions, FrameRecord, aspect_for, measure_frame};
use super::pupil::PupilFit;
use crate::hardware::camera::Frame;

/// One measured frame, as the worker hands it on.
#[derive(Debug, Clone)]
pub struct LiveMeasure {
    /// The frame itself, shared with the recorder (never copied).
    pub frame: Arc<Frame>,
    pub record: FrameRecord,
    /// The pixel aspect the frame was measured with (to draw the fit on it).
    pub aspect: f64,
    /// Wall time from the offer to the end of the measurement.
    pub latency: Duration,
}

/// How the worker runs.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveOptions {
    /// Frames that may wait for the worker; one more is being measured.
    pub queue: usize,
    /// Makes each measurement take this many times as long (the worker waits the
    /// difference): the overload drill, never a rig setting. 1 is normal.
    pub slowdown: f64,
}

impl LiveOptions {
    /// Two frames of slack at 30 frames/s: a live value more than ~0.1 s old is skipped
    /// rather than shown late.
    const DEFAULT_QUEUE: usize = 4;
    /// The slowdown's range (1 = none).
    pub const SLOWDOWN_RANGE: (f64, f64) = (1.0, 10_000.0);
}

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            queue: Self::DEFAULT_QUEUE,
            slowdown: 1.0,
        }
    }
}

/// What the worker has seen so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LiveCounts {
    /// Frames capture offered.
    pub offered: u64,
    /// Offers refused because the worker was behind.
    pub skipped: u64,
    /// Frames measured.
    pub measured: u64,
}

impl LiveCounts {
    /// Frames accepted and not yet measured (queued, or in the worker's hands).
    pub fn pending(&self) -> u64 {
        self.offered.saturating_sub(self.skipped + self.measured)
    }
}

/// Where measured frames go (called on the worker thread).
type LiveSink = Box<dyn FnMut(LiveMeasure) + Send>;

#[derive(Default)]
struct Counters {
    offered: AtomicU64,
    skipped: AtomicU64,
    measured: AtomicU64,
    /// Measured frames the sink has returned from.
    delivered: AtomicU64,
}

/// A frame as the worker's queue holds it, with when it was offered.
type Offered = (Arc<Frame>, Instant);

/// The live extractor: a handle capture offers frames to.
pub struct LiveExtractor {
    sender: Mutex<Option<SyncSender<Offered>>>,
    counters: Arc<Counters>,
    worker: Mutex<Option<JoinHandle<()>>>,
}

impl LiveExtractor {
    /// Starts the worker; `sink` gets every measured frame in capture order.
    pub fn start(options: ExtractOptions, live: LiveOptions, sink: LiveSink) -> Self {
        let (sender, receiver) = sync_channel(live.queue);
        let counters = Arc::new(Counters::default());
        let worker_counters = counters.clone();
        let worker = std::thread::Builder::new()
            .name("live extraction".into())
            .spawn(move || work(receiver, &options, live.slowdown, sink, &worker_counters))
            .ok();
        LiveExtractor {
            sender: Mutex::new(worker.as_ref().map(|_| sender)),
            counters,
            worker: Mutex::new(worker),
        }
    }

    /// Hands a frame to the worker without waiting (the recorder holds the same frame);
    /// false when it was skipped (the worker is behind, or stopped).
    pub fn offer(&self, frame: Arc<Frame>) -> bool {
        self.counters.offered.fetch_add(1, Ordering::Relaxed);
        let sender = self.sender.lock().unwrap_or_else(|p| p.into_inner());
        let accepted = match sender.as_ref() {
            Some(s) => match s.try_send((frame, Instant::now())) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            },
            None => false,
        };
        if !accepted {
            self.counters.skipped.fetch_add(1, Ordering::Relaxed);
        }
        accepted
    }

    pub fn counts(&self) -> LiveCounts {
        LiveCounts {
            offered: self.counters.offered.load(Ordering::Relaxed),
            skipped: self.counters.skipped.load(Ordering::Relaxed),
            measured: self.counters.measured.load(Ordering::Relaxed),
        }
    }

    /// Waits, up to `limit`, until every frame accepted so far has reached the sink; false
    /// if the limit came first. A session on the virtual clock waits here, so that what it
    /// decides from live measurements sees the frames its clock has passed; in real time
    /// nothing waits for the worker.
    pub fn wait_delivered(&self, limit: Duration) -> bool {
        let started = Instant::now();
        loop {
            let offered = self.counters.offered.load(Ordering::Acquire);
            let done = self.counters.delivered.load(Ordering::Acquire)
                + self.counters.skipped.load(Ordering::Acquire);
            if done >= offered {
                return true;
            }
            if started.elapsed() >= limit {
                return false;
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }

    /// Measures what is queued, stops the worker and returns the final counts.
    pub fn finish(&self) -> LiveCounts {
        self.sender.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(worker) = self.worker.lock().unwrap_or_else(|p| p.into_inner()).take() {
            // A sink that panicked has already lost its frames; the counts still hold.
            let _ = worker.join();
        }
        self.counts()
    }
}

impl Drop for LiveExtractor {
    fn drop(&mut self) {
        self.finish();
    }
}

fn work(
    receiver: Receiver<Offered>,
    options: &ExtractOptions,
    slowdown: f64,
    mut sink: LiveSink,
    counters: &Counters,
) {
    let mut previous: Option<(u64, PupilFit)> = None;
    while let Ok((frame, offered_at)) = receiver.recv() {
        let started = Instant::now();
        // Track from the frame before only if it was the device's previous frame.
        let tracked = previous
            .filter(|(s, _)| s + 1 == frame.sequence)
            .map(|(_, p)| p);
        let record = measure_frame(
            frame.sequence as usize,
            frame.t_ns as f64 * 1e-9,
            String::new(),
            Ok(&frame.image),
            options,
            None,
            tracked.as_ref(),
        );
        if slowdown > 1.0 {
            std::thread::sleep(started.elapsed().mul_f64(slowdown - 1.0));
        }
        previous = record
            .detection
            .and_then(|d| d.pupil)
            .map(|p| (frame.sequence, p));
        counters.measured.fetch_add(1, Ordering::Relaxed);
        sink(LiveMeasure {
            aspect: aspect_for(options, &frame.image),
            frame,
            record,
            latency: offered_at.elapsed(),
        });
        counters.delivered.fetch_add(1, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::extract::calibration::Calibration;
    use crate::hardware::camera::GrayFrame;
    use crate::hardware::sim::autorefractor::{Appearance, AutorefractorSim, Instrument};
    use crate::simulation::eye_clip::{ClipFrame, ClipOptions, script_clip};

    /// The simulated rig's calibration (of the VGA instrument).
    fn sim_calibration() -> Calibration {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("hardware/sim-autorefractor-calibration.toml");
        Calibration::load(&path).unwrap()
    }

    /// A clip of the simulated VGA instrument, blinks and saccades included.
    fn clip(frames: usize) -> Vec<(f64, GrayFrame)> {
        scripted(frames)
            .into_iter()
            .map(|(t, f, _)| (t, f))
            .collect()
    }

    /// The clip with its script: (t_s, frame, the script's frame).
    fn scripted(frames: usize) -> Vec<(f64, GrayFrame, ClipFrame)> {
        let appearance = Appearance::nominal(11);
        let sim = AutorefractorSim::new(Instrument::vga(), appearance.clone());
        script_clip(&ClipOptions::accommodation(frames, 11), &appearance)
            .into_iter()
            .enumerate()
            .map(|(k, f)| (f.t_s, sim.render(&f.eye, k as u64), f))
            .collect()
    }

    #[test]
    fn live_values_are_the_offline_single_frame_measurements() {
        let script = scripted(24);
        let frames: Vec<(f64, GrayFrame)> =
            script.iter().map(|(t, f, _)| (*t, f.clone())).collect();
        let options = ExtractOptions::calibrated(sim_calibration());
        let (tx, rx) = std::sync::mpsc::channel();
        let live = LiveExtractor::start(
            options.clone(),
            LiveOptions {
                queue: frames.len(),
                slowdown: 1.0,
            },
            Box::new(move |m| tx.send(m).unwrap()),
        );
        for (k, (t_s, image)) in frames.iter().enumerate() {
            assert!(live.offer(Arc::new(Frame {
                sequence: k as u64,
                t_ns: (t_s * 1e9).round() as u64,
                image: image.clone(),
            })));
        }
        let counts = live.finish();
        assert_eq!(
            counts,
            LiveCounts {
                offered: 24,
                skipped: 0,
                measured: 24
            }
        );
        let measured: Vec<LiveMeasure> = rx.iter().collect();
        // Offline, one chunk tracks the same way from frame to frame.
        let mut previous: Option<PupilFit> = None;
        for (k, m) in measured.iter().enumerate() {
            assert_eq!(m.frame.sequence, k as u64);
            let offline = measure_frame(
                k,
                m.record.t_s,
                String::new(),
                Ok(&frames[k].1),
                &options,
                None,
                previous.as_ref(),
            );
            assert_eq!(m.record, offline, "frame {k}");
            previous = offline.detection.and_then(|d| d.pupil);
        }
        // The clip has a blink: its frames are rejected, the quiet ones measured.
        let (blinks, good) = (
            script.iter().filter(|(_, _, f)| f.blink).count(),
            script.iter().filter(|(_, _, f)| f.good).count(),
        );
        assert!(
            blinks > 0 && good >= 8,
            "{blinks} blink and {good} good frames"
        );
        for ((_, _, f), m) in script.iter().zip(&measured) {
            if f.good {
                assert!(
                    m.record.valid(),
                    "frame {}: {:?}",
                    m.frame.sequence,
                    m.record.verdict
                );
            }
            if f.blink {
                assert!(!m.record.valid(), "frame {} is a blink", m.frame.sequence);
            }
        }
    }

    #[test]
    fn a_worker_that_is_behind_skips_frames_and_counts_them() {
        let frames = clip(4);
        let (tx, rx) = std::sync::mpsc::channel();
        // Each frame takes 200 times its measuring time: far behind 40 offers.
        let live = LiveExtractor::start(
            ExtractOptions::calibrated(Calibration::NOMINAL),
            LiveOptions {
                queue: 2,
                slowdown: 200.0,
            },
            Box::new(move |m| tx.send(m.frame.sequence).unwrap()),
        );
        let accepted: Vec<u64> = (0..40u64)
            .filter(|&k| {
                live.offer(Arc::new(Frame {
                    sequence: k,
                    t_ns: k * 33_333_333,
                    image: frames[k as usize % 4].1.clone(),
                }))
            })
            .collect();
        let counts = live.finish();
        assert_eq!(counts.offered, 40);
        assert_eq!(counts.skipped, 40 - accepted.len() as u64);
        assert_eq!(counts.measured, accepted.len() as u64);
        // At most the queue and the frame in hand were taken before the worker woke.
        assert!(accepted.len() <= 6, "{accepted:?}");
        assert!(counts.skipped >= 34);
        assert_eq!(rx.iter().collect::<Vec<_>>(), accepted);
    }

    #[test]
    fn after_finish_offers_are_skipped() {
        let live = LiveExtractor::start(
            ExtractOptions::default(),
            LiveOptions::default(),
            Box::new(|_| {}),
        );
        live.finish();
        assert!(!live.offer(Arc::new(Frame {
            sequence: 0,
            t_ns: 0,
            image: clip(1).remove(0).1,
        })));
        assert_eq!(live.counts().skipped, 1);
    }
}
