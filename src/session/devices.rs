//! The devices of a session: the typed plan decided once from the rig (the simulated rig
//! or the real one, with the window when there is one), and the building of each plan's
//! lens, display and camera. Building needs no second look at the rig's options: what
//! the plan holds is what the devices are made from.
//!
//! Just past 600 lines: the plan and its building (including what the simulated subject
//! is given to look at) are one decision made once, kept where it can be read whole.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use super::error::SessionError;
use super::live_rig::{CameraPlan, LiveCamera, open_grabber};
use super::runner::Capture;
use super::sim_keys::{SimKeys, depth_judgements_of, watched_display, write_depth_truth};
use super::sim_rig::{ObservedLens, ScheduledFault, SimCapture, World, screen_observer};
use crate::extract::live::LiveExtractor;
use crate::hardware::FocusLens;
use crate::hardware::camera::capture::{FrameTap, LiveCapture};
use crate::hardware::camera::recorder::FrameCompression;
use crate::hardware::clock::Clock;
use crate::hardware::display::encoding::DisplayEncoding;
use crate::hardware::display::{
    HeadlessPresenter, Keys, ObservedPresenter, Presenter, ShowObserver, StimulusImage,
};
#[cfg(feature = "window")]
use crate::hardware::display::{
    frame::FrameComposer,
    window::{LateHook, WindowKeys, WindowPresenter, WindowSettings},
};
use crate::hardware::optotune::{LensExchange, Optotune};
use crate::hardware::rig::subject::SubjectParams;
use crate::hardware::rig::{
    CalibratedLens, DisplaySpec, LensPort, MonitorChoice, PresenterKind, Rig,
};
use crate::hardware::sim::autorefractor::Instrument;
use crate::hardware::sim::{Appearance, AutorefractorSim, EmulatorConfig, LensEmulator};
use crate::record::event::JournalEvent;
use crate::record::journal::{Event, Journal};
use crate::record::protocol::Protocol;
use crate::record::schedule::Trial;
use crate::record::session_dir::SessionDir;
use crate::simulation::retina::RetinalImage;
use crate::simulation::subject::SimSubject;
use crate::stimuli::Manifest;

/// A stimulus window: where it goes and how images are encoded for it.
// Read by the window presenter, which the `window` feature builds.
#[cfg_attr(not(feature = "window"), allow(dead_code))]
pub(crate) struct WindowPlan {
    pub display: DisplaySpec,
    pub monitor: MonitorChoice,
    pub photodiode_px: Option<usize>,
    pub encoding: DisplayEncoding,
}

/// Which devices a session drives, decided once from the rig.
pub(crate) enum DevicePlan {
    /// The emulated lens, the simulated subject watching the presenter (headless, or a
    /// window for a demonstration), the simulated autorefractor filming it.
    Simulated {
        instrument: Instrument,
        appearance_seed: u64,
        subject: SubjectParams,
        window: Option<WindowPlan>,
    },
    /// The Lens Driver 4 on its serial port, a live camera, the stimulus window.
    Real {
        port: String,
        camera: LiveCamera,
        window: WindowPlan,
    },
}

/// The plan and what every plan shares: the camera's rate and how frames are stored.
pub(crate) struct SessionPlan {
    pub devices: DevicePlan,
    pub fps: f64,
    pub compression: FrameCompression,
}

impl SessionPlan {
    /// A real window (and so the machine's clock) instead of the headless presenter.
    pub(crate) fn window(&self) -> bool {
        match &self.devices {
            DevicePlan::Simulated { window, .. } => window.is_some(),
            DevicePlan::Real { .. } => true,
        }
    }

    /// A real lens and camera (no simulated subject).
    pub(crate) fn real(&self) -> bool {
        matches!(self.devices, DevicePlan::Real { .. })
    }

    /// The plan for `rig`, or why a session cannot run on it.
    pub(crate) fn of(rig: &Rig) -> Result<SessionPlan, SessionError> {
        let camera = rig.camera.as_ref().ok_or_else(|| {
            SessionError::Unsupported(format!(
                "rig {:?} has no [camera] table; add one (source = \"sim\" or a device)",
                rig.name
            ))
        })?;
        let window = window_plan(rig);
        let name = &rig.name;
        let devices = match (&rig.lens.port, CameraPlan::of(&camera.source), &rig.subject) {
            (
                LensPort::Simulated,
                CameraPlan::Simulated {
                    instrument,
                    appearance_seed,
                },
                Some(subject),
            ) => DevicePlan::Simulated {
                instrument: instrument.clone(),
                appearance_seed,
                subject: subject.clone(),
                window,
            },
            (_, CameraPlan::Simulated { .. }, None) => {
                return Err(SessionError::Unsupported(format!(
                    "rig {name:?} films a simulated eye but has no [subject] table to simulate"
                )));
            }
            (LensPort::Serial(port), CameraPlan::Simulated { .. }, Some(_)) => {
                return Err(SessionError::Unsupported(format!(
                    "rig {name:?} mixes a real lens ({port}) with a simulated camera and subject; use port = \"sim\""
                )));
            }
            (LensPort::Simulated, CameraPlan::Live(_), _) => {
                return Err(SessionError::Unsupported(format!(
                    "rig {name:?} films a real eye but drives the simulated lens; set [lens] port to the Lens Driver's serial port"
                )));
            }
            (LensPort::Serial(_), CameraPlan::Live(_), Some(_)) => {
                return Err(SessionError::Unsupported(format!(
                    "rig {name:?} has a real lens and camera and a [subject] table; the simulated subject only watches simulated devices, remove the table"
                )));
            }
            (LensPort::Serial(port), CameraPlan::Live(camera), None) => {
                let Some(window) = window else {
                    return Err(SessionError::Unsupported(format!(
                        "rig {name:?} has a real lens and camera but no stimulus window; set [display] presenter = \"window\""
                    )));
                };
                camera.check_built_in()?;
                DevicePlan::Real {
                    port: port.clone(),
                    camera,
                    window,
                }
            }
        };
        Ok(SessionPlan {
            devices,
            fps: camera.fps,
            compression: camera.compression,
        })
    }
}

/// The rig's stimulus window, if it has one. A window display always has a transfer
/// function (the rig refuses one without).
fn window_plan(rig: &Rig) -> Option<WindowPlan> {
    let display = rig.display.as_ref()?;
    let PresenterKind::Window {
        monitor,
        photodiode_px,
    } = &display.presenter
    else {
        return None;
    };
    Some(WindowPlan {
        display: display.clone(),
        monitor: monitor.clone(),
        photodiode_px: *photodiode_px,
        encoding: display.encoding.clone()?,
    })
}

fn exchange_event(clock: &dyn Clock, x: &LensExchange<'_>) -> [Event; 2] {
    let hex = |b: &[u8]| b.iter().map(|v| format!("{v:02x}")).collect::<String>();
    let now = clock.now_ns();
    let command = JournalEvent::LensCommand {
        command: x.command.to_string(),
        sent: hex(x.sent),
        attempt: x.attempt as u64,
        drained: x.drained as u64,
    };
    let reply = JournalEvent::LensReply {
        command: x.command.to_string(),
        reply: hex(x.reply),
        round_trip_us: x.round_trip.as_micros() as u64,
        error: x.error.clone(),
    };
    [Event::at(now, command), Event::at(now, reply)]
}

/// What shows a session's stimuli and reads its keys.
pub(crate) enum SessionDisplay {
    Headless(ObservedPresenter<HeadlessPresenter>, SimKeys),
    #[cfg(feature = "window")]
    Window(Box<ObservedPresenter<WindowPresenter>>, WindowKeys),
}

/// As Psychtoolbox's sync tests do: a window whose flips are not locked to the refresh
/// is refused (onset times would be when the flip call returned), or with `allow` run
/// with the warning this returns for the journal.
#[cfg(feature = "window")]
fn unsynced_warning(
    stats: &crate::hardware::display::window::FlipStats,
    allow: bool,
) -> Result<Option<String>, SessionError> {
    if stats.frame_locked() {
        return Ok(None);
    }
    let why = stats.sync.trim_start_matches("none: ").to_string();
    if !allow {
        return Err(SessionError::UnsyncedFlips { why });
    }
    Ok(Some(format!(
        "flips are not frame-locked ({why}); run with --allow-unsynced: onset times are when \
         the flip call returned"
    )))
}

impl SessionDisplay {
    /// Opens the planned window with every screen the schedule shows composed.
    #[cfg(feature = "window")]
    fn window(
        inputs: &DeviceInputs<'_>,
        plan: &WindowPlan,
        observer: ShowObserver,
    ) -> Result<SessionDisplay, SessionError> {
        let (journal, clock) = (inputs.journal, inputs.clock);
        let WindowPlan {
            display,
            monitor,
            photodiode_px,
            encoding,
        } = plan;
        let settings = WindowSettings {
            monitor: monitor.clone(),
            width_px: display.width_px,
            height_px: display.height_px,
            refresh_hz: display.refresh_hz,
            title: format!("accom {}", inputs.protocol.header.name),
        };
        let scales: Vec<(String, f64)> = inputs
            .schedule
            .iter()
            .map(|t| {
                (
                    t.stimulus.clone(),
                    inputs
                        .rig
                        .chain
                        .retinal_size_scale(t.fixation_lens_power_d, t.lens_power_d),
                )
            })
            .collect();
        let (late_journal, late_clock) = (journal.clone(), clock.clone());
        let late_hook: LateHook = Box::new(move |late| {
            let late = JournalEvent::FrameLate {
                tick_ns: late.t_ns,
                interval_ms: late.interval_ns as f64 * 1e-6,
            };
            let event = Event::at(late_clock.now_ns(), late);
            // A failing journal shows at the runner's next write, which stops.
            let _ = late_journal
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .write(&event);
        });
        let question = inputs
            .protocol
            .comparison
            .as_ref()
            .map_or("Left arrow: the first. Right arrow: the second.", |c| {
                c.question.as_str()
            });
        let (presenter, keys) = WindowPresenter::open(
            &settings,
            question,
            |background| {
                FrameComposer::new(
                    display.width_px,
                    display.height_px,
                    encoding,
                    background,
                    *photodiode_px,
                )
            },
            &stimulus_images(inputs.protocol, inputs.manifest, inputs.manifest_dir),
            &scales,
            clock.clone(),
            Some(late_hook),
        )?;
        if let Some(message) = unsynced_warning(&presenter.window().stats(), inputs.allow_unsynced)?
        {
            let event = Event::at(
                clock.now_ns(),
                JournalEvent::Warning {
                    trial: None,
                    message,
                },
            );
            journal
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .write(&event)?;
        }
        Ok(SessionDisplay::Window(
            Box::new(ObservedPresenter::new(presenter, observer)),
            keys,
        ))
    }

    #[cfg(not(feature = "window"))]
    fn window(
        _: &DeviceInputs<'_>,
        _: &WindowPlan,
        _: ShowObserver,
    ) -> Result<SessionDisplay, SessionError> {
        Err(SessionError::Unsupported(
            "this accom was built without the `window` feature; rebuild with default \
             features to show stimuli in a window"
                .into(),
        ))
    }

    pub(crate) fn parts(&mut self) -> (&mut dyn Presenter, &mut dyn Keys) {
        match self {
            SessionDisplay::Headless(p, k) => (p, k),
            #[cfg(feature = "window")]
            SessionDisplay::Window(p, k) => (p.as_mut(), k),
        }
    }

    /// For a window, the frame-interval statistics journaled at the session's end.
    pub(crate) fn timing_events<'a>(&self) -> Option<Box<dyn FnMut(u64) -> Vec<Event> + 'a>> {
        match self {
            SessionDisplay::Headless(..) => None,
            #[cfg(feature = "window")]
            SessionDisplay::Window(p, _) => {
                let stats = p.inner.window().shared_stats();
                let monitor = p.inner.window().monitor.name.clone();
                Some(Box::new(move |now| {
                    let s = stats.lock().unwrap_or_else(|p| p.into_inner()).clone();
                    let timing = crate::record::event::DisplayTiming {
                        monitor: monitor.clone(),
                        flips: s.flips,
                        intervals: s.intervals,
                        late: s.late,
                        period_ms: s.period_ms,
                        mean_ms: s.mean_ms,
                        sd_ms: s.sd_ms,
                        min_ms: s.min_ms,
                        max_ms: s.max_ms,
                        blit_mean_ms: s.blit_mean_ms,
                        blit_max_ms: s.blit_max_ms,
                        sync: s.sync.clone(),
                        measured_period_ms: s.measured_period_ms,
                        missed_flips: s.missed_flips,
                        missed_refreshes: s.missed_refreshes,
                    };
                    vec![Event::at(now, JournalEvent::DisplayTiming(timing))]
                }))
            }
        }
    }
}

/// Every image the protocol shows, with the digest the manifest recorded.
fn stimulus_images(
    protocol: &Protocol,
    manifest: &Manifest,
    manifest_dir: &Path,
) -> Vec<StimulusImage> {
    protocol
        .images()
        .iter()
        .filter_map(|id| manifest.images.get(id))
        .map(|img| StimulusImage {
            id: img.id.clone(),
            path: manifest_dir.join(&img.file),
            png_sha256: img.png_sha256.clone(),
        })
        .collect()
}

/// A headless presenter with every image the protocol shows, checked against the manifest.
pub(crate) fn headless_presenter(
    protocol: &Protocol,
    manifest: &Manifest,
    manifest_dir: &Path,
    refresh_hz: f64,
) -> Result<HeadlessPresenter, SessionError> {
    Ok(HeadlessPresenter::new(
        &stimulus_images(protocol, manifest, manifest_dir),
        refresh_hz,
    )?)
}

/// The Lens Driver 4 emulator on a pseudo-terminal.
pub(crate) fn spawn_emulator() -> Result<LensEmulator, SessionError> {
    LensEmulator::spawn(EmulatorConfig::default()).map_err(|source| SessionError::Io {
        path: PathBuf::from("lens emulator pseudo-terminal"),
        source,
    })
}

/// Opens the lens driver at `port` with every exchange journaled.
pub(crate) fn open_driver(
    port: &str,
    rig: &Rig,
    journal: &Arc<Mutex<Journal>>,
    clock: &Arc<dyn Clock>,
) -> Result<Optotune, SessionError> {
    let mut driver = Optotune::open(port, rig.lens.driver.clone())?;
    let (journal, clock) = (journal.clone(), clock.clone());
    driver.set_exchange_hook(Box::new(move |x| {
        let mut j = journal.lock().unwrap_or_else(|p| p.into_inner());
        for e in exchange_event(clock.as_ref(), x) {
            // A failing journal shows at the next write by the runner, which stops.
            let _ = j.write(&e);
        }
    }));
    Ok(driver)
}

/// What building a session's devices reads besides the plan.
pub(crate) struct DeviceInputs<'a> {
    pub dir: &'a SessionDir,
    pub protocol: &'a Protocol,
    pub rig: &'a Rig,
    pub manifest: &'a Manifest,
    pub manifest_dir: &'a Path,
    /// Every screen the window composes ahead (the `window` feature), every image the
    /// simulated subject compares.
    pub schedule: &'a [Trial],
    /// Seeds the simulated subject (its noise, blinks, key presses).
    pub subject_seed: u64,
    /// Which run of the session this is (0 for the start, then one per resume).
    pub run_index: usize,
    pub clock_start_ns: u64,
    /// Faults to inject into the emulated lens driver.
    pub faults: &'a [ScheduledFault],
    /// Write the simulated subject's hidden state beside the session.
    pub sim_truth: bool,
    /// The monitor's live extraction, offered every captured frame.
    pub live: Option<Arc<LiveExtractor>>,
    /// Run a window whose flips are not frame-locked (journaled), instead of refusing.
    #[cfg_attr(not(feature = "window"), allow(dead_code))]
    pub allow_unsynced: bool,
    /// The session's journal (device events) and clock.
    pub journal: &'a Arc<Mutex<Journal>>,
    pub clock: &'a Arc<dyn Clock>,
}

/// The lens, display and camera of a session.
pub(crate) type SessionDevices = (SessionDisplay, Box<dyn FocusLens>, Box<dyn Capture>);

/// Builds the planned devices.
pub(crate) fn build(
    plan: &SessionPlan,
    inputs: &DeviceInputs<'_>,
) -> Result<SessionDevices, SessionError> {
    match &plan.devices {
        DevicePlan::Simulated {
            instrument,
            appearance_seed,
            subject,
            window,
        } => simulated_devices(
            inputs,
            SimulatedParts {
                instrument,
                appearance_seed: *appearance_seed,
                subject,
                window: window.as_ref(),
                fps: plan.fps,
                compression: plan.compression,
            },
        ),
        DevicePlan::Real {
            port,
            camera,
            window,
        } => real_devices(inputs, port, camera, window, plan),
    }
}

/// The simulated plan's parts, borrowed.
struct SimulatedParts<'a> {
    instrument: &'a Instrument,
    appearance_seed: u64,
    subject: &'a SubjectParams,
    window: Option<&'a WindowPlan>,
    fps: f64,
    compression: FrameCompression,
}

/// Every image the protocol shows as the simulated subject sees it (its spectrum per
/// primary at the display's pitch and primaries), reduced in parallel.
fn retinal_images(
    inputs: &DeviceInputs<'_>,
) -> Result<BTreeMap<String, Arc<RetinalImage>>, SessionError> {
    retinal_images_of(
        inputs.protocol,
        inputs.rig,
        inputs.manifest,
        inputs.manifest_dir,
    )
}

/// Every image `protocol` shows, as a simulated subject on `rig` sees it.
pub fn retinal_images_of(
    protocol: &Protocol,
    rig: &Rig,
    manifest: &Manifest,
    manifest_dir: &Path,
) -> Result<BTreeMap<String, Arc<RetinalImage>>, SessionError> {
    use rayon::prelude::*;
    let (display, primary_nm) = watched_display(rig)?;
    let central_field_e2_deg = rig.subject.as_ref().and_then(|s| s.central_field_e2_deg);
    stimulus_images(protocol, manifest, manifest_dir)
        .par_iter()
        .map(|image| {
            let failed = |reason: String| crate::hardware::DeviceError::File {
                device: "simulated subject".into(),
                attempted: format!("looking at {}", image.id),
                path: image.path.clone(),
                reason,
            };
            let rgb =
                crate::render::scene::load_png(&image.path).map_err(|e| failed(e.to_string()))?;
            let [r, g, b] = &rgb.planes;
            let retinal = RetinalImage::new(
                [r, g, b],
                display.pitch_arcmin,
                primary_nm,
                central_field_e2_deg,
            )
            .map_err(|e| failed(e.to_string()))?;
            Ok((image.id.clone(), Arc::new(retinal)))
        })
        .collect()
}

/// The simulated rig: the Lens Driver 4 emulator through the real driver, the simulated
/// subject watching the presenter, the simulated autorefractor filming it.
fn simulated_devices(
    inputs: &DeviceInputs<'_>,
    parts: SimulatedParts<'_>,
) -> Result<SessionDevices, SessionError> {
    let (journal, dyn_clock) = (inputs.journal, inputs.clock);
    let rig = inputs.rig;
    let world = Arc::new(Mutex::new(World::default()));
    let subject_params = parts.subject;
    let refresh_hz = rig.display.as_ref().map_or(60.0, |d| d.refresh_hz);

    // What the subject makes of the depth of every image it will compare.
    let judged = depth_judgements_of(
        inputs.schedule,
        inputs.protocol,
        rig,
        subject_params,
        inputs.manifest,
        inputs.manifest_dir,
    )?;
    if let Some(path) = inputs.dir.sim_depth_truth_csv()
        && inputs.sim_truth
        && !judged.is_empty()
    {
        write_depth_truth(&path, &judged)?;
    }

    // Presenter: every image the protocol shows, verified against the manifest.
    let display = match parts.window {
        Some(window) => SessionDisplay::window(inputs, window, screen_observer(world.clone()))?,
        None => SessionDisplay::Headless(
            ObservedPresenter::new(
                headless_presenter(
                    inputs.protocol,
                    inputs.manifest,
                    inputs.manifest_dir,
                    refresh_hz,
                )?,
                screen_observer(world.clone()),
            ),
            SimKeys::new(subject_params, inputs.subject_seed ^ 0x5eed_c401).with_judgements(judged),
        ),
    };
    let images = retinal_images(inputs)?;

    // Lens: the emulator on a pseudo-terminal, driven through the real driver.
    let emulator = Arc::new(spawn_emulator()?);
    let driver = open_driver(
        &emulator.port_path().display().to_string(),
        rig,
        journal,
        dyn_clock,
    )?;
    let lens = ObservedLens::new(
        CalibratedLens::new(driver, rig.lens.drive.clone(), rig.chain.clone()),
        dyn_clock.clone(),
        world.clone(),
        emulator.clone(),
        inputs.faults.to_vec(),
    );

    // Camera: the simulated autorefractor filming the simulated subject.
    let appearance = Appearance::nominal(parts.appearance_seed);
    let subject = SimSubject::new(
        subject_params.clone(),
        appearance.clone(),
        inputs.subject_seed,
    );
    let truth_path = inputs.dir.sim_truth_csv();
    let mut capture = SimCapture::new(
        subject,
        AutorefractorSim::new(parts.instrument.clone(), appearance),
        rig.chain.clone(),
        images,
        &inputs.dir.frames(),
        parts.fps,
        inputs.clock_start_ns,
        world,
        inputs.subject_seed ^ inputs.run_index as u64,
        if inputs.sim_truth {
            truth_path.as_deref()
        } else {
            None
        },
        parts.compression,
    )?;
    if let Some(live) = &inputs.live {
        capture.offer_frames_to(live.clone());
    }
    Ok((display, Box::new(lens), Box::new(capture)))
}

/// A real rig: the Lens Driver 4 on its serial port, the stimulus window, and the
/// camera captured live on the machine's clock.
fn real_devices(
    inputs: &DeviceInputs<'_>,
    port: &str,
    camera: &LiveCamera,
    window: &WindowPlan,
    plan: &SessionPlan,
) -> Result<SessionDevices, SessionError> {
    let (journal, dyn_clock) = (inputs.journal, inputs.clock);
    let rig = inputs.rig;
    let (grabber, device, opened) = open_grabber(camera, plan.fps)?;
    let details = opened
        .into_iter()
        .map(|(key, value)| (key.to_string(), value))
        .collect();
    let opened = JournalEvent::CameraOpen {
        device: device.clone(),
        details,
    };
    let event = Event::at(dyn_clock.now_ns(), opened);
    journal
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .write(&event)?;
    let capture = LiveCapture::start(
        grabber,
        &device,
        &inputs.dir.frames(),
        dyn_clock.clone(),
        plan.compression,
        inputs.live.clone().map(|live| -> FrameTap {
            // The monitor shares the frame, offered without waiting.
            Box::new(move |frame| {
                live.offer(frame);
            })
        }),
    )?;
    let display = SessionDisplay::window(inputs, window, Box::new(|_, _| {}))?;
    let driver = open_driver(port, rig, journal, dyn_clock)?;
    let lens = CalibratedLens::new(driver, rig.lens.drive.clone(), rig.chain.clone());
    Ok((display, Box::new(lens), Box::new(capture)))
}

#[cfg(test)]
mod tests {
    #[cfg(feature = "window")]
    #[test]
    fn a_window_without_frame_locked_flips_is_refused_unless_allowed() {
        use super::unsynced_warning;
        use crate::hardware::display::window::FlipStats;
        let mut unsynced = FlipStats::default();
        unsynced.sync = "none: the X server has no Present extension".into();
        let refused = unsynced_warning(&unsynced, false).unwrap_err();
        let message = refused.to_string();
        assert!(message.contains("no Present extension") && message.contains("--allow-unsynced"));
        assert!(
            !refused.is_bad_input(),
            "a rig that cannot lock flips is exit 1, not 2"
        );
        let warning = unsynced_warning(&unsynced, true).unwrap().unwrap();
        assert!(warning.contains("not frame-locked (the X server has no Present extension)"));
        let mut locked = FlipStats::default();
        locked.sync = "present".into();
        assert_eq!(unsynced_warning(&locked, false).unwrap(), None);
    }
}
