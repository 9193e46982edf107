//! A closed-loop stimulus phase on the runner's timeline: at each refresh, the image of
//! the focus state nearest the eye's as last measured (the choice of image and its journal
//! are `session::closed_loop`).

use super::{Runner, Stop};
use crate::hardware::display::Screen;
use crate::record::event::JournalEvent as J;
use crate::record::journal::Event;
use crate::record::schedule::Trial;
use crate::session::closed_loop::{ClosedLoopFeed, FocusGrid, FocusTracker};

impl Runner<'_> {
    /// A closed-loop stimulus from its onset flip (`visible_ns`, the open-loop image)
    /// until `blank_at`: each refresh shows the image of the focus state the eye's, as last
    /// measured, calls for (`session::closed_loop`: nearest, with hysteresis).
    pub(super) fn follow_focus(
        &mut self,
        t: &Trial,
        feed: &ClosedLoopFeed,
        grid: &FocusGrid,
        visible_ns: u64,
        blank_at: u64,
    ) -> Result<(), Stop> {
        let mut tracker = FocusTracker::new(t, grid, visible_ns);
        let lead_ns = self.devices.presenter.lead_ns();
        let mut refresh_ns = visible_ns + feed.refresh_ns;
        // The last refresh before the blank's.
        while refresh_ns + feed.refresh_ns <= blank_at {
            self.wait_until(refresh_ns.saturating_sub(lead_ns))?;
            let readings = feed.monitor.readings_after(tracker.cursor());
            let turn_to = tracker.decide(readings, self.now());
            let flipped = match &turn_to {
                Some(id) => Some(self.devices.presenter.show(Screen::image(id), refresh_ns)?),
                None => None,
            };
            let on_screen_ns = flipped.as_ref().map_or(refresh_ns, |f| f.visible_ns);
            let mut events = tracker.on_screen(self.now(), on_screen_ns, flipped.is_some());
            if let Some(flip) = &flipped
                && let Some(Event {
                    event: J::ClosedLoopFrame(last),
                    ..
                }) = events.last_mut()
            {
                last.flip = Some(self.flip_timing("closed-loop", flip));
            }
            for event in events {
                self.log(event)?;
            }
            refresh_ns += feed.refresh_ns;
        }
        self.log(tracker.summary(self.now()))?;
        Ok(())
    }
}
