//! One condition of an accommodation protocol (`[[condition]]`): its kind (what moves —
//! the lens or the image — and which image the eye sees in each phase), the changes it
//! steps through and its repeats, parsed from the raw TOML and checked on its own.

use super::RecordError;
use super::protocol_raw::RawCondition;
use crate::base::fields::Fields;
use crate::optics::method::Method;
use crate::stimuli::{closed_loop_image_id, depth_image_id, image_id};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConditionKind {
    /// The lens moves the screen; the plane is shown in focus, at simulated pixels of
    /// `pixel_block` native pixels (1 = native).
    RealChange {
        pixel_block: usize,
    },
    Rendered {
        method: Method,
        pixel_block: usize,
    },
    /// Rendered, and while the stimulus is up the image shown follows the eye's measured
    /// focus (`Condition::eye_focus_d`: the states it has images for).
    ClosedLoop {
        method: Method,
        pixel_block: usize,
        /// How far past the shown state's band (half a grid step each side) the measured
        /// focus must go before the image turns (`session::closed_loop`), D.
        hysteresis_d: f64,
    },
    /// The paper's §8.2 display for a fixation that moves: a scene with depth whose
    /// fixation ball is at `fixation_d` in the fixation phase and at `fixation_d + delta_d`
    /// in the stimulus phase; the lens puts the screen at the ball's distance in each
    /// phase and the image is the scene rendered by `method` for the eye focused on the
    /// ball (the stimulus set's depth images with the ball at their focus).
    FollowFixation {
        method: Method,
    },
}

/// A closed loop's hysteresis unless a condition gives one: the excursion of
/// microfluctuations (RMS 0.1–0.2 D, shared/reference/autorefractor.md), so that their
/// ripple does not turn the image at every measured frame (docs/closed-loop.md).
pub const DEFAULT_HYSTERESIS_D: f64 = 0.15;
/// The hysteresis a condition may ask for, D.
const HYSTERESIS_RANGE_D: (f64, f64) = (0.0, 1.0);

#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    pub name: String,
    pub kind: ConditionKind,
    pub deltas_d: Vec<f64>,
    pub repeats: usize,
    /// A closed-loop condition's focus states relative to the screen, ascending (D;
    /// 0, the open-loop image, among them); empty otherwise.
    pub eye_focus_d: Vec<f64>,
    /// Line of `deltas_d`, for errors found against the rig or the stimuli.
    pub(super) deltas_line: usize,
}

impl Condition {
    /// How many trials it contributes: every change, `repeats` times.
    pub fn trials(&self) -> usize {
        self.deltas_d.len() * self.repeats
    }

    /// Stimulus image shown in the stimulus phase at `delta_d` from `fixation_d`.
    pub fn stimulus_id(&self, fixation_d: f64, delta_d: f64) -> String {
        match self.kind {
            ConditionKind::FollowFixation { method } => {
                depth_image_id(method, fixation_d + delta_d, 1.0)
            }
            ConditionKind::RealChange { pixel_block } => {
                image_id(Method::RealChange, 0.0, pixel_block)
            }
            ConditionKind::Rendered {
                method,
                pixel_block,
            }
            | ConditionKind::ClosedLoop {
                method,
                pixel_block,
                ..
            } => image_id(method, delta_d, pixel_block),
        }
    }

    /// A condition that follows the fixation: the scene rendered for the ball at
    /// `fixation_d`, shown in the fixation phase; None for the others.
    pub fn fixation_scene(&self, fixation_d: f64) -> Option<String> {
        match self.kind {
            ConditionKind::FollowFixation { method } => {
                Some(depth_image_id(method, fixation_d, 1.0))
            }
            _ => None,
        }
    }

    /// Image shown in the fixation phase: the fixation plane or the fixation scene.
    pub fn fixation_id(&self, fixation_d: f64) -> String {
        self.fixation_scene(fixation_d)
            .unwrap_or_else(|| FIXATION_IMAGE.to_string())
    }

    /// A closed-loop condition's images at `delta_d`: (eye focus relative to the screen,
    /// image id), ascending; empty for other conditions.
    pub(super) fn focus_images(&self, fixation_d: f64, delta_d: f64) -> Vec<(f64, String)> {
        let open_loop = self.stimulus_id(fixation_d, delta_d);
        self.eye_focus_d
            .iter()
            .map(|&e| (e, closed_loop_image_id(&open_loop, e)))
            .collect()
    }

    pub fn method(&self) -> Option<Method> {
        match self.kind {
            ConditionKind::RealChange { .. } => None,
            ConditionKind::Rendered { method, .. }
            | ConditionKind::ClosedLoop { method, .. }
            | ConditionKind::FollowFixation { method } => Some(method),
        }
    }

    /// Stimulus distance (what the lens puts the screen at) in the stimulus phase.
    pub fn stimulus_demand_d(&self, fixation_d: f64, delta_d: f64) -> f64 {
        match self.kind {
            ConditionKind::RealChange { .. } | ConditionKind::FollowFixation { .. } => {
                fixation_d + delta_d
            }
            ConditionKind::Rendered { .. } | ConditionKind::ClosedLoop { .. } => fixation_d,
        }
    }
}

/// The image of the fixation plane (also the Real Change stimulus).
pub const FIXATION_IMAGE: &str = "fixation";

impl Condition {
    /// One `[[condition]]` of an accommodation protocol, typed and checked on its own
    /// (its name's uniqueness and its images are the protocol's to check).
    pub(super) fn parse(
        f: &Fields<'_, RecordError>,
        c: &RawCondition,
        name: String,
    ) -> Result<Condition, RecordError> {
        let pixel_block = match &c.pixel_block {
            None => 1,
            Some(b) => f.count(b, "condition.pixel_block", (1, 64))?,
        };
        let kind = match (c.kind.get_ref().as_str(), &c.method) {
            ("real-change", None) => ConditionKind::RealChange { pixel_block },
            ("real-change", Some(m)) => {
                return Err(f.invalid(
                    m.span(),
                    "condition.method",
                    "a real-change condition moves the lens and shows the unblurred plane; \
                 it takes no method"
                        .into(),
                ));
            }
            (kind @ ("rendered" | "closed-loop" | "follow-fixation"), Some(m)) => {
                let method = match m.get_ref().as_str() {
                    "conventional" => Method::Conventional,
                    "chromablur" => Method::Chromablur,
                    "reverse" => Method::Reverse,
                    other => {
                        return Err(f.invalid(
                        m.span(),
                        "condition.method",
                        format!("must be \"conventional\", \"chromablur\" or \"reverse\", got {other:?}"),
                    ));
                    }
                };
                if kind == "follow-fixation" {
                    if let Some(b) = &c.pixel_block {
                        return Err(f.invalid(
                            b.span(),
                            "condition.pixel_block",
                            "a follow-fixation condition shows the scene's depth images, which \
                             have native pixels only"
                                .into(),
                        ));
                    }
                    ConditionKind::FollowFixation { method }
                } else if kind == "closed-loop" {
                    let hysteresis_d = match &c.hysteresis_d {
                        Some(h) => {
                            f.within(h, "condition.hysteresis_d", "D", HYSTERESIS_RANGE_D)?
                        }
                        None => DEFAULT_HYSTERESIS_D,
                    };
                    ConditionKind::ClosedLoop {
                        method,
                        pixel_block,
                        hysteresis_d,
                    }
                } else {
                    ConditionKind::Rendered {
                        method,
                        pixel_block,
                    }
                }
            }
            ("rendered" | "closed-loop" | "follow-fixation", None) => {
                return Err(f.invalid(
                c.kind.span(),
                "condition.method",
                format!("a {} condition needs method = \"conventional\", \"chromablur\" or \"reverse\"", c.kind.get_ref()),
            ));
            }
            (other, _) => {
                return Err(f.invalid(
                    c.kind.span(),
                    "condition.kind",
                    format!(
                        "must be \"real-change\", \"rendered\", \"closed-loop\" or \"follow-fixation\", got {other:?}"
                    ),
                ));
            }
        };
        let deltas = c.deltas_d.get_ref();
        if deltas.is_empty() {
            return Err(f.invalid(
                c.deltas_d.span(),
                "condition.deltas_d",
                "needs at least one change of distance".into(),
            ));
        }
        for (i, d) in deltas.iter().enumerate() {
            if !(d.is_finite() && d.abs() <= 10.0) {
                return Err(f.invalid(
                    c.deltas_d.span(),
                    "condition.deltas_d",
                    format!("must be changes of −10 to 10 D, got {d}"),
                ));
            }
            if deltas[..i].iter().any(|o| (o - d).abs() < 1e-9) {
                return Err(f.invalid(
                    c.deltas_d.span(),
                    "condition.deltas_d",
                    format!("lists {d} D twice; use repeats for more trials"),
                ));
            }
        }
        let eye_focus_d = match (&kind, &c.eye_focus) {
            (ConditionKind::ClosedLoop { .. }, Some(grid)) => grid
                .get_ref()
                .states()
                .map_err(|problem| f.invalid(grid.span(), "condition.eye_focus", problem))?,
            (ConditionKind::ClosedLoop { .. }, None) => {
                return Err(f.invalid(
                    c.kind.span(),
                    "condition.eye_focus",
                    "a closed-loop condition needs eye_focus = { from_d, to_d, step_d }, the \
                 eye's focus states (relative to the screen) its stimulus set has images for"
                        .into(),
                ));
            }
            (_, Some(grid)) => {
                return Err(f.invalid(
                    grid.span(),
                    "condition.eye_focus",
                    "only a closed-loop condition (kind = \"closed-loop\") follows the eye's focus"
                        .into(),
                ));
            }
            (_, None) => Vec::new(),
        };
        if let (Some(h), false) = (
            &c.hysteresis_d,
            matches!(kind, ConditionKind::ClosedLoop { .. }),
        ) {
            return Err(f.invalid(
                h.span(),
                "condition.hysteresis_d",
                "only a closed-loop condition (kind = \"closed-loop\") turns its image".into(),
            ));
        }
        Ok(Condition {
            name,
            kind,
            deltas_d: deltas.clone(),
            eye_focus_d,
            repeats: f.count(&c.repeats, "condition.repeats", (1, 10_000))?,
            deltas_line: f.line(c.deltas_d.span()),
        })
    }
}
