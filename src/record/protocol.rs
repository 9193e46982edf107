//! Protocols (`protocols/*.toml`): conditions, distances, repeats, phase durations, the
//! stimulus set, randomization, breaks and seed. Parsed into raw serde structs with
//! `deny_unknown_fields` (`protocol_raw`), then validated on their own
//! ([`Protocol::parse`]; a comparison protocol in `protocol_comparison`) and against a
//! rig and a stimulus manifest ([`Protocol::check_against`]); every error names the file,
//! the line and the field. One condition's own parsing is in `protocol_condition`.

use std::path::{Path, PathBuf};

use toml::Spanned;

use super::RecordError;
pub use super::protocol_condition::{
    Condition, ConditionKind, DEFAULT_HYSTERESIS_D, FIXATION_IMAGE,
};
use super::protocol_header::{ProtocolHeader, check_name};
use super::protocol_raw::{RawBreaks, RawProtocolFile, RawSteadyFixation};
use crate::base::fields::FieldError;
use crate::hardware::rig::{PitchGeometry, Rig};
use crate::optics::chain::Unreachable;
use crate::optics::method::Method;
use crate::stimuli::{Manifest, depth_image_id};

/// Durations of the phases of a trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    pub fixation_s: f64,
    pub stimulus_s: f64,
    pub blank_s: f64,
    /// A comparison protocol's phases (then the three above sum them up).
    pub pair: Option<PairTiming>,
    /// Start each stimulus once the live accommodation is steady (then `fixation_s` is
    /// the shortest fixation).
    pub steady: Option<SteadyFixation>,
}

/// The steady-fixation start: the stimulus begins when the live refraction has stayed
/// within `tolerance_d` (highest minus lowest valid value) for `steady_s`, or after
/// `timeout_s` of fixation, journaled as started unsteady.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyFixation {
    pub steady_s: f64,
    pub tolerance_d: f64,
    pub timeout_s: f64,
}

impl SteadyFixation {
    const STEADY_S: (f64, f64) = (0.1, 10.0);
    const TOLERANCE_D: (f64, f64) = (0.01, 2.0);
    const TIMEOUT_S: (f64, f64) = (0.5, 120.0);
}

impl Timing {
    pub fn trial_s(&self) -> f64 {
        self.fixation_s + self.stimulus_s + self.blank_s
    }
}

/// Phases of a comparison trial: the fixation ball with the low-contrast scene, the first
/// stimulus, low contrast, the second stimulus, low contrast; then the question.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairTiming {
    pub ball_s: f64,
    pub first_s: f64,
    pub gap_s: f64,
    pub second_s: f64,
    pub after_s: f64,
}

/// A two-alternative forced-choice protocol (the perceived-depth experiment): at each
/// focus distance (the lens puts the screen, and the fixation ball, there) each pairing of
/// methods, in both orders, `repeats` times.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub focus_d: Vec<f64>,
    pub pairs: Vec<(Method, Method)>,
    pub both_orders: bool,
    pub repeats: usize,
    /// Contrast of the scene between stimuli (an image version of the stimulus set).
    pub low_contrast: f64,
    /// Shown on the answer screen.
    pub question: String,
    pub(super) focus_line: usize,
}

impl Comparison {
    /// The pairing's name: `chromablur-vs-conventional` (members in the protocol's order).
    pub fn pairing_name(pair: (Method, Method)) -> String {
        format!("{}-vs-{}", pair.0.name(), pair.1.name())
    }

    /// The image of `method` at `focus_d`, at full or the low contrast.
    pub fn image(&self, method: Method, focus_d: f64, low: bool) -> String {
        depth_image_id(method, focus_d, if low { self.low_contrast } else { 1.0 })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Every trial shuffled together.
    Full,
    /// One block per condition, in protocol order, shuffled within.
    Blocked,
    /// One block per condition, blocks in a row of a balanced Latin square chosen by the
    /// seed (give each subject a different seed), shuffled within.
    Counterbalanced,
}

impl Order {
    pub fn name(self) -> &'static str {
        match self {
            Order::Full => "full",
            Order::Blocked => "blocked",
            Order::Counterbalanced => "counterbalanced",
        }
    }
}

/// A validated protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    pub header: ProtocolHeader,
    pub fixation_d: f64,
    pub timing: Timing,
    pub order: Order,
    pub break_every: Option<usize>,
    pub break_between_blocks: bool,
    pub conditions: Vec<Condition>,
    /// A two-alternative forced-choice protocol instead of conditions.
    pub comparison: Option<Comparison>,
    pub trials: usize,
    pub(super) fixation_line: usize,
}

pub(super) type Fields<'a> = crate::base::fields::Fields<'a, RecordError>;

/// The protocol's own kinds of field (on top of the shared range checks).
pub(super) trait ProtocolFields {
    fn duration(&self, v: &Spanned<f64>, field: &str) -> Result<f64, RecordError>;
    fn breaks(&self, raw: &Option<RawBreaks>) -> Result<(Option<usize>, bool), RecordError>;
    fn steady(
        &self,
        raw: &RawSteadyFixation,
        fixation_s: f64,
    ) -> Result<SteadyFixation, RecordError>;
}

impl ProtocolFields for Fields<'_> {
    fn steady(
        &self,
        raw: &RawSteadyFixation,
        fixation_s: f64,
    ) -> Result<SteadyFixation, RecordError> {
        let field = "timing.steady_fixation";
        let steady_s = self.within(
            &raw.steady_s,
            &format!("{field}.steady_s"),
            "s",
            SteadyFixation::STEADY_S,
        )?;
        let tolerance_d = self.within(
            &raw.tolerance_d,
            &format!("{field}.tolerance_d"),
            "D",
            SteadyFixation::TOLERANCE_D,
        )?;
        let timeout_s = self.within(
            &raw.timeout_s,
            &format!("{field}.timeout_s"),
            "s",
            SteadyFixation::TIMEOUT_S,
        )?;
        if timeout_s <= fixation_s {
            return Err(self.invalid(
                raw.timeout_s.span(),
                &format!("{field}.timeout_s"),
                format!(
                    "must be longer than timing.fixation_s ({fixation_s} s), the shortest \
                     fixation, got {timeout_s}"
                ),
            ));
        }
        Ok(SteadyFixation {
            steady_s,
            tolerance_d,
            timeout_s,
        })
    }

    fn duration(&self, v: &Spanned<f64>, field: &str) -> Result<f64, RecordError> {
        let s = *v.get_ref();
        if !(s.is_finite() && s > 0.0 && s <= 600.0) {
            return Err(self.invalid(
                v.span(),
                field,
                format!("must be a duration of more than 0 and at most 600 s, got {s}"),
            ));
        }
        Ok(s)
    }

    fn breaks(&self, raw: &Option<RawBreaks>) -> Result<(Option<usize>, bool), RecordError> {
        Ok(match raw {
            None => (None, false),
            Some(b) => (
                b.every_trials
                    .as_ref()
                    .map(|n| self.count(n, "breaks.every_trials", (1, 100_000)))
                    .transpose()?,
                b.between_blocks,
            ),
        })
    }
}

impl Protocol {
    pub fn load(path: &Path) -> Result<Protocol, RecordError> {
        let text =
            crate::base::input_file::read_text(path, crate::base::input_file::CONFIG_CAP_BYTES)
                .map_err(|source| RecordError::Io {
                    path: path.to_path_buf(),
                    source,
                })?;
        Protocol::parse(path, &text)
    }

    /// Parses and validates a protocol's text; `path` names it in errors and anchors the
    /// stimulus-set path.
    pub fn parse(path: &Path, text: &str) -> Result<Protocol, RecordError> {
        let raw = match RawProtocolFile::parse(path, text)? {
            RawProtocolFile::Comparison(raw) => return Protocol::comparison(path, text, *raw),
            RawProtocolFile::Accommodation(raw) => *raw,
        };
        let f = Fields::new(path, text);
        let header =
            ProtocolHeader::parse(&f, &raw.name, raw.description, &raw.stimuli, &raw.seed)?;
        let fixation_d = *raw.fixation_d.get_ref();
        if !(fixation_d.is_finite() && (-10.0..=20.0).contains(&fixation_d)) {
            return Err(f.invalid(
                raw.fixation_d.span(),
                "fixation_d",
                format!("must be a distance of −10 to 20 D, got {fixation_d}"),
            ));
        }
        let timing = Timing {
            fixation_s: f.duration(&raw.timing.fixation_s, "timing.fixation_s")?,
            stimulus_s: f.duration(&raw.timing.stimulus_s, "timing.stimulus_s")?,
            blank_s: f.duration(&raw.timing.blank_s, "timing.blank_s")?,
            pair: None,
            steady: raw
                .timing
                .steady_fixation
                .as_ref()
                .map(|s| f.steady(s, *raw.timing.fixation_s.get_ref()))
                .transpose()?,
        };
        let order = match raw
            .randomization
            .as_ref()
            .map(|r| (r.order.get_ref().as_str(), r.order.span()))
        {
            None | Some(("full", _)) => Order::Full,
            Some(("blocked", _)) => Order::Blocked,
            Some(("counterbalanced", _)) => Order::Counterbalanced,
            Some((other, span)) => {
                return Err(f.invalid(
                    span,
                    "randomization.order",
                    format!("must be \"full\", \"blocked\" or \"counterbalanced\", got {other:?}"),
                ));
            }
        };
        let mut conditions: Vec<Condition> = Vec::new();
        if raw.condition.get_ref().is_empty() {
            return Err(f.invalid(
                raw.condition.span(),
                "condition",
                "needs at least one [[condition]]".into(),
            ));
        }
        for c in raw.condition.get_ref() {
            let cname = c.name.get_ref().trim().to_string();
            check_name(&cname)
                .map_err(|problem| f.invalid(c.name.span(), "condition.name", problem))?;
            if conditions.iter().any(|o| o.name == cname) {
                return Err(f.invalid(
                    c.name.span(),
                    "condition.name",
                    format!("must be unique; {cname:?} is used twice"),
                ));
            }
            conditions.push(Condition::parse(&f, c, cname)?);
        }
        let trials: usize = conditions.iter().map(Condition::trials).sum();
        if let Some(expected) = &raw.trials
            && *expected.get_ref() != trials as i64
        {
            let parts: Vec<String> = conditions
                .iter()
                .map(|c| format!("{} {}×{}", c.name, c.deltas_d.len(), c.repeats))
                .collect();
            return Err(f.invalid(
                expected.span(),
                "trials",
                format!(
                    "says {} trials, but the conditions add up to {trials} ({})",
                    expected.get_ref(),
                    parts.join(" + ")
                ),
            ));
        }
        if order == Order::Counterbalanced && conditions.len() < 2 {
            return Err(f.invalid(
                raw.condition.span(),
                "randomization.order",
                "counterbalancing orders the blocks of two or more conditions".into(),
            ));
        }
        let (break_every, break_between_blocks) = f.breaks(&raw.breaks)?;
        if break_between_blocks && order == Order::Full {
            return Err(f.invalid(
                raw.randomization.as_ref().map_or(0..0, |r| r.order.span()),
                "breaks.between_blocks",
                "a fully shuffled order has no blocks; use order = \"blocked\" or \"counterbalanced\""
                    .into(),
            ));
        }
        Ok(Protocol {
            header,
            fixation_d,
            timing,
            order,
            break_every,
            break_between_blocks,
            conditions,
            comparison: None,
            trials,
            fixation_line: f.line(raw.fixation_d.span()),
        })
    }

    /// Where `accom stimuli build` puts this protocol's stimulus set.
    pub fn manifest_path(&self) -> Result<PathBuf, RecordError> {
        let spec = crate::stimuli::StimulusSpec::load(&self.header.stimuli_spec).map_err(|e| {
            RecordError::Invalid(FieldError::at(
                &self.header.path,
                self.header.stimuli_line,
                "stimuli",
                e.to_string(),
            ))
        })?;
        let dir = self.header.stimuli_spec.parent().unwrap_or(Path::new("."));
        Ok(dir.join(&spec.name).join("manifest.json"))
    }

    /// Checks what needs the rig and the stimuli: every lens power reachable, every image
    /// in the manifest.
    pub fn check_against(&self, rig: &Rig, manifest: &Manifest) -> Result<(), RecordError> {
        let invalid = |line: usize, field: &str, problem: String| {
            RecordError::Invalid(FieldError::at(&self.header.path, line, field, problem))
        };
        let unreachable = |line, field: &str, e: Unreachable| {
            invalid(line, field, format!("{e} (rig {})", rig.name))
        };
        // Images are rendered for the angle a pixel subtends at the eye; another rig's angle
        // would put every blur and LCA offset at the wrong scale.
        let same_pitch = || -> Result<(), RecordError> {
            match (
                &rig.display,
                manifest.parameters["display"]["pitch_arcmin"].as_f64(),
            ) {
                (Some(display), Some(rendered))
                    if (display.pitch_arcmin - rendered).abs() > 1e-9 =>
                {
                    Err(invalid(
                        self.header.stimuli_line,
                        "stimuli",
                        format!(
                            "stimulus set {:?} was rendered for pixels of {rendered} arcmin at the \
                             eye, but rig {} shows them at {} arcmin; build the set with this rig \
                             (`rig =` in {}) and run `accom stimuli build` again",
                            manifest.set,
                            rig.name,
                            display.pitch_arcmin,
                            self.header.stimuli_spec.display()
                        ),
                    ))
                }
                _ => Ok(()),
            }
        };
        if let Some(c) = &self.comparison {
            same_pitch()?;
            for &d in &c.focus_d {
                rig.chain
                    .tunable_power_for(&format!("the focus distance {d} D"), d)
                    .map_err(|e| unreachable(c.focus_line, "comparison.focus_d", e))?;
            }
            if let Some(id) = self
                .images()
                .into_iter()
                .find(|id| !manifest.images.contains_key(id))
            {
                return Err(invalid(
                    c.focus_line,
                    "comparison",
                    format!(
                        "needs image {id:?}, which stimulus set {:?} does not have; give its \
                         scene with depth every method at every focus_d, with contrasts = [1.0, \
                         {}], and run `accom stimuli build {}`",
                        manifest.set,
                        c.low_contrast,
                        self.header.stimuli_spec.display()
                    ),
                ));
            }
            return Ok(());
        }
        rig.chain
            .tunable_power_for("the fixation distance", self.fixation_d)
            .map_err(|e| unreachable(self.fixation_line, "fixation_d", e))?;
        // Images rendered for the lenses' magnification at one demand are seen at another
        // pixel angle if the eye fixates elsewhere.
        if let Some(PitchGeometry::AtScreen { viewed_at_d, .. }) =
            rig.display.as_ref().map(|d| &d.pitch_geometry)
            && (viewed_at_d - self.fixation_d).abs() > 1e-9
        {
            return Err(invalid(
                self.fixation_line,
                "fixation_d",
                format!(
                    "fixates at {} D, but rig {} measures its pixel pitch at the screen and \
                     renders for the lenses' magnification at viewed_at_d = {viewed_at_d} D; \
                     set viewed_at_d = {} in the rig and rebuild the stimuli",
                    self.fixation_d, rig.name, self.fixation_d
                ),
            ));
        }
        same_pitch()?;
        let missing = |id: &str, line, field: &str| {
            invalid(
                line,
                field,
                format!(
                    "needs image {id:?}, which stimulus set {:?} does not have; add it to {} and run \
                     `accom stimuli build {}`",
                    manifest.set,
                    self.header.stimuli_spec.display(),
                    self.header.stimuli_spec.display()
                ),
            )
        };
        for c in &self.conditions {
            if let ConditionKind::FollowFixation { method } = c.kind {
                self.check_follows_fixation(c, method, manifest)?;
            } else if !manifest.images.contains_key(FIXATION_IMAGE) {
                return Err(missing(FIXATION_IMAGE, self.header.stimuli_line, "stimuli"));
            }
            for &delta_d in &c.deltas_d {
                let what = format!("condition {} at {delta_d:+} D", c.name);
                rig.chain
                    .tunable_power_for(&what, c.stimulus_demand_d(self.fixation_d, delta_d))
                    .map_err(|e| unreachable(c.deltas_line, "condition.deltas_d", e))?;
                let id = c.stimulus_id(self.fixation_d, delta_d);
                if !manifest.images.contains_key(&id) {
                    return Err(missing(&id, c.deltas_line, "condition.deltas_d"));
                }
                if let Some((e, id)) = c
                    .focus_images(self.fixation_d, delta_d)
                    .into_iter()
                    .find(|(_, id)| !manifest.images.contains_key(id))
                {
                    return Err(invalid(
                        c.deltas_line,
                        "condition.eye_focus",
                        format!(
                            "needs image {id:?} (the eye focused {e:+.2} D from the screen), which \
                             stimulus set {:?} does not have; give its group an eye_focus grid \
                             that holds this condition's and run `accom stimuli build {}`",
                            manifest.set,
                            self.header.stimuli_spec.display()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// A follow-fixation condition needs a scene whose fixation ball is at each image's
    /// focus (so the lens puts the screen at the fixated object) and that scene rendered by
    /// its method for the ball at the fixation distance and at every change.
    fn check_follows_fixation(
        &self,
        c: &Condition,
        method: Method,
        manifest: &Manifest,
    ) -> Result<(), RecordError> {
        let invalid = |problem: String| {
            RecordError::Invalid(FieldError::at(
                &self.header.path,
                c.deltas_line,
                "condition.kind",
                problem,
            ))
        };
        let ball_at_focus = manifest.parameters["scene"]["Chessboard"]["board"]["ball_at_focus"]
            .as_bool()
            .unwrap_or(false);
        if !ball_at_focus {
            return Err(invalid(format!(
                "condition {} follows the fixation ball, but stimulus set {:?} has no scene \
                 whose ball is at each image's focus; give {} a [scene] kind = \"chessboard\" \
                 with ball_at_focus = true",
                c.name,
                manifest.set,
                self.header.stimuli_spec.display()
            )));
        }
        // Each image with the ball's distance in it: the fixation's, then every change's.
        let shown = std::iter::once((self.fixation_d, c.fixation_id(self.fixation_d))).chain(
            c.deltas_d
                .iter()
                .map(|&d| (self.fixation_d + d, c.stimulus_id(self.fixation_d, d))),
        );
        for (focus_d, id) in shown {
            if !manifest.images.contains_key(&id) {
                return Err(invalid(format!(
                    "condition {} needs image {id:?} (the scene rendered by {} for the ball at \
                     {focus_d:.2} D), which stimulus set {:?} does not have; add {focus_d:.2} to \
                     the focus_d of a group with method {:?} in {} and run `accom stimuli build {}`",
                    c.name,
                    method.name(),
                    manifest.set,
                    method.name(),
                    self.header.stimuli_spec.display(),
                    self.header.stimuli_spec.display()
                )));
            }
        }
        Ok(())
    }

    /// Images the session shows (the fixation images first).
    pub fn images(&self) -> Vec<String> {
        if let Some(c) = &self.comparison {
            let mut ids = Vec::new();
            for &d in &c.focus_d {
                let low = c.image(Method::Conventional, d, true);
                let full = c
                    .pairs
                    .iter()
                    .flat_map(|&(a, b)| [a, b])
                    .map(|m| c.image(m, d, false));
                for id in full.chain([low]) {
                    if !ids.contains(&id) {
                        ids.push(id);
                    }
                }
            }
            return ids;
        }
        let mut ids: Vec<String> = Vec::new();
        for c in &self.conditions {
            let fixation = c.fixation_id(self.fixation_d);
            if !ids.contains(&fixation) {
                ids.push(fixation);
            }
        }
        for c in &self.conditions {
            for &d in &c.deltas_d {
                let closed_loop = c
                    .focus_images(self.fixation_d, d)
                    .into_iter()
                    .map(|(_, id)| id);
                for id in std::iter::once(c.stimulus_id(self.fixation_d, d)).chain(closed_loop) {
                    if !ids.contains(&id) {
                        ids.push(id);
                    }
                }
            }
        }
        ids
    }
}
