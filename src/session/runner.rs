//! The timeline: one loop on one clock drives the lens, the presenter and frame capture.
//!
//! Each trial: the fixation image at the fixation distance; at stimulus onset the
//! stimulus (a rendered image, or for Real Change the lens moving the plane, its command
//! sent `lead` before onset so the lens has settled when the onset flips); then a grey
//! blank, during which the lens returns to the fixation distance. Frames are captured
//! throughout. The journal gets every phase onset (requested and visible times), every
//! lens set (commanded, done, settled) and every frame drop, and is synced at each trial
//! boundary. Ctrl-C or a device error puts the lens in its safe state, journals why, and
//! ends the session as incomplete.
//!
//! Past 600 lines as one file: a trial's timeline is decided here and nowhere else (docs/
//! architecture.md), so its phases, lens sets, flips, frames and breaks stay together; the
//! forced-choice trial (`runner/choice.rs`) and the closed-loop stimulus phase
//! (`runner/follow_focus.rs`) are the runner's own children.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use super::error::SessionError;
use crate::extract::live::LiveExtractor;
pub use crate::hardware::camera::capture::FrameDrop;
use crate::hardware::clock::Clock;
pub use crate::hardware::display::Keys;
use crate::hardware::display::{Awaiting, Flipped, KeyPress, Presenter, Screen, SubjectKey};
use crate::hardware::{DeviceError, FocusLens};
use crate::monitor::live::Monitor;
use crate::monitor::status::RunStatus;
use crate::optics::chain::OpticalChain;
use crate::record::event::{
    FlipTiming, JournalEvent as J, LensSet, PhaseOnset, TrialEnd, TrialStart,
};
use crate::record::journal::{Event, Journal};
use crate::record::protocol::{SteadyFixation, Timing};
use crate::record::schedule::Trial;
use crate::session::closed_loop::{ClosedLoopFeed, LOCKSTEP_STEP_NS, LOCKSTEP_WAIT};
use crate::session::watch::{CameraChange, CameraWatch};

mod choice;
mod follow_focus;

/// Frame capture as the runner sees it: the camera records on its own; the runner lets
/// it catch up to a time (a simulated camera renders up to it) and collects drops.
pub trait Capture {
    /// Captures every frame before `t_ns`; returns frames lost since the last call.
    fn advance_to(&mut self, t_ns: u64) -> Result<Vec<FrameDrop>, DeviceError>;

    /// Waits until captured frames are on disk; returns how many are.
    fn sync(&mut self) -> Result<u64, DeviceError> {
        Ok(0)
    }

    /// Stops capturing once every frame is on disk; returns how many are.
    fn finish(&mut self) -> Result<u64, DeviceError> {
        self.sync()
    }

    /// Frames captured in this run so far (the camera watch sees a stall as no change).
    fn captured(&self) -> u64;
}

/// The devices a session drives.
pub struct Devices<'a> {
    pub lens: &'a mut dyn FocusLens,
    pub presenter: &'a mut dyn Presenter,
    pub capture: &'a mut dyn Capture,
    pub keys: &'a mut dyn Keys,
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Complete {
        trials_run: usize,
    },
    Incomplete {
        trials_run: usize,
        reason: String,
        interrupted: bool,
        lens_safe: bool,
    },
}

/// Why the timeline stopped early.
enum Stop {
    Interrupted,
    /// The abort key.
    Aborted,
    Device(DeviceError),
    Journal(SessionError),
}

impl From<SessionError> for Stop {
    fn from(e: SessionError) -> Self {
        Stop::Journal(e)
    }
}

impl From<DeviceError> for Stop {
    fn from(e: DeviceError) -> Self {
        Stop::Device(e)
    }
}

/// Runs trials on a timeline.
pub struct Runner<'a> {
    pub journal: Arc<Mutex<Journal>>,
    pub clock: Arc<dyn Clock>,
    pub devices: Devices<'a>,
    pub timing: Timing,
    /// How long before onset a Real Change lens command is sent (the lens's settle time).
    pub lens_settle_ns: u64,
    pub interrupt: Arc<AtomicBool>,
    /// The lens power last set, to skip needless commands.
    lens_power_d: Option<f64>,
    on_trial_end: Option<Box<dyn FnMut(usize) + 'a>>,
    /// For retinal-size compensation (`None`: images shown as rendered).
    chain: Option<OpticalChain>,
    /// The live monitor, for a steady-fixation start.
    fixation_watch: Option<Monitor>,
    /// What closed-loop trials follow the eye with.
    closed_loop: Option<ClosedLoopFeed>,
    /// On the virtual clock, the live extraction the clock waits for at every step.
    lockstep: Option<Arc<LiveExtractor>>,
    /// The key the session waits for, and the first such press since it began waiting.
    awaiting: Awaiting,
    answer: Option<KeyPress>,
    before_end: Option<Box<dyn FnMut(u64) -> Vec<Event> + 'a>>,
    /// The experimenter's status line, and when it is next refreshed.
    status: RunStatus,
    on_status: Option<StatusCallback<'a>>,
    next_status_ns: u64,
    camera: CameraWatch,
}

/// Told the status line's contents (the terminal draws it).
type StatusCallback<'a> = Box<dyn FnMut(&RunStatus) + 'a>;

/// Grey screen before the first trial of a run.
const SETUP_NS: u64 = 1_000_000_000;
/// [`SETUP_NS`] in seconds, for a session's plan.
pub(crate) const SETUP_S: f64 = SETUP_NS as f64 * 1e-9;
/// How often the status line is refreshed between phases (session time).
const STATUS_NS: u64 = 250_000_000;
/// How often a steady-fixation start asks the monitor (a frame and a half at 30 Hz).
const STEADY_POLL_NS: u64 = 50_000_000;

fn s_to_ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

impl<'a> Runner<'a> {
    pub fn new(
        journal: Arc<Mutex<Journal>>,
        clock: Arc<dyn Clock>,
        devices: Devices<'a>,
        timing: Timing,
        lens_settle_ns: u64,
        interrupt: Arc<AtomicBool>,
    ) -> Self {
        Runner {
            journal,
            clock,
            devices,
            timing,
            lens_settle_ns,
            interrupt,
            lens_power_d: None,
            on_trial_end: None,
            chain: None,
            fixation_watch: None,
            closed_loop: None,
            lockstep: None,
            awaiting: Awaiting::Nothing,
            answer: None,
            before_end: None,
            status: RunStatus::default(),
            on_status: None,
            next_status_ns: 0,
            camera: CameraWatch::default(),
        }
    }

    /// Called with the status at every phase and every quarter second of session time.
    pub fn on_status(&mut self, callback: StatusCallback<'a>) {
        self.on_status = Some(callback);
    }

    fn publish_status(&mut self) {
        self.status.frames = self.devices.capture.captured();
        self.status.camera_stalled = self.camera.stalled();
        self.next_status_ns = self.now() + STATUS_NS;
        if let Some(callback) = self.on_status.as_mut() {
            callback(&self.status);
        }
    }

    /// Journals and warns when the camera stalls or comes back.
    fn watch_camera(&mut self, now_ns: u64) -> Result<(), Stop> {
        match self.camera.observe(now_ns, self.devices.capture.captured()) {
            Some(CameraChange::Stalled { last_frame_ns }) => {
                tracing::warn!(
                    "camera: no frame for {:.1} s (stalled? check the cable and the capture card)",
                    now_ns.saturating_sub(last_frame_ns) as f64 * 1e-9
                );
                self.log(Event::at(now_ns, J::CameraStalled { last_frame_ns }))?;
                self.publish_status();
            }
            Some(CameraChange::Resumed { stalled_ns }) => {
                tracing::warn!(
                    "camera: frames again after {:.1} s without",
                    stalled_ns as f64 * 1e-9
                );
                let stalled_ms = stalled_ns as f64 * 1e-6;
                self.log(Event::at(now_ns, J::CameraResumed { stalled_ms }))?;
            }
            None => {}
        }
        Ok(())
    }

    /// Keeps the retinal size of Real Change stimuli constant: each is magnified by the
    /// ratio of the chain's magnification at the fixation power to that at the trial's.
    pub fn compensate_retinal_size(&mut self, chain: OpticalChain) {
        self.chain = Some(chain);
    }

    /// Starts stimuli on steady fixation (when the protocol asks for it) as `monitor`
    /// measures it.
    pub fn watch_fixation(&mut self, monitor: Monitor) {
        self.fixation_watch = Some(monitor);
    }

    /// When a steady-fixation trial's stimulus starts: once the monitor says the eye has
    /// been steady since the fixation flip (at least `fixation_s` after it), or at the
    /// timeout; `lead_ns` before onset is what the lens and presenter need. Journals
    /// `fixation_steady` with the verdict.
    fn steady_onset(
        &mut self,
        trial: usize,
        fixation_ns: u64,
        steady: SteadyFixation,
        lead_ns: u64,
    ) -> Result<u64, Stop> {
        let Some(monitor) = self.fixation_watch.clone() else {
            return Ok(fixation_ns + s_to_ns(self.timing.fixation_s));
        };
        let earliest = fixation_ns + s_to_ns(self.timing.fixation_s);
        let latest = fixation_ns + s_to_ns(steady.timeout_s);
        self.wait_until(earliest.saturating_sub(lead_ns))?;
        loop {
            let now = self.now();
            let reading = monitor.steadiness(fixation_ns, steady.steady_s, steady.tolerance_d);
            if reading.steady || now + lead_ns >= latest {
                let onset_ns = (now + lead_ns).clamp(earliest, latest.max(earliest));
                self.log(Event::at(
                    now,
                    J::FixationSteady {
                        trial,
                        steady: reading.steady,
                        onset_ns,
                        fixation_s: (onset_ns - fixation_ns) as f64 * 1e-9,
                        range_d: reading.range_d,
                        valid_fraction: reading.valid_fraction,
                        through_ns: reading.through_ns,
                    },
                ))?;
                if !reading.steady {
                    tracing::warn!(
                        trial,
                        "fixation: not steady after {:.1} s; the stimulus starts unsteady",
                        steady.timeout_s
                    );
                }
                return Ok(onset_ns);
            }
            self.wait_until(now + STEADY_POLL_NS)?;
        }
    }

    /// Lets closed-loop trials follow the eye as `feed` measures it.
    pub fn close_loop(&mut self, feed: ClosedLoopFeed) {
        self.closed_loop = Some(feed);
    }

    /// Keeps a virtual clock in step with `live`: it advances at most a few ms at a time
    /// and waits at each step until every frame offered is measured, so what the session
    /// decides from live values (a closed loop, a steady start) sees what its clock passed.
    pub fn keep_in_step(&mut self, live: Arc<LiveExtractor>) {
        self.lockstep = Some(live);
    }

    /// Events to journal just before `session_end` (given the time), e.g. display timing.
    pub fn before_end(&mut self, events: Box<dyn FnMut(u64) -> Vec<Event> + 'a>) {
        self.before_end = Some(events);
    }

    /// Called with the count of trials this run has completed, after each one.
    pub fn on_trial_end(&mut self, callback: Box<dyn FnMut(usize) + 'a>) {
        self.on_trial_end = Some(callback);
    }

    fn log(&self, event: Event) -> Result<(), SessionError> {
        Ok(self
            .journal
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .write(&event)?)
    }

    fn sync_journal(&self) -> Result<(), SessionError> {
        Ok(self
            .journal
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .sync()?)
    }

    fn now(&self) -> u64 {
        self.clock.now_ns()
    }

    /// Journals every key pressed since the last poll; the abort key stops the session,
    /// and the first press of the awaited kind becomes the answer.
    fn poll_keys(&mut self) -> Result<(), Stop> {
        while let Some(press) = self.devices.keys.poll(self.now(), self.awaiting) {
            let key = press.key.name().to_string();
            let pressed_ns = press.t_ns;
            self.log(Event::at(self.now(), J::Key { key, pressed_ns }))?;
            let wanted = match self.awaiting {
                Awaiting::Nothing => false,
                Awaiting::Continue => press.key == SubjectKey::Continue,
                Awaiting::Choice => matches!(press.key, SubjectKey::First | SubjectKey::Second),
            };
            if press.key == SubjectKey::Abort {
                return Err(Stop::Aborted);
            }
            if wanted && self.answer.is_none() {
                self.answer = Some(press);
            }
        }
        Ok(())
    }

    /// Lets time pass until `t_ns`, capturing frames, journaling drops, watching Ctrl-C
    /// and the keys.
    fn wait_until(&mut self, t_ns: u64) -> Result<(), Stop> {
        loop {
            if self.interrupt.load(Ordering::SeqCst) {
                return Err(Stop::Interrupted);
            }
            self.poll_keys()?;
            let now = self.now();
            if now >= t_ns {
                break;
            }
            let lockstep = self.lockstep.as_ref();
            let poll_ns = match lockstep {
                Some(_) => LOCKSTEP_STEP_NS.min(self.clock.poll_interval_ns()),
                None => self.clock.poll_interval_ns(),
            };
            let step = t_ns.min(now.saturating_add(poll_ns));
            let drops = self.devices.capture.advance_to(step)?;
            if let Some(live) = lockstep
                && !live.wait_delivered(LOCKSTEP_WAIT)
            {
                tracing::warn!(
                    "live extraction: frames not measured after {} s; the session goes on without them",
                    LOCKSTEP_WAIT.as_secs()
                );
            }
            self.status.dropped += drops.len() as u64;
            for d in drops {
                tracing::warn!(
                    sequence = d.sequence,
                    "camera: frame at {:.3} s dropped ({})",
                    d.t_ns as f64 * 1e-9,
                    d.reason
                );
                // Journal time is when it was written; the frame's own time is a field.
                let drop = J::FrameDrop {
                    frame_t_ns: d.t_ns,
                    sequence: d.sequence,
                    reason: d.reason.to_string(),
                };
                self.log(Event::at(self.now(), drop))?;
            }
            self.watch_camera(now)?;
            if now >= self.next_status_ns {
                self.publish_status();
            }
            self.clock.sleep_until(step);
        }
        Ok(())
    }

    fn set_lens(&mut self, trial: Option<usize>, power_d: f64, purpose: &str) -> Result<u64, Stop> {
        if self
            .lens_power_d
            .is_some_and(|p| (p - power_d).abs() < 1e-9)
        {
            return Ok(self.now());
        }
        let commanded_ns = self.now();
        let readback_d = self.devices.lens.set_power_d(power_d)?;
        let done_ns = self.now();
        let settled_ns = done_ns + self.lens_settle_ns;
        // A set that takes longer than the lens takes to settle delays the trial's timeline.
        if done_ns - commanded_ns > self.lens_settle_ns {
            tracing::warn!(
                trial,
                "lens: setting {power_d:+.2} D took {:.1} ms, longer than its {:.1} ms settle time",
                (done_ns - commanded_ns) as f64 * 1e-6,
                self.lens_settle_ns as f64 * 1e-6
            );
        }
        self.lens_power_d = Some(power_d);
        self.status.lens_power_d = Some(power_d);
        self.log(Event::at(
            commanded_ns,
            J::LensSet(LensSet {
                trial,
                purpose: purpose.to_string(),
                power_d,
                readback_d,
                commanded_ns,
                done_ns,
                settled_ns,
            }),
        ))?;
        Ok(settled_ns)
    }

    fn show(
        &mut self,
        trial: usize,
        phase: &str,
        screen: Screen<'_>,
        at_ns: u64,
    ) -> Result<u64, Stop> {
        let flipped = self.devices.presenter.show(screen, at_ns)?;
        // Journal time is when it was written (so the journal stays in time order); the
        // flip's own time is `visible_ns`.
        self.status.phase = phase.to_string();
        let onset = PhaseOnset {
            trial: Some(trial),
            phase: phase.to_string(),
            screen: screen.describe(),
            retinal_scale: match screen {
                Screen::Image { scale, .. } => Some(scale),
                _ => None,
            },
            requested_ns: Some(at_ns),
            flip: self.flip_timing(phase, &flipped),
        };
        self.log(Event::at(self.now(), J::PhaseOnset(onset)))?;
        self.publish_status();
        Ok(flipped.visible_ns)
    }

    /// A flip's time and, frame-locked, its refresh counters for its onset event; counts
    /// and warns about a missed refresh.
    fn flip_timing(&mut self, phase: &str, flipped: &Flipped) -> FlipTiming {
        let mut timing = FlipTiming {
            visible_ns: flipped.visible_ns,
            target_msc: None,
            msc: None,
            missed_refreshes: None,
        };
        if let Some(refresh) = flipped.refresh {
            *self.status.missed_refreshes.get_or_insert(0) += refresh.missed();
            timing.target_msc = Some(refresh.target_msc);
            timing.msc = Some(refresh.msc);
            timing.missed_refreshes = Some(refresh.missed());
            if refresh.missed() > 0 {
                tracing::warn!(
                    "display: the {phase} frame missed {} refresh(es) (queued for refresh {}, shown at {})",
                    refresh.missed(),
                    refresh.target_msc,
                    refresh.msc
                );
            }
        }
        timing
    }

    /// Waits until `at_ns`, then shows `screen` for phase `phase`.
    fn phase(
        &mut self,
        trial: usize,
        phase: &str,
        screen: Screen<'_>,
        at_ns: u64,
    ) -> Result<u64, Stop> {
        self.wait_until(at_ns.saturating_sub(self.devices.presenter.lead_ns()))?;
        self.show(trial, phase, screen, at_ns)
    }

    /// Waits for a key of the awaited kind (the abort key stops the session).
    fn answer(&mut self, awaiting: Awaiting) -> Result<KeyPress, Stop> {
        self.awaiting = awaiting;
        self.answer = None;
        let answered = loop {
            if let Some(press) = self.answer.take() {
                break press;
            }
            let next = self.now() + 50_000_000;
            self.wait_until(next)?;
        };
        self.awaiting = Awaiting::Nothing;
        Ok(answered)
    }

    /// Journals `trial_start` with what every trial has and, for a forced choice, its
    /// second interval; returns its time.
    fn start_trial(&mut self, t: &Trial, attempt: usize) -> Result<u64, Stop> {
        let start_ns = self.now();
        self.status.trial = Some(t.trial);
        self.status.condition = t.condition.clone();
        let shown = t.comparison.as_ref().filter(|_| self.timing.pair.is_some());
        let start = TrialStart {
            trial: t.trial,
            condition: t.condition.clone(),
            method: t.method.map(|m| m.name().to_string()),
            stimulus: t.stimulus.clone(),
            lens_power_d: t.lens_power_d,
            fixation_lens_power_d: t.fixation_lens_power_d,
            stimulus_demand_d: t.stimulus_demand_d,
            block: t.block,
            repeat: t.repeat,
            attempt,
            delta_d: shown.is_none().then_some(t.delta_d),
            second_method: shown.map(|s| s.second_method.name().to_string()),
            focus_d: shown.map(|_| t.stimulus_demand_d),
            second_stimulus: shown.map(|s| s.second.clone()),
        };
        self.log(Event::at(start_ns, J::TrialStart(start)))?;
        Ok(start_ns)
    }

    /// Waits for the frames so far to be on disk, journals `trial_end` and makes the
    /// journal durable: a crash after this point keeps the trial.
    fn end_trial(
        &mut self,
        trial: usize,
        stimulus_onset_ns: u64,
        blank_ns: Option<u64>,
    ) -> Result<(), Stop> {
        let frames_on_disk = self.devices.capture.sync()?;
        let end = TrialEnd {
            trial,
            stimulus_onset_ns,
            frames_on_disk,
            blank_ns,
        };
        self.log(Event::at(self.now(), J::TrialEnd(end)))?;
        self.sync_journal()?;
        Ok(())
    }

    fn run_trial(&mut self, t: &Trial, attempt: usize) -> Result<(), Stop> {
        if let (Some(shown), Some(pair)) = (&t.comparison, self.timing.pair) {
            return self.run_comparison(t, shown, pair, attempt);
        }
        let start_ns = self.start_trial(t, attempt)?;
        // Fixation: the plane (or a follow-fixation condition's scene, its ball there) at
        // the fixation distance; the lens is normally there from the previous blank.
        self.set_lens(Some(t.trial), t.fixation_lens_power_d, "fixation")?;
        let fixation_ns = self.show(
            t.trial,
            "fixation",
            Screen::image(t.fixation_image()),
            start_ns,
        )?;
        let real_change = (t.lens_power_d - t.fixation_lens_power_d).abs() > 1e-9;
        let onset_ns = match self.timing.steady {
            Some(steady) => {
                let lens_ns = if real_change { self.lens_settle_ns } else { 0 };
                let lead_ns = lens_ns.max(self.devices.presenter.lead_ns()) + STEADY_POLL_NS;
                self.steady_onset(t.trial, fixation_ns, steady, lead_ns)?
            }
            None => fixation_ns + s_to_ns(self.timing.fixation_s),
        };
        let mut settled_ns = None;
        if real_change {
            self.wait_until(onset_ns.saturating_sub(self.lens_settle_ns))?;
            settled_ns = Some(self.set_lens(Some(t.trial), t.lens_power_d, "stimulus")?);
        }
        self.wait_until(onset_ns.saturating_sub(self.devices.presenter.lead_ns()))?;
        // Real Change: the lens changes the screen's magnification; scaling the image by
        // the inverse keeps its retinal size what it was at the fixation power.
        let scale = match &self.chain {
            Some(chain) if real_change => {
                chain.retinal_size_scale(t.fixation_lens_power_d, t.lens_power_d)
            }
            _ => 1.0,
        };
        let screen = Screen::Image {
            id: &t.stimulus,
            scale,
        };
        let visible_ns = self.show(t.trial, "stimulus", screen, onset_ns)?;
        if let Some(settled) = settled_ns.filter(|s| *s > visible_ns) {
            let message = format!(
                "the lens settled {:.1} ms after stimulus onset",
                (settled - visible_ns) as f64 / 1e6
            );
            let trial = Some(t.trial);
            self.log(Event::at(visible_ns, J::Warning { trial, message }))?;
        }
        let blank_at = visible_ns + s_to_ns(self.timing.stimulus_s);
        if let Some(feed) = self.closed_loop.clone()
            && let Some(grid) = feed.grids_by_condition.get(&t.condition)
        {
            self.follow_focus(t, &feed, grid, visible_ns, blank_at)?;
        }
        let blank_ns = self.phase(t.trial, "blank", Screen::Blank, blank_at)?;
        if real_change {
            self.set_lens(Some(t.trial), t.fixation_lens_power_d, "blank")?;
        }
        let end_ns = blank_ns + s_to_ns(self.timing.blank_s);
        self.wait_until(end_ns)?;
        self.end_trial(t.trial, visible_ns, None)
    }

    fn take_break(&mut self, after_trial: usize) -> Result<(), Stop> {
        let at = self.now();
        self.show(after_trial, "break", Screen::Break, at)?;
        let trial = after_trial;
        self.log(Event::at(self.now(), J::BreakStart { trial }))?;
        self.sync_journal()?;
        let pressed_ns = self.answer(Awaiting::Continue)?.t_ns;
        self.log(Event::at(self.now(), J::BreakEnd { trial, pressed_ns }))?;
        Ok(())
    }

    /// Runs `schedule` from the first trial not in `completed`; trials in `cut_off` were
    /// started before and are run again (and journaled as attempts > 1).
    pub fn run(
        &mut self,
        schedule: &[Trial],
        completed: &BTreeSet<usize>,
        attempts_before: &std::collections::BTreeMap<usize, usize>,
    ) -> Result<Outcome, SessionError> {
        let mut trials_run = 0;
        let mut current: Option<usize> = None;
        self.status.trials_total = schedule.len();
        let result = (|| -> Result<(), Stop> {
            // Before the first trial: the lens at the fixation distance, a grey screen,
            // and a second for both to settle.
            if let Some(first) = schedule.iter().find(|t| !completed.contains(&t.trial)) {
                self.set_lens(None, first.fixation_lens_power_d, "setup")?;
                let now = self.now();
                let flipped = self.devices.presenter.show(Screen::Blank, now)?;
                let onset = PhaseOnset {
                    trial: None,
                    phase: "setup".into(),
                    screen: "blank".into(),
                    retinal_scale: None,
                    requested_ns: None,
                    flip: self.flip_timing("setup", &flipped),
                };
                self.log(Event::at(flipped.visible_ns, J::PhaseOnset(onset)))?;
                self.wait_until(flipped.visible_ns + SETUP_NS)?;
            }
            for t in schedule.iter().filter(|t| !completed.contains(&t.trial)) {
                current = Some(t.trial);
                let attempt = attempts_before.get(&t.trial).copied().unwrap_or(0) + 1;
                if attempt > 1 {
                    let rerun = J::TrialRerun {
                        trial: t.trial,
                        attempt,
                        message: "this trial was cut off before it ended; it runs again".into(),
                    };
                    self.log(Event::at(self.now(), rerun))?;
                }
                self.run_trial(t, attempt)?;
                current = None;
                trials_run += 1;
                if let Some(callback) = self.on_trial_end.as_mut() {
                    callback(trials_run);
                }
                if t.break_after {
                    self.take_break(t.trial)?;
                }
            }
            Ok(())
        })();
        let (status, reason, interrupted) = match result {
            Ok(()) => ("complete", None, false),
            Err(Stop::Interrupted) => (
                "incomplete",
                Some("interrupted (Ctrl-C or a termination signal)".to_string()),
                true,
            ),
            Err(Stop::Aborted) => (
                "incomplete",
                Some("aborted with the Escape key".to_string()),
                true,
            ),
            Err(Stop::Device(e)) => ("incomplete", Some(format!("device error: {e}")), false),
            Err(Stop::Journal(e)) => {
                // The journal itself failed: still make the lens safe, then report.
                let _ = self.devices.lens.go_safe();
                return Err(e);
            }
        };
        if let (Some(trial), Some(reason)) = (current, &reason) {
            let reason = reason.clone();
            self.log(Event::at(self.now(), J::TrialAborted { trial, reason }))?;
        }
        if let Some(reason) = &reason
            && !interrupted
        {
            let message = reason.clone();
            self.log(Event::at(self.now(), J::Error { message }))?;
        }
        // Safe state, retried: a lens that missed one reply may answer the next.
        let mut safe = Err(String::new());
        for attempt in 1..=3 {
            match self.devices.lens.go_safe() {
                Ok(()) => {
                    safe = Ok(attempt);
                    break;
                }
                Err(e) => safe = Err(e.to_string()),
            }
        }
        let outcome = match &safe {
            Ok(attempts) => J::LensSafe {
                attempts: *attempts,
            },
            Err(e) => J::Error {
                message: format!("the lens could not be made safe: {e}"),
            },
        };
        self.log(Event::at(self.now(), outcome))?;
        let _ = self.devices.capture.sync();
        if let Some(before_end) = self.before_end.as_mut() {
            let now = self.clock.now_ns();
            for event in before_end(now) {
                self.log(event)?;
            }
        }
        let end = J::SessionEnd {
            status: status.to_string(),
            trials_run,
            lens_safe: safe.is_ok(),
            reason: reason.clone(),
        };
        self.log(Event::at(self.now(), end))?;
        self.sync_journal()?;
        Ok(match reason {
            None => Outcome::Complete { trials_run },
            Some(reason) => Outcome::Incomplete {
                trials_run,
                reason,
                interrupted,
                lens_safe: safe.is_ok(),
            },
        })
    }
}
