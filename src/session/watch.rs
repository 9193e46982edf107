//! What the experimenter is told while a session runs: the one-line status (trial,
//! condition, phase, frames, drops, missed refreshes, lens) handed to the terminal, and
//! the camera watch — a camera that has delivered no frame for a second is stalled, said
//! once when it stalls and once when frames come again.

/// The session's state for the status line.
#[derive(Debug, Clone, Default, PartialEq)]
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

/// A camera with no new frame for this long is stalled (30 frames at 30 Hz).
pub const STALL_NS: u64 = 1_000_000_000;

/// What changed in the camera's health.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraChange {
    /// No frame since `last_frame_ns`.
    Stalled { last_frame_ns: u64 },
    /// Frames again after a stall of `stalled_ns`.
    Resumed { stalled_ns: u64 },
}

/// Watches the count of captured frames over session time.
#[derive(Debug, Clone, Default)]
pub struct CameraWatch {
    frames: u64,
    since_ns: Option<u64>,
    stalled: bool,
}

impl CameraWatch {
    /// Takes the frames captured so far at `now_ns`; says when the camera stalls or
    /// comes back.
    pub fn observe(&mut self, now_ns: u64, frames: u64) -> Option<CameraChange> {
        let since = *self.since_ns.get_or_insert(now_ns);
        if frames != self.frames {
            self.frames = frames;
            self.since_ns = Some(now_ns);
            if std::mem::take(&mut self.stalled) {
                return Some(CameraChange::Resumed {
                    stalled_ns: now_ns - since,
                });
            }
            return None;
        }
        if !self.stalled && now_ns.saturating_sub(since) > STALL_NS {
            self.stalled = true;
            return Some(CameraChange::Stalled {
                last_frame_ns: since,
            });
        }
        None
    }

    pub fn stalled(&self) -> bool {
        self.stalled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_that_stops_is_reported_once_and_again_when_it_resumes() {
        let mut w = CameraWatch::default();
        let ms = 1_000_000;
        assert_eq!(w.observe(0, 0), None);
        for k in 1..=30 {
            assert_eq!(w.observe(k * 33 * ms, k), None, "frames arriving");
        }
        // The last frame came at 990 ms; nothing after it.
        assert_eq!(w.observe(1500 * ms, 30), None, "0.5 s is not a stall");
        assert_eq!(
            w.observe(2000 * ms, 30),
            Some(CameraChange::Stalled {
                last_frame_ns: 990 * ms
            })
        );
        assert!(w.stalled());
        assert_eq!(w.observe(2500 * ms, 30), None, "said once");
        assert_eq!(
            w.observe(3000 * ms, 31),
            Some(CameraChange::Resumed {
                stalled_ns: 2010 * ms
            })
        );
        assert!(!w.stalled());
    }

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
