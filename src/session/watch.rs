//! The camera watch: a camera that has delivered no frame for a second is stalled, said
//! once when it stalls and once when frames come again. (The status line the terminal
//! shows is `monitor::status`.)

/// A camera with no new frame for this long is stalled (30 frames at 30 Hz).
const STALL_NS: u64 = 1_000_000_000;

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
}
