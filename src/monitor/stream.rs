//! The monitor's event stream: every measured frame and every session event, numbered,
//! kept in a bounded ring so a page that reconnects (`Last-Event-ID`) gets what it
//! missed, and formatted once as server-sent events.

use std::collections::VecDeque;
use std::sync::Arc;

/// Events kept for readers that fall behind or reconnect: over two minutes of frames at
/// 60 frames/s with their session events.
const KEPT_EVENTS: usize = 8192;

/// One event, formatted as a server-sent event (`id`, `event`, `data`, blank line).
#[derive(Debug, Clone, PartialEq)]
pub struct StreamEvent {
    pub id: u64,
    pub text: Arc<str>,
}

/// What a reader gets after its cursor.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub events: Vec<StreamEvent>,
    /// Events after the cursor that were no longer kept (the reader fell too far behind).
    pub missed: u64,
    /// The cursor to ask with next.
    pub next: u64,
}

/// The numbered ring of events. Ids are `RUN.N`: a page that reconnects to a later run
/// (after a resume) sends an id of another run and gets that run from its start.
#[derive(Debug)]
pub struct EventRing {
    run: u64,
    next_id: u64,
    kept: VecDeque<StreamEvent>,
    capacity: usize,
}

impl Default for EventRing {
    fn default() -> Self {
        EventRing::with_capacity(KEPT_EVENTS)
    }
}

impl EventRing {
    pub fn with_capacity(capacity: usize) -> Self {
        // Nanoseconds since the epoch tell runs apart; 0 if the clock is before it.
        let run = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        EventRing {
            run,
            next_id: 1,
            kept: VecDeque::with_capacity(capacity.min(KEPT_EVENTS)),
            capacity: capacity.max(1),
        }
    }

    /// Adds an event of `kind` whose data is `data` (one line of JSON).
    pub fn push(&mut self, kind: &str, data: &serde_json::Value) {
        let id = self.next_id;
        self.next_id += 1;
        let text = format!("id: {}.{id}\nevent: {kind}\ndata: {data}\n\n", self.run);
        if self.kept.len() == self.capacity {
            self.kept.pop_front();
        }
        self.kept.push_back(StreamEvent {
            id,
            text: text.into(),
        });
    }

    #[cfg(test)]
    /// The id the next event gets (a new reader starts here to see only new events).
    fn next_id(&self) -> u64 {
        self.next_id
    }

    /// Where a reader that last saw `last_event_id` (the `Last-Event-ID` header) goes on:
    /// after it in this run, from the oldest kept event for another run's id or none.
    pub fn cursor_after(&self, last_event_id: Option<&str>) -> u64 {
        let oldest = self.kept.front().map_or(self.next_id, |e| e.id);
        last_event_id
            .and_then(|id| id.trim().split_once('.'))
            .and_then(|(run, n)| Some((run.parse::<u64>().ok()?, n.parse::<u64>().ok()?)))
            .filter(|(run, n)| *run == self.run && *n < self.next_id)
            .map_or(oldest, |(_, n)| n + 1)
    }

    /// Up to `max` events with ids ≥ `cursor`.
    pub fn after(&self, cursor: u64, max: usize) -> Batch {
        let oldest = self.kept.front().map_or(self.next_id, |e| e.id);
        let cursor = cursor.min(self.next_id);
        let from = cursor.max(oldest);
        let missed = from - cursor;
        let skip = (from - oldest) as usize;
        let events: Vec<StreamEvent> = self.kept.iter().skip(skip).take(max).cloned().collect();
        let next = events.last().map_or(from, |e| e.id + 1);
        Batch {
            events,
            missed,
            next,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(b: &Batch) -> Vec<u64> {
        b.events.iter().map(|e| e.id).collect()
    }

    #[test]
    fn readers_get_every_event_in_order_and_are_told_what_they_missed() {
        let mut ring = EventRing::with_capacity(4);
        let start = ring.next_id();
        for k in 0..3 {
            ring.push("frame", &serde_json::json!({ "k": k }));
        }
        let b = ring.after(start, 100);
        assert_eq!((ids(&b), b.missed, b.next), (vec![1, 2, 3], 0, 4));
        assert_eq!(
            &*b.events[1].text,
            format!("id: {}.2\nevent: frame\ndata: {{\"k\":1}}\n\n", ring.run)
        );
        // Caught up: nothing new, same cursor.
        let b = ring.after(4, 100);
        assert_eq!((ids(&b), b.missed, b.next), (vec![], 0, 4));
        // Three more overflow a ring of four (3..=6 kept): a reader at 1 missed 1 and 2.
        for k in 3..6 {
            ring.push("frame", &serde_json::json!({ "k": k }));
        }
        let b = ring.after(1, 100);
        assert_eq!((ids(&b), b.missed, b.next), (vec![3, 4, 5, 6], 2, 7));
        // Batches are bounded; the cursor walks on.
        let b = ring.after(3, 2);
        assert_eq!((ids(&b), b.missed, b.next), (vec![3, 4], 0, 5));
        let b = ring.after(1000, 10);
        assert_eq!((ids(&b), b.missed, b.next), (vec![], 0, 7));
    }

    #[test]
    fn a_reconnecting_page_goes_on_after_its_last_event_or_from_the_start_of_a_new_run() {
        let mut ring = EventRing::with_capacity(4);
        for k in 0..6 {
            ring.push("frame", &serde_json::json!({ "k": k }));
        }
        let run = ring.run;
        assert_eq!(ring.cursor_after(Some(&format!("{run}.4"))), 5);
        assert_eq!(ring.cursor_after(Some(&format!(" {run}.6 "))), 7);
        // Another run's id, an id this run has not reached, garbage, none: the oldest kept.
        for other in [format!("{}.4", run + 1), format!("{run}.99"), "x".into()] {
            assert_eq!(ring.cursor_after(Some(&other)), 3, "{other}");
        }
        assert_eq!(ring.cursor_after(None), 3);
    }
}
