//! Where the display's pixel angle was measured, and the angle the eye sees.
//!
//! Every blur kernel, LCA offset and simulated pixel is computed at the angle one display
//! pixel subtends at the eye. Through a lens chain that is the screen's own angle times
//! the chain's angular magnification, which depends on the tunable lens's power, so a
//! pitch measured at the screen needs the demand the stimuli are shown at.

use toml::Spanned;

use super::error::{Checker, RigError};
use super::raw::RawDisplay;
use crate::optics::chain::OpticalChain;

/// The pixel angles a rig file may give, arcmin.
pub const PITCH_RANGE_ARCMIN: (f64, f64) = (0.05, 60.0);

/// How the rig's `pitch_arcmin` was measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "measured")]
pub enum PitchGeometry {
    /// Through the lenses, as the eye sees it (the default: what the paper's 1.1 arcmin
    /// and 35.7° are taken to be).
    ThroughLenses,
    /// At the screen without the lenses (pixel size over the screen's distance from the
    /// eye), seen through the chain with the tunable lens set for `viewed_at_d`.
    AtScreen {
        screen_pitch_arcmin: f64,
        viewed_at_d: f64,
        magnification: f64,
    },
}

/// The angle one pixel subtends at the eye, and how it follows from the rig file.
pub(super) fn validate_pitch(
    check: &Checker<'_>,
    raw: &RawDisplay,
    chain: &OpticalChain,
) -> Result<(f64, PitchGeometry), RigError> {
    let pitch = check.within(
        &raw.pitch_arcmin,
        "display.pitch_arcmin",
        "arcmin",
        PITCH_RANGE_ARCMIN,
    )?;
    let measured = raw
        .pitch_measured
        .as_ref()
        .map(|m| (m.get_ref().as_str(), m.span()));
    match (measured, &raw.viewed_at_d) {
        (None | Some(("through-lenses", _)), None) => Ok((pitch, PitchGeometry::ThroughLenses)),
        (None | Some(("through-lenses", _)), Some(viewed)) => Err(check.invalid(
            viewed.span(),
            "display.viewed_at_d",
            "applies only to a pitch measured at the screen (pitch_measured = \"at-screen\"); \
             remove it, or say where the pitch was measured"
                .into(),
        )),
        (Some(("at-screen", span)), None) => Err(check.invalid(
            span,
            "display.viewed_at_d",
            "a pitch measured at the screen needs viewed_at_d: the demand (D) the stimuli are \
             shown at, usually the protocol's fixation_d, for the lenses' magnification there"
                .into(),
        )),
        (Some(("at-screen", _)), Some(viewed)) => at_screen(check, pitch, viewed, chain),
        (Some((other, span)), _) => Err(check.invalid(
            span,
            "display.pitch_measured",
            format!("must be \"through-lenses\" or \"at-screen\", got {other:?}"),
        )),
    }
}

fn at_screen(
    check: &Checker<'_>,
    screen_pitch_arcmin: f64,
    viewed: &Spanned<f64>,
    chain: &OpticalChain,
) -> Result<(f64, PitchGeometry), RigError> {
    let viewed_at_d = *viewed.get_ref();
    let power_d = chain
        .tunable_power_for("display.viewed_at_d", viewed_at_d)
        .map_err(|e| check.invalid(viewed.span(), "display.viewed_at_d", e.to_string()))?;
    let magnification = chain.magnification(power_d);
    let at_eye = screen_pitch_arcmin * magnification;
    let (lo, hi) = PITCH_RANGE_ARCMIN;
    if !(magnification.is_finite() && (lo..=hi).contains(&at_eye)) {
        return Err(check.invalid(
            viewed.span(),
            "display.viewed_at_d",
            format!(
                "through the lenses at {viewed_at_d} D a pixel subtends {at_eye} arcmin \
                 (magnification {magnification}); it must be {lo} to {hi}: check the chain"
            ),
        ));
    }
    Ok((
        at_eye,
        PitchGeometry::AtScreen {
            screen_pitch_arcmin,
            viewed_at_d,
            magnification,
        },
    ))
}
