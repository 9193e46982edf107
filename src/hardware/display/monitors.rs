//! The X server's monitors (RandR) and the one a rig asks for, checked against the rig's
//! resolution; what a window reports when it cannot be had.

use std::time::Duration;

use super::monitor_choice::MonitorChoice;
use crate::hardware::DeviceError;

/// Tries at connecting to the X server before an error.
pub(super) const OPEN_ATTEMPTS: usize = 8;

pub(super) const DEVICE: &str = "stimulus window";

/// A monitor of the X server (RandR).
#[derive(Debug, Clone, PartialEq)]
pub struct Monitor {
    pub name: String,
    pub x: i32,
    pub y: i32,
    pub width_px: usize,
    pub height_px: usize,
    pub primary: bool,
}

pub(super) fn no_display(attempted: &str, reason: String) -> DeviceError {
    DeviceError::NoDevice {
        device: DEVICE.into(),
        attempted: attempted.into(),
        reason,
    }
}

/// The X server's monitors (as `xrandr --listmonitors` lists them), or the whole screen
/// when RandR reports none.
pub fn monitors() -> Result<Vec<Monitor>, DeviceError> {
    use std::ffi::CStr;
    use x11_dl::{xlib, xrandr};
    let attempted = "listing monitors";
    let xlib = xlib::Xlib::open().map_err(|e| {
        no_display(
            attempted,
            format!("libX11 is not installed ({e}); install libx11-6"),
        )
    })?;
    let xrr = xrandr::Xrandr::open().map_err(|e| {
        no_display(
            attempted,
            format!("libXrandr is not installed ({e}); install libxrandr2"),
        )
    })?;
    // SAFETY: a private connection, used and closed here; every pointer X returns is
    // checked for null and freed with the matching X call.
    unsafe {
        let mut display = (xlib.XOpenDisplay)(std::ptr::null());
        for _ in 1..OPEN_ATTEMPTS {
            if !display.is_null() {
                break;
            }
            std::thread::sleep(Duration::from_millis(250));
            display = (xlib.XOpenDisplay)(std::ptr::null());
        }
        if display.is_null() {
            return Err(no_display(
                attempted,
                format!(
                    "cannot connect to the X server (DISPLAY={:?}); run on the rig's desktop, \
                     or under Xvfb for tests",
                    std::env::var("DISPLAY").unwrap_or_default()
                ),
            ));
        }
        let root = (xlib.XDefaultRootWindow)(display);
        let mut count = 0;
        let info = (xrr.XRRGetMonitors)(display, root, xlib::True, &mut count);
        let mut found = Vec::new();
        if !info.is_null() {
            for (i, m) in std::slice::from_raw_parts(info, count.max(0) as usize)
                .iter()
                .enumerate()
            {
                let atom = (xlib.XGetAtomName)(display, m.name);
                let name = if atom.is_null() {
                    format!("monitor-{i}")
                } else {
                    let name = CStr::from_ptr(atom).to_string_lossy().into_owned();
                    (xlib.XFree)(atom.cast());
                    name
                };
                found.push(Monitor {
                    name,
                    x: m.x,
                    y: m.y,
                    width_px: m.width.max(0) as usize,
                    height_px: m.height.max(0) as usize,
                    primary: m.primary != 0,
                });
            }
            (xrr.XRRFreeMonitors)(info);
        }
        if found.is_empty() {
            let screen = (xlib.XDefaultScreen)(display);
            found.push(Monitor {
                name: "screen".into(),
                x: 0,
                y: 0,
                width_px: (xlib.XDisplayWidth)(display, screen).max(0) as usize,
                height_px: (xlib.XDisplayHeight)(display, screen).max(0) as usize,
                primary: true,
            });
        }
        (xlib.XCloseDisplay)(display);
        Ok(found)
    }
}

/// The monitor a rig asks for, checked to have the rig's resolution (the stimuli's
/// geometry depends on it).
pub fn choose_monitor(
    monitors: &[Monitor],
    choice: &MonitorChoice,
    width_px: usize,
    height_px: usize,
) -> Result<Monitor, DeviceError> {
    let listed = || {
        monitors
            .iter()
            .enumerate()
            .map(|(i, m)| format!("{i}: {} {}×{}", m.name, m.width_px, m.height_px))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let found = match choice {
        MonitorChoice::Primary => monitors.iter().find(|m| m.primary).or(monitors.first()),
        MonitorChoice::Index(i) => monitors.get(*i),
        MonitorChoice::Name(name) => monitors.iter().find(|m| &m.name == name),
    };
    let monitor = found.ok_or_else(|| {
        no_display(
            "choosing the monitor",
            format!(
                "no monitor {choice:?} (the X server has {}); set display.monitor in the rig file",
                listed()
            ),
        )
    })?;
    if (monitor.width_px, monitor.height_px) != (width_px, height_px) {
        return Err(no_display(
            "choosing the monitor",
            format!(
                "monitor {} is {}×{} but the rig file says {width_px}×{height_px}; set the \
                 display's mode to the rig's resolution (the stimuli's pixel pitch depends on \
                 it) or fix display.width_px/height_px",
                monitor.name, monitor.width_px, monitor.height_px
            ),
        ));
    }
    Ok(monitor.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn monitor(name: &str, w: usize, h: usize, primary: bool) -> Monitor {
        Monitor {
            name: name.into(),
            x: 0,
            y: 0,
            width_px: w,
            height_px: h,
            primary,
        }
    }

    #[test]
    fn the_monitor_is_chosen_by_index_name_or_primary_and_must_match_the_rig() {
        let list = [
            monitor("DP-1", 2560, 1440, true),
            monitor("HDMI-1", 1920, 1080, false),
        ];
        let pick = |c: MonitorChoice| choose_monitor(&list, &c, 1920, 1080);
        assert_eq!(pick(MonitorChoice::Index(1)).unwrap().name, "HDMI-1");
        assert_eq!(
            pick(MonitorChoice::Name("HDMI-1".into())).unwrap().name,
            "HDMI-1"
        );
        let wrong = pick(MonitorChoice::Primary).unwrap_err().to_string();
        assert!(
            wrong.contains("2560×1440") && wrong.contains("1920×1080"),
            "{wrong}"
        );
        let missing = pick(MonitorChoice::Name("VGA-1".into()))
            .unwrap_err()
            .to_string();
        assert!(
            missing.contains("0: DP-1 2560×1440, 1: HDMI-1 1920×1080"),
            "{missing}"
        );
        assert!(pick(MonitorChoice::Index(2)).is_err());
    }
}
