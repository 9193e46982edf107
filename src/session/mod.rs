//! Running sessions: start and resume, the one timeline runner, the simulated and the
//! live rig's session devices, replay, and studies simulated without the devices (docs/design.md §1, §4). What a session
//! writes and analysis reads — protocol, schedule, journal, store, integrity, lock — is
//! `crate::record`, one layer below.

pub mod closed_loop;
pub mod devices;
pub mod error;
pub mod live_feed;
pub mod live_rig;
pub mod locate;
pub mod replay;
pub mod runner;
pub mod sim_keys;
pub mod sim_rig;
pub mod simulated_study;
pub mod start;
pub mod storage;
pub mod watch;
