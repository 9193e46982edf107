//! Alerts from the live measurements: the eye closed or its pupil lost for longer than a
//! blink, and a refraction outside the range the camera was calibrated over for longer
//! than a moment. Each is raised once when it starts and cleared once when it ends, so
//! the journal and the terminal get two lines per episode, not one per frame. (The camera
//! stall and a late lens come from session events, see `live`.)

/// What the experimenter is warned about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AlertKind {
    EyeLost,
    OutOfRange,
    CameraStalled,
    LateLens,
}

impl AlertKind {
    pub fn as_str(self) -> &'static str {
        match self {
            AlertKind::EyeLost => "eye_lost",
            AlertKind::OutOfRange => "out_of_range",
            AlertKind::CameraStalled => "camera_stalled",
            AlertKind::LateLens => "late_lens",
        }
    }
}

/// One alert as the page and the journal show it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Alert {
    pub kind: AlertKind,
    /// When the condition began, session seconds.
    pub since_s: f64,
    pub message: String,
}

/// An alert starting or ending.
#[derive(Debug, Clone, PartialEq)]
pub enum AlertChange {
    Raised(Alert),
    Cleared { kind: AlertKind, at_s: f64 },
}

/// How long a condition lasts before it is an alert.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AlertRules {
    /// No pupil for longer than this (a blink closes the eye for 0.1–0.4 s).
    pub eye_lost_s: f64,
    /// Refraction outside the calibrated range for longer than this.
    pub out_of_range_s: f64,
}

impl AlertRules {
    /// The range of `eye_lost_s` and `out_of_range_s`, s.
    pub const RANGE_S: (f64, f64) = (0.1, 600.0);
}

impl Default for AlertRules {
    fn default() -> Self {
        AlertRules {
            eye_lost_s: 1.0,
            out_of_range_s: 0.5,
        }
    }
}

/// One condition's episode: since when it holds, and whether it was raised.
#[derive(Debug, Clone, Copy, Default)]
struct Episode {
    since_s: Option<f64>,
    raised: bool,
}

impl Episode {
    /// Updates with whether the condition holds at `t_s`; says when it starts or ends.
    fn observe(&mut self, holds: bool, t_s: f64, after_s: f64) -> Option<Result<f64, f64>> {
        if !holds {
            self.since_s = None;
            return std::mem::take(&mut self.raised).then_some(Err(t_s));
        }
        let since = *self.since_s.get_or_insert(t_s);
        if !self.raised && t_s - since >= after_s {
            self.raised = true;
            return Some(Ok(since));
        }
        None
    }
}

/// Watches measured frames for the frame-based alerts.
#[derive(Debug, Clone)]
pub struct AlertWatch {
    rules: AlertRules,
    calibrated_range_d: Option<(f64, f64)>,
    eye_lost: Episode,
    out_of_range: Episode,
}

impl AlertWatch {
    pub fn new(rules: AlertRules, calibrated_range_d: Option<(f64, f64)>) -> Self {
        AlertWatch {
            rules,
            calibrated_range_d,
            eye_lost: Episode::default(),
            out_of_range: Episode::default(),
        }
    }

    /// One measured frame at `t_s`: whether a pupil was found, and its refraction when
    /// the frame was valid.
    pub fn frame(
        &mut self,
        t_s: f64,
        pupil_found: bool,
        refraction_d: Option<f64>,
    ) -> Vec<AlertChange> {
        let mut changes = Vec::new();
        let after = self.rules.eye_lost_s;
        match self.eye_lost.observe(!pupil_found, t_s, after) {
            Some(Ok(since_s)) => changes.push(AlertChange::Raised(Alert {
                kind: AlertKind::EyeLost,
                since_s,
                message: format!("eye closed or pupil lost for more than {after:.1} s"),
            })),
            Some(Err(at_s)) => changes.push(AlertChange::Cleared {
                kind: AlertKind::EyeLost,
                at_s,
            }),
            None => {}
        }
        // Only frames with a refraction decide the range (a blink neither starts nor ends it).
        if let (Some((lo, hi)), Some(m)) = (self.calibrated_range_d, refraction_d) {
            let after = self.rules.out_of_range_s;
            match self
                .out_of_range
                .observe(!(lo..=hi).contains(&m), t_s, after)
            {
                Some(Ok(since_s)) => changes.push(AlertChange::Raised(Alert {
                    kind: AlertKind::OutOfRange,
                    since_s,
                    message: format!(
                        "refraction {m:+.2} D is outside the calibrated {lo:+.2}..{hi:+.2} D \
                         (for more than {after:.1} s): the values are extrapolated"
                    ),
                })),
                Some(Err(at_s)) => changes.push(AlertChange::Cleared {
                    kind: AlertKind::OutOfRange,
                    at_s,
                }),
                None => {}
            }
        }
        changes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(changes: &[AlertChange]) -> Vec<String> {
        changes
            .iter()
            .map(|c| match c {
                AlertChange::Raised(a) => format!("+{}@{:.2}", a.kind.as_str(), a.since_s),
                AlertChange::Cleared { kind, at_s } => format!("-{}@{at_s:.2}", kind.as_str()),
            })
            .collect()
    }

    #[test]
    fn a_blink_is_no_alert_a_closed_eye_is_one_raised_and_one_cleared() {
        let mut w = AlertWatch::new(AlertRules::default(), Some((-4.0, 2.0)));
        let mut log = Vec::new();
        // 30 frames/s: open, a 0.3 s blink, open, closed for 2 s, open.
        for k in 0..180 {
            let t = k as f64 / 30.0;
            let closed = (30..39).contains(&k) || (60..120).contains(&k);
            log.extend(kinds(&w.frame(t, !closed, (!closed).then_some(-1.0))));
        }
        assert_eq!(log, vec!["+eye_lost@2.00", "-eye_lost@4.00"]);
    }

    #[test]
    fn refraction_outside_the_calibrated_range_for_a_while_is_an_alert() {
        let mut w = AlertWatch::new(AlertRules::default(), Some((-4.0, 2.0)));
        let mut log = Vec::new();
        for k in 0..120 {
            let t = k as f64 / 30.0;
            // Past −4 D from 1 s to 2 s; one stray frame at 3 s; blinks do not end it.
            let m = match k {
                45 => None,
                30..60 => Some(-4.6),
                90 => Some(-4.5),
                _ => Some(-1.0),
            };
            log.extend(kinds(&w.frame(t, m.is_some(), m)));
        }
        assert_eq!(log, vec!["+out_of_range@1.00", "-out_of_range@2.00"]);
        // Without a calibrated range there is nothing to be outside of.
        let mut w = AlertWatch::new(AlertRules::default(), None);
        assert!((0..60).all(|k| w.frame(k as f64 / 30.0, true, Some(-9.0)).is_empty()));
    }
}
