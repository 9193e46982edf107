//! Presenters: what puts stimuli on the screen. The full-screen window (`window`, cargo
//! feature `window`) shows them through the display's transfer function; the headless
//! presenter here serves the simulated rig and the tests. A presenter loads every image
//! before the session starts, so showing one costs nothing but the flip.

pub mod encoding;
pub mod frame;
pub mod monitor_choice;
#[cfg(feature = "window")]
pub mod monitors;
pub mod patterns;
#[cfg(feature = "window")]
pub mod present;
#[cfg(feature = "window")]
pub mod window;

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::hardware::DeviceError;

/// What the screen shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Screen<'a> {
    /// A preloaded stimulus image, by its id in the stimulus manifest, magnified by
    /// `scale` about the screen centre (retinal-size compensation; 1 = as rendered).
    Image { id: &'a str, scale: f64 },
    /// A uniform grey at the stimuli's mean level.
    Blank,
    /// The break screen (grey with a message, waiting for the subject's key).
    Break,
    /// The question of a two-alternative forced choice (grey with the question).
    Choice,
}

impl<'a> Screen<'a> {
    /// An image as rendered (no magnification).
    pub fn image(id: &'a str) -> Self {
        Screen::Image { id, scale: 1.0 }
    }

    pub fn describe(&self) -> String {
        match self {
            Screen::Image { id, scale } if (*scale - 1.0).abs() > 1e-12 => {
                format!("{id} ×{scale:.5}")
            }
            Screen::Image { id, .. } => (*id).to_string(),
            Screen::Blank => "blank".into(),
            Screen::Break => "break".into(),
            Screen::Choice => "choice".into(),
        }
    }
}

/// The display's refresh counter for one flip: the refresh the frame was queued for and
/// the one it reached (they differ when the frame missed its refresh).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RefreshCount {
    pub target_msc: u64,
    pub msc: u64,
}

impl RefreshCount {
    /// Refreshes the frame was late by (0: on time).
    pub fn missed(&self) -> u64 {
        self.msc.saturating_sub(self.target_msc)
    }
}

/// When a flip reached the screen, and the refresh counter if the display system gives
/// one (the window with X Present does; a presenter on a clock grid does not).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Flipped {
    pub visible_ns: u64,
    pub refresh: Option<RefreshCount>,
}

impl Flipped {
    /// A flip timed by a clock, with no refresh counter.
    pub fn at(visible_ns: u64) -> Self {
        Flipped {
            visible_ns,
            refresh: None,
        }
    }
}

/// A display that shows a screen at its next refresh.
pub trait Presenter {
    /// Shows `screen` at the first refresh at or after `at_ns` on the session clock and
    /// returns when it became visible.
    fn show(&mut self, screen: Screen<'_>, at_ns: u64) -> Result<Flipped, DeviceError>;

    /// How long before its due time a show should be asked for, so the frame can be
    /// queued for the refresh it is due at (0: ask when due).
    fn lead_ns(&self) -> u64 {
        0
    }
}

/// An image to preload: its id, file and the SHA-256 the manifest recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct StimulusImage {
    pub id: String,
    pub path: PathBuf,
    pub png_sha256: String,
}

impl StimulusImage {
    /// Reads the file, checks it is the one the manifest recorded, and decodes it; any
    /// failure is a `File` error of `device` naming the image.
    pub fn load_verified(&self, device: &str) -> Result<image::DynamicImage, DeviceError> {
        let failed = |problem: String| DeviceError::File {
            device: device.into(),
            attempted: format!("preloading {}", self.id),
            path: self.path.clone(),
            reason: problem,
        };
        let bytes =
            crate::base::input_file::read(&self.path, crate::base::input_file::IMAGE_CAP_BYTES)
                .map_err(|e| failed(e.to_string()))?;
        if crate::base::hash::sha256_hex(&bytes) != self.png_sha256 {
            return Err(failed(
                "the file is not the one the manifest recorded; rebuild the stimulus set".into(),
            ));
        }
        image::load_from_memory(&bytes).map_err(|e| failed(e.to_string()))
    }
}

/// A key the subject (or the experimenter) pressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SubjectKey {
    /// Space or Enter: go on after a break.
    Continue,
    /// Escape: end the session now (the lens goes safe, the session can be resumed).
    Abort,
    /// Left arrow or 1: the first of two alternatives.
    First,
    /// Right arrow or 2: the second.
    Second,
}

impl SubjectKey {
    pub fn name(self) -> &'static str {
        match self {
            SubjectKey::Continue => "continue",
            SubjectKey::Abort => "abort",
            SubjectKey::First => "first",
            SubjectKey::Second => "second",
        }
    }
}

/// A key press and when it was seen on the session clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyPress {
    pub t_ns: u64,
    pub key: SubjectKey,
}

/// What the session is waiting for (a simulated subject answers only when asked).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Awaiting {
    /// Nothing: only an abort matters.
    Nothing,
    /// The key that ends a break.
    Continue,
    /// An answer to a two-alternative forced choice.
    Choice,
}

/// What a two-alternative question compares: the two images, in the order shown (ids of
/// the stimulus set), at the screen's distance through the lenses.
#[derive(Debug, Clone, PartialEq)]
pub struct ChoiceAsked {
    pub first_image: String,
    pub second_image: String,
    pub focus_d: f64,
}

/// The subject's and experimenter's keys.
pub trait Keys {
    /// The next key pressed since the last call, if any.
    fn poll(&mut self, now_ns: u64, awaiting: Awaiting) -> Option<KeyPress>;

    /// Told what the next choice compares (a simulated subject answers from it; a person
    /// looks at the screen).
    fn ask(&mut self, _choice: &ChoiceAsked) {}
}

/// Called with each screen and the time it became visible (the simulated subject watches).
pub type ShowObserver = Box<dyn FnMut(u64, &Screen<'_>) + Send>;

/// A presenter whose every flip is also reported to an observer.
pub struct ObservedPresenter<P> {
    pub inner: P,
    observer: ShowObserver,
}

impl<P: Presenter> ObservedPresenter<P> {
    pub fn new(inner: P, observer: ShowObserver) -> Self {
        ObservedPresenter { inner, observer }
    }
}

impl<P: Presenter> Presenter for ObservedPresenter<P> {
    fn show(&mut self, screen: Screen<'_>, at_ns: u64) -> Result<Flipped, DeviceError> {
        let flipped = self.inner.show(screen, at_ns)?;
        (self.observer)(flipped.visible_ns, &screen);
        Ok(flipped)
    }

    fn lead_ns(&self) -> u64 {
        self.inner.lead_ns()
    }
}

/// A presenter without a window: checks and decodes every image up front and flips on a
/// refresh grid of the session clock.
pub struct HeadlessPresenter {
    period_ns: u64,
    images: BTreeMap<String, (usize, usize)>,
}

impl HeadlessPresenter {
    /// Loads and verifies every image; a missing, changed or unreadable file is an error
    /// before anything is shown.
    pub fn new(images: &[StimulusImage], refresh_hz: f64) -> Result<Self, DeviceError> {
        let mut loaded = BTreeMap::new();
        for image in images {
            let decoded = image.load_verified("headless presenter")?;
            loaded.insert(
                image.id.clone(),
                (decoded.width() as usize, decoded.height() as usize),
            );
        }
        Ok(HeadlessPresenter {
            period_ns: (1e9 / refresh_hz).round() as u64,
            images: loaded,
        })
    }
}

impl Presenter for HeadlessPresenter {
    fn show(&mut self, screen: Screen<'_>, at_ns: u64) -> Result<Flipped, DeviceError> {
        if let Screen::Image { id, .. } = screen
            && !self.images.contains_key(id)
        {
            return Err(DeviceError::Protocol {
                device: "headless presenter".into(),
                attempted: format!("showing image {id:?}"),
                problem: "it was not preloaded (not in the protocol's image list)".into(),
            });
        }
        Ok(Flipped::at(at_ns.div_ceil(self.period_ns) * self.period_ns))
    }
}
