//! Which monitor a stimulus window goes on: the display driver's own setting, which the
//! rig file's `[display] monitor` fills.

/// Which monitor a window goes on.
#[derive(Debug, Clone, PartialEq)]
pub enum MonitorChoice {
    /// The X server's primary monitor (or its first).
    Primary,
    Index(usize),
    Name(String),
}
