//! The closed loop (accommodation-contingent stimuli, Cholewiak et al. 2017 §8.2): while a
//! closed-loop trial's stimulus is up, every refresh shows the image of the stimulus set's
//! focus grid nearest the eye's focus as the live extraction last measured it.
//!
//! The eye's focus relative to the screen is the live accommodation (the fixation plane's
//! demand plus the trial's baseline refraction minus the frame's, `monitor::live`) minus
//! the screen's demand, so at onset, when the eye is on the fixation plane, it is about 0
//! and the open-loop image is right. An invalid frame (a blink, a lost pupil) holds the
//! image shown. Every measured frame of the phase is journaled as `closed_loop_frame`
//! with its capture, measurement, decision and on-screen times; `closed_loop_summary`
//! closes the phase. On the virtual clock the runner waits for the live extractor at
//! every step (`Runner::keep_in_step`), and a measurement counts only from its capture
//! time plus the time the extractor took, so the loop's latency there is the extractor's
//! real one.

use std::collections::BTreeMap;
use std::time::Duration;

use crate::base::robust::nearest_rank;
use crate::monitor::live::{LoopReading, Monitor};
use crate::record::event::{ClosedLoopFrame, ClosedLoopSummary, JournalEvent};
use crate::record::journal::Event;
use crate::record::protocol::{ConditionKind, Protocol};
use crate::record::schedule::Trial;
use crate::stimuli::closed_loop_image_id;

/// What a closed loop reads and where it turns.
#[derive(Clone)]
pub struct ClosedLoopFeed {
    pub monitor: Monitor,
    /// The display's refresh period, ns.
    pub refresh_ns: u64,
    /// The focus grid of each closed-loop condition, by name.
    pub grids_by_condition: BTreeMap<String, FocusGrid>,
}

/// A closed-loop condition's focus states and when the loop turns between them.
#[derive(Debug, Clone, PartialEq)]
pub struct FocusGrid {
    /// Relative to the screen, ascending, D.
    pub states_d: Vec<f64>,
    /// How far past the shown state's band the measured focus must go to turn, D.
    pub hysteresis_d: f64,
}

/// Longest a lockstep step waits for the live extractor (a stopped worker must not hang
/// the session).
pub const LOCKSTEP_WAIT: Duration = Duration::from_secs(5);
/// Longest step of the virtual clock in lockstep with live extraction (a closed loop, a
/// steady-fixation start): shorter than a camera frame, so the extractor is handed frames
/// one at a time.
pub const LOCKSTEP_STEP_NS: u64 = 10_000_000;

impl ClosedLoopFeed {
    /// The focus grids of `protocol`'s closed-loop conditions, by name (empty if none).
    pub fn grids_of(protocol: &Protocol) -> BTreeMap<String, FocusGrid> {
        protocol
            .conditions
            .iter()
            .filter_map(|c| match c.kind {
                ConditionKind::ClosedLoop { hysteresis_d, .. } => Some((
                    c.name.clone(),
                    FocusGrid {
                        states_d: c.eye_focus_d.clone(),
                        hysteresis_d,
                    },
                )),
                _ => None,
            })
            .collect()
    }
}

/// The state to show for `eye_focus_d` while `shown` is up: `shown` while the focus is
/// within its band (half a step to each neighbour) widened by `hysteresis_d`, otherwise
/// the first state toward the focus whose widened band holds it (the least move, so the
/// focus ends inside the new band, not at its edge). Microfluctuations and measurement
/// noise ripple the focus by a tenth of a dioptre or more from frame to frame; without
/// the margin the image turned at nearly every frame on a 0.05-D grid (526 flips in
/// 1,760 frames).
fn next_state(states: &[f64], shown: usize, eye_focus_d: f64, hysteresis_d: f64) -> usize {
    let holds = |i: usize| {
        let offset = eye_focus_d - states[i];
        let neighbour = if offset >= 0.0 {
            states.get(i + 1)
        } else {
            i.checked_sub(1).and_then(|j| states.get(j))
        };
        let band = neighbour.map_or(f64::INFINITY, |n| (n - states[i]).abs() / 2.0);
        offset.abs() <= band + hysteresis_d
    };
    let mut state = shown;
    while !holds(state) {
        state = if eye_focus_d > states[state] {
            state + 1
        } else {
            state - 1
        };
    }
    state
}

/// The state of `states` (ascending) nearest `eye_focus_d`, and whether the eye was
/// outside the grid.
fn nearest_state(states: &[f64], eye_focus_d: f64) -> (usize, bool) {
    let clamped = eye_focus_d < states[0] || eye_focus_d > states[states.len() - 1];
    let index = states
        .iter()
        .enumerate()
        .min_by(|(_, a), (_, b)| {
            (*a - eye_focus_d)
                .abs()
                .total_cmp(&(*b - eye_focus_d).abs())
        })
        .map_or(0, |(i, _)| i);
    (index, clamped)
}

/// One measured frame's turn through the loop, until its decision is on the screen.
struct Decision {
    reading: LoopReading,
    decided_ns: u64,
    eye_focus_d: Option<f64>,
    state: usize,
    clamped: bool,
}

/// One closed-loop stimulus phase: which image each refresh shows, and its journal.
pub struct FocusTracker<'a> {
    trial: usize,
    grid: &'a FocusGrid,
    open_loop_id: &'a str,
    /// The screen's demand: the eye's focus is measured from it.
    screen_demand_d: f64,
    onset_ns: u64,
    shown: usize,
    cursor: Option<u64>,
    decisions: Vec<Decision>,
    latencies_ms: Vec<f64>,
    frames: usize,
    flips: usize,
    held: usize,
    clamped: usize,
}

impl<'a> FocusTracker<'a> {
    /// `trial`'s stimulus phase, which began showing its open-loop image at `onset_ns`.
    pub fn new(trial: &'a Trial, grid: &'a FocusGrid, onset_ns: u64) -> FocusTracker<'a> {
        FocusTracker {
            trial: trial.trial,
            grid,
            open_loop_id: &trial.stimulus,
            screen_demand_d: trial.stimulus_demand_d,
            onset_ns,
            shown: grid
                .states_d
                .iter()
                .position(|e| e.abs() < 1e-9)
                .unwrap_or_default(),
            cursor: None,
            decisions: Vec::new(),
            latencies_ms: Vec::new(),
            frames: 0,
            flips: 0,
            held: 0,
            clamped: 0,
        }
    }

    /// Where the reading of `monitor` goes on from.
    pub fn cursor(&self) -> Option<u64> {
        self.cursor
    }

    /// Takes the readings measured by `now_ns` (of frames since onset); returns the image
    /// to turn to when the eye's focus has moved to another state.
    pub fn decide(&mut self, readings: Vec<LoopReading>, now_ns: u64) -> Option<String> {
        for reading in readings {
            // Measured later than this moment of the session: not known yet.
            if reading.ready_ns > now_ns {
                break;
            }
            self.cursor = Some(reading.sequence);
            if reading.capture_ns < self.onset_ns {
                continue;
            }
            let eye_focus_d = reading.accommodation_d.map(|a| a - self.screen_demand_d);
            let current = self.decisions.last().map_or(self.shown, |d| d.state);
            let (state, clamped) = match eye_focus_d {
                Some(e) => (
                    next_state(&self.grid.states_d, current, e, self.grid.hysteresis_d),
                    nearest_state(&self.grid.states_d, e).1,
                ),
                // An invalid frame holds the image.
                None => (current, false),
            };
            self.decisions.push(Decision {
                reading,
                decided_ns: now_ns,
                eye_focus_d,
                state,
                clamped,
            });
        }
        let target = self.decisions.last()?.state;
        (target != self.shown).then(|| self.image(target))
    }

    fn image(&self, state: usize) -> String {
        closed_loop_image_id(self.open_loop_id, self.grid.states_d[state])
    }

    /// The refresh the decisions went to is on the screen at `on_screen_ns` (`flipped`:
    /// it turned the image); one `closed_loop_frame` per decision, the last one carrying
    /// the flip (the caller adds its refresh counters).
    pub fn on_screen(&mut self, at_ns: u64, on_screen_ns: u64, flipped: bool) -> Vec<Event> {
        let decisions = std::mem::take(&mut self.decisions);
        let count = decisions.len();
        if flipped && let Some(last) = decisions.last() {
            self.shown = last.state;
            self.flips += 1;
        }
        let mut events = Vec::with_capacity(count);
        for (k, d) in decisions.into_iter().enumerate() {
            self.frames += 1;
            self.held += usize::from(d.eye_focus_d.is_none());
            self.clamped += usize::from(d.clamped);
            let latency_ms = on_screen_ns.saturating_sub(d.reading.capture_ns) as f64 * 1e-6;
            self.latencies_ms.push(latency_ms);
            let turned = flipped && k + 1 == count;
            let frame = ClosedLoopFrame {
                trial: self.trial,
                sequence: d.reading.sequence,
                capture_ns: d.reading.capture_ns,
                measured_ns: d.reading.ready_ns,
                measure_ms: d.reading.measure_ms,
                decided_ns: d.decided_ns,
                on_screen_ns,
                latency_ms,
                accommodation_d: d.reading.accommodation_d,
                eye_focus_d: d.eye_focus_d,
                state_d: self.grid.states_d[d.state],
                clamped: d.clamped,
                flipped: turned,
                held: d
                    .eye_focus_d
                    .is_none()
                    .then(|| d.reading.reason.to_string()),
                image: turned.then(|| self.image(d.state)),
                flip: None,
            };
            events.push(Event::at(at_ns, JournalEvent::ClosedLoopFrame(frame)));
        }
        events
    }

    /// `closed_loop_summary`: frames, flips (and per second of the phase from onset to
    /// `at_ns`), held and clamped frames, capture-to-screen latency quantiles, the state
    /// last shown.
    pub fn summary(&mut self, at_ns: u64) -> Event {
        let phase_s = at_ns.saturating_sub(self.onset_ns) as f64 * 1e-9;
        self.latencies_ms.sort_by(f64::total_cmp);
        let quantile = |q: f64| nearest_rank(&self.latencies_ms, q);
        let summary = ClosedLoopSummary {
            trial: self.trial,
            frames: self.frames,
            flips: self.flips,
            flips_per_s: if phase_s > 0.0 {
                self.flips as f64 / phase_s
            } else {
                0.0
            },
            hysteresis_d: self.grid.hysteresis_d,
            held: self.held,
            clamped: self.clamped,
            latency_p50_ms: quantile(0.5),
            latency_p99_ms: quantile(0.99),
            latency_max_ms: quantile(1.0),
            last_state_d: self.grid.states_d[self.shown],
        };
        Event::at(at_ns, JournalEvent::ClosedLoopSummary(summary))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_image_turns_only_when_the_focus_leaves_the_shown_band_by_the_hysteresis() {
        let states = [-0.5, -0.25, 0.0, 0.25, 0.5];
        // Shown 0: its band reaches ±0.125; with 0.1 D of hysteresis ±0.225. Past it, the
        // least move: 0.45 D is within 0.25 D's widened band.
        for (focus, expected) in [
            (0.0, 2),
            (0.2, 2),
            (-0.22, 2),
            (0.23, 3),
            (-0.3, 1),
            (0.45, 3),
            (0.6, 4),
        ] {
            assert_eq!(next_state(&states, 2, focus, 0.1), expected, "{focus}");
        }
        // No hysteresis is the nearest state; the grid's ends hold past them.
        assert_eq!(next_state(&states, 2, 0.13, 0.0), 3);
        assert_eq!(next_state(&states, 4, 3.0, 0.1), 4);
        assert_eq!(next_state(&states, 0, -3.0, 0.1), 0);
        // A ripple of ±0.08 D around +0.1 D turns a 0.05-D grid's image at every frame
        // without hysteresis and once (to the ripple's first peak) with 0.15 D of it: a
        // ripple holds while its swing, 0.16 D, is within half a step plus the hysteresis.
        let fine: Vec<f64> = (-25..=25).map(|i| f64::from(i) * 0.05).collect();
        let turns = |hysteresis_d: f64| {
            let mut shown = 25;
            let mut turns = 0;
            for k in 0..40 {
                let focus = 0.1 + if k % 2 == 0 { 0.08 } else { -0.08 };
                let next = next_state(&fine, shown, focus, hysteresis_d);
                turns += usize::from(next != shown);
                shown = next;
            }
            turns
        };
        assert_eq!(turns(0.0), 40);
        assert!(turns(0.15) <= 1, "{}", turns(0.15));
    }

    #[test]
    fn the_nearest_state_and_the_edges_of_the_grid() {
        let states = [-0.5, -0.25, 0.0, 0.25, 0.5];
        assert_eq!(nearest_state(&states, 0.0), (2, false));
        assert_eq!(nearest_state(&states, 0.13), (3, false));
        assert_eq!(nearest_state(&states, -0.4), (0, false));
        assert_eq!(nearest_state(&states, 0.9), (4, true));
        assert_eq!(nearest_state(&states, -3.0), (0, true));
    }
}
