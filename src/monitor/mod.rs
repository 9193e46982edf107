//! The experimenter's live view of a session: the status line (`status`), what the live
//! extractor measured put on the session's timeline (`live`: phase, demand, accommodation,
//! per-trial summaries, kept in bounded histories: `recent`), the alerts raised from it (`alerts`), the stream of events a page
//! follows (`stream`), and, with the `monitor` feature, the web server (`server`) and its
//! page, and the limits that keep its clients from hurting the session (`guard`).
//!
//! The library never prints: alerts reach the terminal as `tracing` warnings and the
//! journal through [`live::Monitor::take_journal_events`], which the session writes.

/// The address `--monitor` binds without one: loopback only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8750";

pub mod alerts;
#[cfg(feature = "monitor")]
pub mod guard;
pub mod live;
mod recent;
#[cfg(feature = "monitor")]
pub mod server;
pub mod status;
pub mod stream;
