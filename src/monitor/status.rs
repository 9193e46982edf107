//! What the experimenter is told while a session runs: the one-line status (trial,
//! condition, phase, frames, drops, missed refreshes, lens) the terminal shows and the
//! monitor page repeats.

/// The session's state for the status line.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RunStatus {
    pub trial: Option<usize>,
    pub trials_total: usize,
    pub condition: String,
    pub phase: String,
    /// Frames captured in this run, and frames lost (camera or recorder).
    pub frames: u64,
    pub dropped: u64,
    /// Refreshes flips missed in this run (`None` unless the display is frame-locked).
    pub missed_refreshes: Option<u64>,
    pub lens_power_d: Option<f64>,
    pub camera_stalled: bool,
}

impl RunStatus {
    /// The status as one terminal line.
    pub fn line(&self) -> String {
        let trial = self.trial.map_or("setup".to_string(), |t| {
            format!("trial {t}/{}", self.trials_total)
        });
        let lens = self
            .lens_power_d
            .map_or(String::new(), |p| format!(" · lens {p:+.2} D"));
        let stalled = if self.camera_stalled {
            " · CAMERA STALLED"
        } else {
            ""
        };
        let missed = self
            .missed_refreshes
            .map_or(String::new(), |m| format!(" · {m} refreshes missed"));
        format!(
            "{trial} · {} · {} · {} frames, {} dropped{missed}{lens}{stalled}",
            if self.condition.is_empty() {
                "-"
            } else {
                &self.condition
            },
            if self.phase.is_empty() {
                "-"
            } else {
                &self.phase
            },
            self.frames,
            self.dropped,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_line_names_trial_phase_and_counts() {
        let status = RunStatus {
            trial: Some(3),
            trials_total: 12,
            condition: "real-change".into(),
            phase: "stimulus".into(),
            frames: 900,
            dropped: 2,
            missed_refreshes: Some(1),
            lens_power_d: Some(1.5),
            camera_stalled: false,
        };
        assert_eq!(
            status.line(),
            "trial 3/12 · real-change · stimulus · 900 frames, 2 dropped · 1 refreshes missed · lens +1.50 D"
        );
        assert_eq!(
            RunStatus::default().line(),
            "setup · - · - · 0 frames, 0 dropped",
            "no refresh counter, no lens yet"
        );
    }
}
