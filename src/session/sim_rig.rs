//! The simulated rig's session devices: the lens (the Lens Driver 4 emulator over a
//! pseudo-terminal, reached through the real driver), a headless presenter, and the
//! simulated autorefractor filming the simulated subject, all on a virtual clock.
//!
//! The subject learns what it sees from the devices, as a real subject would: the lens
//! power the driver read back (→ the screen's distance through the optical chain) and the
//! image the presenter flipped to (→ the cue its manifest entry describes). Its hidden
//! state reaches the session directory only as rendered frames; a copy may be written
//! beside the directory as ground truth for tests.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rayon::prelude::*;

use super::runner::{Capture, FrameDrop};
use crate::extract::live::LiveExtractor;
use crate::hardware::camera::recorder::{
    FrameCompression, FrameRecorder, RecorderOptions, encode_png, rebuild_index,
};
use crate::hardware::camera::{Frame, GrayFrame};
use crate::hardware::clock::Clock;
use crate::hardware::display::Screen;
use crate::hardware::sim::autorefractor::cache::{CacheKey, RenderCache};
use crate::hardware::sim::{AutorefractorSim, Fault, LensEmulator};
use crate::hardware::{DeviceError, FocusLens};
use crate::optics::chain::OpticalChain;
use crate::simulation::retina::RetinalImage;
use crate::simulation::subject::{Sight, SimSubject};

/// A change in what the subject sees.
#[derive(Debug, Clone, PartialEq)]
enum Change {
    LensPower(f64),
    Screen(Option<String>),
}

/// What the devices did, in time order, for the simulated subject to see.
#[derive(Default)]
pub struct World {
    changes: Vec<(u64, Change)>,
}

pub type SharedWorld = Arc<Mutex<World>>;

fn lock(world: &SharedWorld) -> std::sync::MutexGuard<'_, World> {
    world.lock().unwrap_or_else(|p| p.into_inner())
}

/// Records what the presenter showed.
pub fn screen_observer(world: SharedWorld) -> crate::hardware::display::ShowObserver {
    Box::new(move |t_ns, screen| {
        let image = match screen {
            Screen::Image { id, .. } => Some((*id).to_string()),
            Screen::Blank | Screen::Break | Screen::Choice => None,
        };
        lock(&world).changes.push((t_ns, Change::Screen(image)));
    })
}

/// A fault to inject into the emulated lens driver once the session clock reaches `at_ns`.
#[derive(Debug, Clone)]
pub struct ScheduledFault {
    pub at_ns: u64,
    pub fault: Fault,
    pub times: usize,
}

/// The lens as the simulated subject sees it: every successful set is recorded in the
/// world at its time on the session clock.
pub struct ObservedLens<L: FocusLens> {
    pub inner: L,
    clock: Arc<dyn Clock>,
    world: SharedWorld,
    emulator: Arc<LensEmulator>,
    faults: Vec<ScheduledFault>,
}

impl<L: FocusLens> ObservedLens<L> {
    pub fn new(
        inner: L,
        clock: Arc<dyn Clock>,
        world: SharedWorld,
        emulator: Arc<LensEmulator>,
        faults: Vec<ScheduledFault>,
    ) -> Self {
        ObservedLens {
            inner,
            clock,
            world,
            emulator,
            faults,
        }
    }

    fn inject_due_faults(&mut self) {
        let now = self.clock.now_ns();
        let (due, later): (Vec<_>, Vec<_>) = self.faults.drain(..).partition(|f| f.at_ns <= now);
        self.faults = later;
        for f in due {
            for _ in 0..f.times {
                self.emulator.inject(f.fault.clone());
            }
        }
    }
}

impl<L: FocusLens> FocusLens for ObservedLens<L> {
    fn set_power_d(&mut self, power_d: f64) -> Result<f64, DeviceError> {
        self.inject_due_faults();
        let readback = self.inner.set_power_d(power_d)?;
        lock(&self.world)
            .changes
            .push((self.clock.now_ns(), Change::LensPower(readback)));
        Ok(readback)
    }

    fn temperature_c(&mut self) -> Result<Option<f64>, DeviceError> {
        self.inner.temperature_c()
    }

    fn go_safe(&mut self) -> Result<(), DeviceError> {
        self.inner.go_safe()
    }
}

/// Frames rendered together before they go to the recorder.
const RENDER_CHUNK: usize = 32;

/// A rendered frame: the picture (kept when the monitor wants it) and its PNG.
type RenderedFrame = (Option<GrayFrame>, Result<Vec<u8>, String>);

/// A failed write of the simulated subject's ground truth at `path`.
pub(super) fn truth_write_error(path: &Path, e: std::io::Error) -> DeviceError {
    DeviceError::File {
        device: "simulated autorefractor".into(),
        attempted: "writing the ground truth".into(),
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// Header of the ground-truth file written beside a simulated session
/// (`SessionDir::sim_truth_csv`).
const SIM_TRUTH_HEADER: &str = "sequence,t_s,refraction_d,pupil_mm,accommodation_d,blink,saccade";

/// The simulated autorefractor: renders the subject at the camera's frame times and
/// records the frames as the real recorder would.
pub struct SimCapture {
    subject: SimSubject,
    camera: AutorefractorSim,
    chain: OpticalChain,
    images: BTreeMap<String, Arc<RetinalImage>>,
    recorder: Option<FrameRecorder>,
    period_ns: f64,
    fps: f64,
    /// Frame times are `origin_ns + k · period` for frame k of this run.
    origin_ns: u64,
    next_k: u64,
    next_sequence: u64,
    world: SharedWorld,
    /// Device changes not yet shown to the subject.
    pending: std::collections::VecDeque<(u64, Change)>,
    lens_power_d: Option<f64>,
    screen: Option<String>,
    noise_seed: u64,
    /// The ground-truth file and where it is.
    truth: Option<(std::io::BufWriter<std::fs::File>, PathBuf)>,
    frames_dir: PathBuf,
    /// What frames of the current gaze share (rebuilt after a saccade).
    cache: Option<RenderCache>,
    compression: FrameCompression,
    /// Where each frame is offered as it is captured (the monitor's extraction).
    live: Option<Arc<LiveExtractor>>,
}

impl SimCapture {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        subject: SimSubject,
        camera: AutorefractorSim,
        chain: OpticalChain,
        images: BTreeMap<String, Arc<RetinalImage>>,
        frames_dir: &Path,
        fps: f64,
        origin_ns: u64,
        world: SharedWorld,
        noise_seed: u64,
        truth_path: Option<&Path>,
        compression: FrameCompression,
    ) -> Result<Self, DeviceError> {
        let failed = |path: &Path, e: String| DeviceError::File {
            device: "simulated autorefractor".into(),
            attempted: "recording".into(),
            path: path.to_path_buf(),
            reason: e,
        };
        // Continue the sequence of an earlier run (resume).
        let next_sequence = rebuild_index(frames_dir)
            .map_err(|e| failed(frames_dir, e.to_string()))?
            .iter()
            .map(|e| e.sequence + 1)
            .max()
            .unwrap_or(0);
        let options = RecorderOptions {
            compression,
            ..RecorderOptions::default()
        };
        let recorder = FrameRecorder::create(frames_dir, options)
            .map_err(|e| failed(frames_dir, e.to_string()))?;
        let truth = match truth_path {
            None => None,
            Some(path) => {
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent).map_err(|e| failed(parent, e.to_string()))?;
                }
                let fresh = !path.exists();
                let mut file = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(path)
                    .map_err(|e| failed(path, e.to_string()))?;
                if fresh {
                    writeln!(file, "{SIM_TRUTH_HEADER}")
                        .map_err(|e| failed(path, e.to_string()))?;
                }
                Some((std::io::BufWriter::new(file), path.to_path_buf()))
            }
        };
        Ok(SimCapture {
            subject,
            camera,
            chain,
            images,
            recorder: Some(recorder),
            frames_dir: frames_dir.to_path_buf(),
            period_ns: 1e9 / fps,
            fps,
            origin_ns,
            next_k: 0,
            next_sequence,
            world,
            pending: Default::default(),
            lens_power_d: None,
            screen: None,
            noise_seed,
            truth,
            cache: None,
            compression,
            live: None,
        })
    }

    /// Offers every frame from now on to `live` as it is captured.
    pub fn offer_frames_to(&mut self, live: Arc<LiveExtractor>) {
        self.live = Some(live);
    }

    fn frame_time_ns(&self, k: u64) -> u64 {
        self.origin_ns + (k as f64 * self.period_ns).round() as u64
    }

    /// Tells the subject about device changes up to `t_ns`.
    fn apply_changes(&mut self, t_ns: u64) {
        while self.pending.front().is_some_and(|(at, _)| *at <= t_ns) {
            let Some((at, change)) = self.pending.pop_front() else {
                break;
            };
            match change {
                Change::LensPower(p) => self.lens_power_d = Some(p),
                Change::Screen(s) => self.screen = s,
            }
            let sight = match (&self.screen, self.lens_power_d) {
                (Some(id), Some(power)) => match self.images.get(id) {
                    Some(image) => Sight::Image {
                        screen_demand_d: self.chain.demand_d(power),
                        image: image.clone(),
                    },
                    None => Sight::Blank,
                },
                _ => Sight::Blank,
            };
            self.subject.see(at as f64 * 1e-9, &sight);
        }
    }

    fn recorder(&self) -> &FrameRecorder {
        self.recorder.as_ref().expect("recorder lives until finish")
    }

    fn recorder_error(&self, e: impl std::fmt::Display) -> DeviceError {
        DeviceError::File {
            device: "frame recorder".into(),
            attempted: "writing frames".into(),
            path: self.frames_dir.clone(),
            reason: e.to_string(),
        }
    }

    /// Writes what is queued and stops the recorder.
    fn finish_recording(&mut self) -> Result<u64, DeviceError> {
        if let Some((truth, path)) = self.truth.as_mut() {
            truth.flush().map_err(|e| truth_write_error(path, e))?;
        }
        match self.recorder.take() {
            Some(r) => r
                .finish()
                .map(|s| s.frames_on_disk)
                .map_err(|e| self.recorder_error(e)),
            None => Ok(0),
        }
    }
}

impl Capture for SimCapture {
    fn captured(&self) -> u64 {
        self.next_k
    }

    fn advance_to(&mut self, t_ns: u64) -> Result<Vec<FrameDrop>, DeviceError> {
        // Devices record changes in time order; those after the last frame wait.
        self.pending.extend(lock(&self.world).changes.drain(..));
        let mut batch = Vec::new();
        while self.frame_time_ns(self.next_k) < t_ns {
            let frame_ns = self.frame_time_ns(self.next_k);
            self.apply_changes(frame_ns);
            let f = self.subject.frame_at(frame_ns as f64 * 1e-9, self.fps);
            batch.push((self.next_sequence, frame_ns, f));
            self.next_k += 1;
            self.next_sequence += 1;
        }
        let stale = self
            .cache
            .as_ref()
            .is_none_or(|c| batch.iter().all(|(_, _, f)| CacheKey::of(&f.eye) != c.key));
        if stale
            && let Some((_, _, f)) = batch
                .iter()
                .find(|(_, _, f)| !f.blink && !f.saccade && f.eye.lid_closure == 0.0)
        {
            self.cache = Some(self.camera.cache_for(&f.eye));
        }
        // Render in small parallel chunks and hand each to the recorder at once, so its
        // encoder works while the next chunk renders.
        for chunk in batch.chunks(RENDER_CHUNK) {
            let camera = &self.camera;
            let seed = self.noise_seed;
            let cache = self.cache.as_ref();
            let compression = self.compression;
            let keep = self.live.is_some();
            let images: Vec<RenderedFrame> = chunk
                .par_iter()
                .map(|(sequence, _, f)| {
                    let noise_seed = seed ^ sequence.wrapping_mul(0x9E37_79B9_7F4A_7C15);
                    let image = match cache {
                        Some(c) => camera.render_cached(c, &f.eye, noise_seed),
                        None => camera.render(&f.eye, noise_seed),
                    };
                    let png = encode_png(&image, compression).map_err(|e| e.to_string());
                    (keep.then_some(image), png)
                })
                .collect();
            for ((sequence, t_ns, f), (frame, image)) in chunk.iter().zip(images) {
                if let Some((truth, path)) = self.truth.as_mut() {
                    let row = [
                        sequence.to_string(),
                        format!("{:.6}", *t_ns as f64 * 1e-9),
                        format!("{:.5}", f.eye.refraction_d()),
                        format!("{:.4}", f.eye.pupil_mm),
                        format!("{:.5}", f.accommodation_d),
                        u8::from(f.blink).to_string(),
                        u8::from(f.saccade).to_string(),
                    ];
                    truth
                        .write_all(crate::base::table::record_line(&row).as_bytes())
                        .map_err(|e| truth_write_error(path, e))?;
                }
                let png = image.map_err(|e| self.recorder_error(e))?;
                self.recorder()
                    .push_encoded_wait(*sequence, *t_ns, png)
                    .map_err(|e| self.recorder_error(e))?;
                if let (Some(live), Some(image)) = (&self.live, frame) {
                    live.offer(Arc::new(Frame {
                        sequence: *sequence,
                        t_ns: *t_ns,
                        image,
                    }));
                }
            }
        }
        Ok(Vec::new())
    }

    fn finish(&mut self) -> Result<u64, DeviceError> {
        self.finish_recording()
    }

    fn sync(&mut self) -> Result<u64, DeviceError> {
        self.recorder().sync().map_err(|e| self.recorder_error(e))?;
        Ok(self.recorder().stats().frames_on_disk)
    }
}
