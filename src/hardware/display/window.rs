//! The full-screen stimulus window on X11 (minifb for the window and the keys, libX11
//! loaded at run time).
//!
//! A display thread owns the window. Flips are frame-locked through the X Present
//! extension (`present.rs`): a frame due at `at_ns` is queued for the first refresh at or
//! after it, and its time is the refresh's time as the X server reports it, with the
//! refresh counter it was queued for and the one it reached, so a missed refresh is seen
//! and journaled. On a server without Present the thread falls back to putting the frame
//! up when due (`XPutImage`, no vertical sync, the time when the call returned) and says
//! so in the flip statistics. Between shows it ticks at the rig's refresh rate to poll the
//! keyboard; every tick's interval is measured (a tick later than 1.5 periods is a late
//! frame, reported as it happens: the thread was held up).
//!
//! Frames are composed before the session (every stimulus at every magnification the
//! schedule needs), so showing one is a copy and a blit.
//!
//! One file past 600 lines (with its tests): the display thread and the window it owns;
//! composing the frames is `frame.rs`, the Present protocol and when to flip `present.rs`,
//! the monitors and which one a rig asks for `monitors.rs`.

use std::collections::HashMap;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use super::frame::{FrameComposer, LinearImage};
use super::monitor_choice::MonitorChoice;
use super::monitors::{DEVICE, Monitor, OPEN_ATTEMPTS, choose_monitor, monitors, no_display};
use super::present::FrameLock;
use super::{
    Awaiting, Flipped, KeyPress, Keys, Presenter, RefreshCount, Screen, StimulusImage, SubjectKey,
};
use crate::hardware::DeviceError;
use crate::hardware::clock::Clock;

/// Frame-interval statistics of a window's run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlipStats {
    /// Ticks measured (intervals).
    pub intervals: u64,
    /// Frames put up (shows).
    pub flips: u64,
    /// Ticks more than 1.5 periods after the one before.
    pub late: u64,
    pub period_ms: f64,
    pub mean_ms: f64,
    pub sd_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    /// Time from a due frame being taken up until its flip returned: unsynced, handing it
    /// to the X server (copy, `XPutImage`, `XFlush`); frame-locked, also the wait for its
    /// refresh.
    pub blit_mean_ms: f64,
    pub blit_max_ms: f64,
    /// How flips are timed: `present` (frame-locked, the X server's refresh times) or
    /// `none: <why>` (put up when due, timed when the call returned).
    pub sync: String,
    /// The refresh period the X server's counter showed when the window opened (0 when
    /// unsynced).
    pub measured_period_ms: f64,
    /// Flips that reached a later refresh than the one they were queued for, and the
    /// refreshes they missed in all.
    pub missed_flips: u64,
    pub missed_refreshes: u64,
    sum_sq_ms: f64,
}

/// `FlipStats::sync` when flips are frame-locked.
const SYNC_PRESENT: &str = "present";

impl FlipStats {
    /// Whether flips are frame-locked (queued for a refresh and timed by the X server).
    pub fn frame_locked(&self) -> bool {
        self.sync == SYNC_PRESENT
    }

    fn new(period_ms: f64) -> Self {
        FlipStats {
            period_ms,
            min_ms: f64::INFINITY,
            ..FlipStats::default()
        }
    }

    fn record_flip(&mut self, blit_ms: f64, refresh: Option<RefreshCount>) {
        if let Some(missed) = refresh.map(|r| r.missed()).filter(|m| *m > 0) {
            self.missed_flips += 1;
            self.missed_refreshes += missed;
        }
        let n = self.flips as f64;
        self.blit_mean_ms = (self.blit_mean_ms * n + blit_ms) / (n + 1.0);
        self.blit_max_ms = self.blit_max_ms.max(blit_ms);
        self.flips += 1;
    }

    fn record(&mut self, interval_ms: f64) {
        let n = self.intervals as f64;
        self.mean_ms = (self.mean_ms * n + interval_ms) / (n + 1.0);
        self.sum_sq_ms += interval_ms * interval_ms;
        self.intervals += 1;
        let n = self.intervals as f64;
        self.sd_ms = if self.intervals > 1 {
            ((self.sum_sq_ms - n * self.mean_ms * self.mean_ms) / (n - 1.0))
                .max(0.0)
                .sqrt()
        } else {
            0.0
        };
        self.min_ms = self.min_ms.min(interval_ms);
        self.max_ms = self.max_ms.max(interval_ms);
        if interval_ms > 1.5 * self.period_ms {
            self.late += 1;
        }
    }
}

/// A tick that came late: when, and how long after the one before.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LateFrame {
    pub t_ns: u64,
    pub interval_ns: u64,
}

/// Called on the display thread for every late frame (the session journals it).
pub type LateHook = Box<dyn FnMut(LateFrame) + Send>;

/// Where and how the window opens.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowSettings {
    pub monitor: MonitorChoice,
    pub width_px: usize,
    pub height_px: usize,
    pub refresh_hz: f64,
    pub title: String,
}

/// The X window id of minifb's window, for presenting to it.
fn xlib_window(window: &minifb::Window) -> Result<u64, String> {
    use raw_window_handle::{HasWindowHandle, RawWindowHandle};
    let handle = window.window_handle().map_err(|e| e.to_string())?;
    match handle.as_raw() {
        RawWindowHandle::Xlib(xlib) => Ok(xlib.window),
        _ => Err("not an Xlib window".into()),
    }
}

struct Flip {
    frame: Arc<Vec<u32>>,
    at_ns: u64,
    /// Held back this long after its refresh was chosen (the photodiode check's
    /// deliberately slow frame).
    hold_ns: u64,
    reply: SyncSender<Result<Flipped, DeviceError>>,
}

/// An open full-screen window and its display thread.
pub struct StimulusWindow {
    commands: Option<Sender<Flip>>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<Mutex<FlipStats>>,
    pub monitor: Monitor,
    period_ns: u64,
}

/// Keys pressed in the window, in order, with the session-clock time they were seen.
pub struct WindowKeys {
    presses: Receiver<KeyPress>,
}

impl Keys for WindowKeys {
    fn poll(&mut self, _now_ns: u64, _awaiting: Awaiting) -> Option<KeyPress> {
        self.presses.try_recv().ok()
    }
}

/// Sends each key as it goes down (minifb's polled "pressed" set misses a press and
/// release that fall between two ticks, as a quick tap or `xdotool key` does).
struct KeySender {
    clock: Arc<dyn Clock>,
    presses: Sender<KeyPress>,
    down: std::collections::HashSet<SubjectKey>,
}

impl minifb::InputCallback for KeySender {
    fn add_char(&mut self, _uni_char: u32) {}

    fn set_key_state(&mut self, key: minifb::Key, down: bool) {
        let Some(key) = subject_key(key) else {
            return;
        };
        // Auto-repeat sends more presses without releases: one press per key-down.
        if !down {
            self.down.remove(&key);
        } else if self.down.insert(key) {
            let _ = self.presses.send(KeyPress {
                t_ns: self.clock.now_ns(),
                key,
            });
        }
    }
}

fn subject_key(key: minifb::Key) -> Option<SubjectKey> {
    use minifb::Key;
    match key {
        Key::Space | Key::Enter | Key::NumPadEnter => Some(SubjectKey::Continue),
        Key::Escape => Some(SubjectKey::Abort),
        Key::Left | Key::Key1 | Key::NumPad1 => Some(SubjectKey::First),
        Key::Right | Key::Key2 | Key::NumPad2 => Some(SubjectKey::Second),
        _ => None,
    }
}

impl StimulusWindow {
    /// Opens a borderless window covering the chosen monitor and starts its display
    /// thread, showing `first` until the first flip.
    pub fn open(
        settings: &WindowSettings,
        clock: Arc<dyn Clock>,
        first: Arc<Vec<u32>>,
        mut late_hook: Option<LateHook>,
    ) -> Result<(StimulusWindow, WindowKeys), DeviceError> {
        let monitor = choose_monitor(
            &monitors()?,
            &settings.monitor,
            settings.width_px,
            settings.height_px,
        )?;
        let (w, h) = (settings.width_px, settings.height_px);
        if first.len() != w * h {
            return Err(no_display(
                "opening the window",
                format!("the first frame has {} pixels, not {w}×{h}", first.len()),
            ));
        }
        let period_ns = (1e9 / settings.refresh_hz).round().max(1.0) as u64;
        let stats = Arc::new(Mutex::new(FlipStats::new(period_ns as f64 * 1e-6)));
        let (commands, flips) = mpsc::channel::<Flip>();
        let (key_tx, presses) = mpsc::channel();
        let (opened_tx, opened) = mpsc::sync_channel(1);
        let (title, position) = (settings.title.clone(), (monitor.x, monitor.y));
        let thread_stats = stats.clone();
        let thread = std::thread::Builder::new()
            .name("display".into())
            .spawn(move || {
                let options = minifb::WindowOptions {
                    borderless: true,
                    title: false,
                    resize: false,
                    topmost: true,
                    ..minifb::WindowOptions::default()
                };
                // A busy X server can refuse a connection for a moment (seen under Xvfb on
                // a loaded machine): try a few times before giving up.
                let mut attempt = 0;
                let mut window = loop {
                    attempt += 1;
                    match minifb::Window::new(&title, w, h, options) {
                        Ok(window) => break window,
                        Err(e) if attempt >= OPEN_ATTEMPTS => {
                            let _ = opened_tx.send(Err(format!("{e} ({attempt} attempts)")));
                            return;
                        }
                        Err(_) => std::thread::sleep(Duration::from_millis(250)),
                    }
                };
                window.set_position(position.0 as isize, position.1 as isize);
                window.set_cursor_visibility(false);
                window.set_input_callback(Box::new(KeySender {
                    clock: clock.clone(),
                    presses: key_tx,
                    down: Default::default(),
                }));
                // We pace the ticks ourselves, on the session clock.
                window.set_target_fps(0);
                let mut screen = first.to_vec();
                if let Err(e) = window.update_with_buffer(&screen, w, h) {
                    let _ = opened_tx.send(Err(e.to_string()));
                    return;
                }
                let mut locked = match xlib_window(&window)
                    .and_then(|id| FrameLock::open(id, (w, h), &screen, period_ns))
                {
                    Ok(locked) => {
                        let mut s = thread_stats.lock().unwrap_or_else(|p| p.into_inner());
                        s.sync = SYNC_PRESENT.into();
                        s.measured_period_ms = locked.period_ns() as f64 * 1e-6;
                        Some(locked)
                    }
                    Err(why) => {
                        thread_stats.lock().unwrap_or_else(|p| p.into_inner()).sync =
                            format!("none: {why}");
                        None
                    }
                };
                let _ = opened_tx.send(Ok(()));
                let mut pending: Option<Flip> = None;
                let mut last_tick = clock.now_ns();
                let mut next_tick = last_tick + period_ns;
                loop {
                    // Sleep until the next tick or the pending show, whichever is first;
                    // a show that arrives meanwhile wakes the thread at once.
                    // Frame-locked, a frame is queued a refresh ahead of its due time
                    // (Present holds it for its refresh); unsynced, it goes up when due.
                    let lead_ns = locked.as_ref().map_or(0, FrameLock::period_ns);
                    let now = clock.now_ns();
                    let wake = pending.as_ref().map_or(next_tick, |f| {
                        f.at_ns.saturating_sub(lead_ns).min(next_tick)
                    });
                    if wake > now {
                        match flips.recv_timeout(Duration::from_nanos(wake - now)) {
                            Ok(flip) => {
                                if let Some(old) = pending.replace(flip) {
                                    // Only after a timed-out show: nobody waits for it.
                                    let _ = old.reply.send(Err(no_display(
                                        "putting up a frame",
                                        "superseded before it was due".into(),
                                    )));
                                }
                                continue;
                            }
                            Err(RecvTimeoutError::Timeout) => {}
                            Err(RecvTimeoutError::Disconnected) => return,
                        }
                    }
                    let now = clock.now_ns();
                    if let Some(flip) = pending.take_if(|f| f.at_ns <= now + lead_ns) {
                        let result = match locked.as_mut() {
                            // Queued for its refresh; the keyboard is read while it waits.
                            Some(locked) => locked
                                .flip(
                                    clock.as_ref(),
                                    &flip.frame,
                                    (flip.at_ns, flip.hold_ns),
                                    &mut || window.update(),
                                )
                                .map(|(visible_ns, refresh)| Flipped {
                                    visible_ns,
                                    refresh: Some(refresh),
                                })
                                .map_err(|e| no_display("presenting a frame", e)),
                            // No vertical sync to wait for: a due frame goes up now.
                            None => {
                                screen.copy_from_slice(&flip.frame);
                                window
                                    .update_with_buffer(&screen, w, h)
                                    .map(|()| Flipped::at(clock.now_ns()))
                                    .map_err(|e| no_display("putting up a frame", e.to_string()))
                            }
                        };
                        if let Ok(flipped) = result {
                            thread_stats
                                .lock()
                                .unwrap_or_else(|p| p.into_inner())
                                .record_flip(
                                    clock.now_ns().saturating_sub(now) as f64 * 1e-6,
                                    flipped.refresh,
                                );
                        }
                        let _ = flip.reply.send(result);
                        if locked.is_some() {
                            // Waiting for the refresh read the keyboard all along: the
                            // tick grid starts again from here, not as a late tick.
                            last_tick = clock.now_ns();
                            next_tick = last_tick + period_ns;
                            continue;
                        }
                    }
                    if now < next_tick {
                        continue;
                    }
                    window.update();
                    let tick = clock.now_ns();
                    let interval_ns = tick.saturating_sub(last_tick);
                    thread_stats
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .record(interval_ns as f64 * 1e-6);
                    if interval_ns * 2 > period_ns * 3
                        && let Some(hook) = late_hook.as_mut()
                    {
                        hook(LateFrame {
                            t_ns: tick,
                            interval_ns,
                        });
                    }
                    last_tick = tick;
                    if !window.is_open() {
                        if let Some(flip) = pending.take() {
                            let _ = flip.reply.send(Err(closed()));
                        }
                        return;
                    }
                    // Keep to the grid; after a stall, start again from now.
                    next_tick += period_ns;
                    if next_tick + period_ns < tick {
                        next_tick = tick + period_ns;
                    }
                }
            })
            .map_err(|e| no_display("starting the display thread", e.to_string()))?;
        match opened.recv() {
            Ok(Ok(())) => {}
            Ok(Err(reason)) => {
                let _ = thread.join();
                return Err(no_display("opening the window", reason));
            }
            Err(_) => {
                let _ = thread.join();
                return Err(no_display(
                    "opening the window",
                    "the display thread ended".into(),
                ));
            }
        }
        Ok((
            StimulusWindow {
                commands: Some(commands),
                thread: Some(thread),
                stats,
                monitor,
                period_ns,
            },
            WindowKeys { presses },
        ))
    }

    /// Puts `frame` up at the first refresh at or after `at_ns` (the next one if that has
    /// passed); returns when it reached the screen and, frame-locked, the refresh counter.
    pub fn present(&mut self, frame: Arc<Vec<u32>>, at_ns: u64) -> Result<Flipped, DeviceError> {
        self.present_held(frame, at_ns, 0)
    }

    /// As `present`, but holds the frame back `hold_ns` after its refresh was chosen:
    /// a deliberately slow frame, to check that a missed refresh is seen.
    pub fn present_held(
        &mut self,
        frame: Arc<Vec<u32>>,
        at_ns: u64,
        hold_ns: u64,
    ) -> Result<Flipped, DeviceError> {
        let (reply, answer) = mpsc::sync_channel(1);
        self.commands
            .as_ref()
            .ok_or_else(closed)?
            .send(Flip {
                frame,
                at_ns,
                hold_ns,
                reply,
            })
            .map_err(|_| closed())?;
        // A flip is due within a tick of `at_ns`; far longer means the thread is stuck.
        match answer.recv_timeout(Duration::from_secs(2)) {
            Ok(result) => result,
            Err(RecvTimeoutError::Timeout) => Err(no_display(
                "putting up a frame",
                "the display thread did not flip within 2 s".into(),
            )),
            Err(RecvTimeoutError::Disconnected) => Err(closed()),
        }
    }

    /// The statistics, updated by the display thread as it runs.
    pub fn shared_stats(&self) -> Arc<Mutex<FlipStats>> {
        self.stats.clone()
    }

    /// The statistics so far.
    pub fn stats(&self) -> FlipStats {
        self.stats.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Frame-locked, a show asked for a refresh ahead of its due time is queued for the
    /// refresh it is due at (asked when due, it can only make the next one).
    pub fn lead_ns(&self) -> u64 {
        let s = self.stats.lock().unwrap_or_else(|p| p.into_inner());
        if s.frame_locked() {
            (s.measured_period_ms * 1e6) as u64
        } else {
            0
        }
    }

    /// Closes the window and returns the run's statistics.
    pub fn close(mut self) -> FlipStats {
        self.shut();
        self.stats()
    }

    fn shut(&mut self) {
        self.commands = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for StimulusWindow {
    fn drop(&mut self) {
        self.shut();
    }
}

fn closed() -> DeviceError {
    no_display(
        "putting up a frame",
        "the stimulus window was closed".into(),
    )
}

/// A session's presenter: every screen composed before trial 1, put up by the window.
pub struct WindowPresenter {
    window: StimulusWindow,
    composer: FrameComposer,
    images: HashMap<String, LinearImage>,
    frames: HashMap<(String, u64), Arc<Vec<u32>>>,
    blank: Arc<Vec<u32>>,
    break_screen: Arc<Vec<u32>>,
    choice_screen: Arc<Vec<u32>>,
    patch_on: bool,
}

/// Magnifications are keyed to a millionth (the schedule rounds lens powers).
fn scale_key(scale: f64) -> u64 {
    (scale * 1e6).round() as u64
}

impl WindowPresenter {
    /// Decodes and verifies every image, composes each at every scale in `scales`
    /// (`(image id, magnification)` pairs the schedule will ask for), and opens the window
    /// on a blank screen at the images' mean level. `question` is the forced-choice screen's.
    pub fn open(
        settings: &WindowSettings,
        question: &str,
        composer_for: impl FnOnce(f64) -> FrameComposer,
        images: &[StimulusImage],
        scales: &[(String, f64)],
        clock: Arc<dyn Clock>,
        late_hook: Option<LateHook>,
    ) -> Result<(WindowPresenter, WindowKeys), DeviceError> {
        let mut decoded = HashMap::new();
        for image in images {
            let linear = LinearImage::from_dynamic(&image.load_verified(DEVICE)?);
            decoded.insert(image.id.clone(), linear);
        }
        let background = if decoded.is_empty() {
            0.5
        } else {
            decoded.values().map(LinearImage::mean_level).sum::<f64>() / decoded.len() as f64
        };
        let composer = composer_for(background);
        let mut frames = HashMap::new();
        for (id, image) in &decoded {
            frames.insert(
                (id.clone(), scale_key(1.0)),
                Arc::new(composer.compose(image, 1.0, false)),
            );
        }
        for (id, scale) in scales {
            if let Some(image) = decoded.get(id) {
                frames
                    .entry((id.clone(), scale_key(*scale)))
                    .or_insert_with(|| Arc::new(composer.compose(image, *scale, false)));
            }
        }
        let blank = Arc::new(composer.uniform(background, false));
        let break_screen = Arc::new(message_frame(
            &composer,
            background,
            &["Break", "Press the space bar when you are ready to go on"],
        ));
        let choice_screen = Arc::new(message_frame(&composer, background, &[question]));
        let (window, keys) = StimulusWindow::open(settings, clock, blank.clone(), late_hook)?;
        Ok((
            WindowPresenter {
                window,
                composer,
                images: decoded,
                frames,
                blank,
                break_screen,
                choice_screen,
                patch_on: false,
            },
            keys,
        ))
    }

    pub fn window(&self) -> &StimulusWindow {
        &self.window
    }

    /// Closes the window and returns the run's frame statistics.
    pub fn close(self) -> FlipStats {
        self.window.close()
    }
}

/// A uniform screen at `background` with lines of text at 90 % white, antialiased in
/// linear light.
fn message_frame(composer: &FrameComposer, background: f64, lines: &[&str]) -> Vec<u32> {
    let (w, h) = (composer.width, composer.height);
    let coverage = crate::plot::text_coverage(w, h, lines, (h as f64 / 20.0).clamp(12.0, 64.0));
    let mut frame = composer.uniform(background, false);
    for (pixel, &c) in frame.iter_mut().zip(&coverage) {
        if c > 0 {
            let a = f64::from(c) / 255.0;
            let level = (background * (1.0 - a) + 0.9 * a) * 65535.0;
            *pixel = composer.encode([level; 3]);
        }
    }
    frame
}

impl Presenter for WindowPresenter {
    fn show(&mut self, screen: Screen<'_>, at_ns: u64) -> Result<Flipped, DeviceError> {
        let frame = match screen {
            Screen::Image { id, scale } => {
                let key = (id.to_string(), scale_key(scale));
                match self.frames.get(&key) {
                    Some(frame) => frame.clone(),
                    None => {
                        // A scale the schedule did not announce: compose it now (slow, but
                        // the image is already decoded).
                        let image = self.images.get(id).ok_or_else(|| DeviceError::Protocol {
                            device: DEVICE.into(),
                            attempted: format!("showing image {id:?}"),
                            problem: "it was not preloaded (not in the protocol's image list)"
                                .into(),
                        })?;
                        let frame = Arc::new(self.composer.compose(image, scale, false));
                        self.frames.insert(key, frame.clone());
                        frame
                    }
                }
            }
            Screen::Blank => self.blank.clone(),
            Screen::Break => self.break_screen.clone(),
            Screen::Choice => self.choice_screen.clone(),
        };
        // The photodiode patch toggles at every onset.
        self.patch_on = !self.patch_on;
        let frame = if self.composer.has_patch() {
            let mut with_patch = frame.as_ref().clone();
            self.composer.draw_patch(&mut with_patch, self.patch_on);
            Arc::new(with_patch)
        } else {
            frame
        };
        self.window.present(frame, at_ns)
    }

    fn lead_ns(&self) -> u64 {
        self.window.lead_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flip_statistics_count_late_ticks() {
        let mut s = FlipStats::new(16.7);
        for ms in [16.0, 17.0, 16.5, 40.0] {
            s.record(ms);
        }
        assert_eq!((s.intervals, s.late), (4, 1));
        assert!((s.mean_ms - 22.375).abs() < 1e-9);
        let sd = ((16.0f64 - 22.375).powi(2)
            + (17.0f64 - 22.375).powi(2)
            + (16.5f64 - 22.375).powi(2)
            + (40.0f64 - 22.375).powi(2))
            / 3.0;
        assert!((s.sd_ms - sd.sqrt()).abs() < 1e-9);
        assert_eq!((s.min_ms, s.max_ms), (16.0, 40.0));
    }
}
