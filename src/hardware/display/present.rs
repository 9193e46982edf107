//! Frame-locked flips through the X Present extension (libXpresent, loaded at run time).
//!
//! Each frame is copied into an off-screen pixmap and queued with `XPresentPixmap` for a
//! given refresh (the media stream counter, MSC). The server puts it up at that refresh
//! and answers with a `PresentCompleteNotify`: the refresh it actually reached and that
//! refresh's time (UST, µs of `CLOCK_MONOTONIC` on Linux). So a flip's time is the display
//! system's, not when a call returned, and a frame that missed its refresh is seen as the
//! difference between the two counters — what Psychtoolbox's `Screen('Flip')` reports as
//! a missed deadline. Under Xvfb the server runs a fake vertical blank on a timer, so the
//! same path runs in CI without a monitor.
//!
//! This connection is separate from the window's (minifb's): X windows are server-side, so
//! any client may present to one and ask for its events. [`FrameLock`] schedules flips on
//! it: the refresh period, the refresh a due time falls on, the upload margin.

use std::os::raw::{c_int, c_uint};
use std::time::{Duration, Instant};

use super::RefreshCount;
use crate::hardware::clock::{Clock, host_monotonic_ns};

use x11_dl::xlib::{self, Xlib};
use x11_dl::xpresent::{self, Xpresent};

/// What the server reported for one presented frame (or one counter query).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Completion {
    /// The refresh counter at which the frame reached the screen.
    pub msc: u64,
    /// That refresh's time on the host's `CLOCK_MONOTONIC`, in ns.
    pub host_ns: u64,
    /// Presented by a copy, a page flip, or skipped (a later frame replaced it).
    pub mode: CompletionMode,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CompletionMode {
    Copy,
    Flip,
    Skip,
    Other(u8),
}

impl CompletionMode {
    fn from_raw(mode: u8) -> Self {
        match c_int::from(mode) {
            xpresent::PresentCompleteModeCopy => CompletionMode::Copy,
            xpresent::PresentCompleteModeFlip => CompletionMode::Flip,
            xpresent::PresentCompleteModeSkip => CompletionMode::Skip,
            _ => CompletionMode::Other(mode),
        }
    }
}

/// Pixmaps cycled through: one on screen, one queued, one being filled.
const PIXMAPS: usize = 3;

/// A Present connection to one window.
struct PresentTarget {
    xlib: Xlib,
    present: Xpresent,
    display: *mut xlib::Display,
    window: xlib::Window,
    opcode: c_int,
    pixmaps: [xlib::Pixmap; PIXMAPS],
    next_pixmap: usize,
    gc: xlib::GC,
    image: *mut xlib::XImage,
    buffer: Vec<u32>,
    serial: u32,
}

// SAFETY: the connection is used from one thread at a time (the display thread owns it);
// Xlib connections may move between threads when not shared.
unsafe impl Send for PresentTarget {}

impl PresentTarget {
    /// Opens a connection to the X server of `$DISPLAY` for presenting to `window`
    /// (`width × height`, the default visual, 0x00RRGGBB pixels).
    fn open(window: u64, width: usize, height: usize) -> Result<Self, String> {
        let xlib = Xlib::open().map_err(|e| format!("libX11: {e}"))?;
        let present = Xpresent::open()
            .map_err(|e| format!("libXpresent: {e} (Debian: apt-get install libxpresent1)"))?;
        // SAFETY: plain Xlib calls on a connection this function opens and checks; every
        // pointer passed is either from Xlib or outlives the call.
        unsafe {
            let display = (xlib.XOpenDisplay)(std::ptr::null());
            if display.is_null() {
                return Err("cannot open a second connection to the X server".into());
            }
            let (mut opcode, mut event_base, mut error_base) = (0, 0, 0);
            if (present.XPresentQueryExtension)(
                display,
                &mut opcode,
                &mut event_base,
                &mut error_base,
            ) == 0
            {
                (xlib.XCloseDisplay)(display);
                return Err("the X server has no Present extension".into());
            }
            let screen = (xlib.XDefaultScreen)(display);
            let depth = (xlib.XDefaultDepth)(display, screen);
            let visual = (xlib.XDefaultVisual)(display, screen);
            if depth != 24 && depth != 32 {
                (xlib.XCloseDisplay)(display);
                return Err(format!("the screen's depth is {depth}, not 24 bits"));
            }
            let (w, h) = (width as c_uint, height as c_uint);
            let mut pixmaps = [0; PIXMAPS];
            for p in &mut pixmaps {
                *p = (xlib.XCreatePixmap)(display, window, w, h, depth as c_uint);
            }
            let gc = (xlib.XCreateGC)(display, pixmaps[0], 0, std::ptr::null_mut());
            let mut buffer = vec![0u32; width * height];
            let image = (xlib.XCreateImage)(
                display,
                visual,
                depth as c_uint,
                xlib::ZPixmap,
                0,
                buffer.as_mut_ptr().cast(),
                w,
                h,
                32,
                0,
            );
            if image.is_null() {
                (xlib.XCloseDisplay)(display);
                return Err("XCreateImage failed".into());
            }
            (present.XPresentSelectInput)(
                display,
                window,
                xpresent::PresentCompleteNotifyMask as c_uint,
            );
            (xlib.XSync)(display, 0);
            Ok(PresentTarget {
                xlib,
                present,
                display,
                window,
                opcode,
                pixmaps,
                next_pixmap: 0,
                gc,
                image,
                buffer,
                serial: 0,
            })
        }
    }

    fn next_serial(&mut self) -> u32 {
        self.serial = self.serial.wrapping_add(1).max(1);
        self.serial
    }

    /// Copies `frame` into the next pixmap and queues it for refresh `target_msc` (the
    /// next refresh if that one has passed). Returns the serial its completion carries.
    fn queue(&mut self, frame: &[u32], target_msc: u64) -> Result<u32, String> {
        if frame.len() != self.buffer.len() {
            return Err(format!(
                "a frame of {} pixels for a {}-pixel window",
                frame.len(),
                self.buffer.len()
            ));
        }
        self.buffer.copy_from_slice(frame);
        let pixmap = self.pixmaps[self.next_pixmap];
        self.next_pixmap = (self.next_pixmap + 1) % PIXMAPS;
        let serial = self.next_serial();
        // SAFETY: `image` points into `buffer`, which lives as long as self and is not
        // reallocated; Xlib copies the pixels out before XPutImage returns.
        unsafe {
            let (w, h) = (
                (*self.image).width as c_uint,
                (*self.image).height as c_uint,
            );
            (self.xlib.XPutImage)(self.display, pixmap, self.gc, self.image, 0, 0, 0, 0, w, h);
            (self.present.XPresentPixmap)(
                self.display,
                self.window,
                pixmap,
                serial,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                xpresent::PresentOptionNone as u32,
                target_msc,
                0,
                0,
                std::ptr::null_mut(),
                0,
            );
            (self.xlib.XFlush)(self.display);
        }
        Ok(serial)
    }

    /// Waits for the completion of `serial`, reading (and dropping) older ones and
    /// calling `idle` every couple of milliseconds meanwhile.
    fn wait(
        &mut self,
        serial: u32,
        timeout: Duration,
        idle: &mut dyn FnMut(),
    ) -> Result<Completion, String> {
        let deadline = Instant::now() + timeout;
        loop {
            // SAFETY: events are read from this connection into a local XEvent; cookie
            // data is only read between XGetEventData and XFreeEventData.
            unsafe {
                while (self.xlib.XPending)(self.display) > 0 {
                    let mut event: xlib::XEvent = std::mem::zeroed();
                    (self.xlib.XNextEvent)(self.display, &mut event);
                    if event.get_type() != xlib::GenericEvent {
                        continue;
                    }
                    let mut cookie = event.generic_event_cookie;
                    if cookie.extension != self.opcode
                        || (self.xlib.XGetEventData)(self.display, &mut cookie) == 0
                    {
                        continue;
                    }
                    let mut found = None;
                    if cookie.evtype == xpresent::PresentCompleteNotify {
                        let complete =
                            &*(cookie.data as *const xpresent::XPresentCompleteNotifyEvent);
                        if complete.serial_number == serial {
                            found = Some(Completion {
                                msc: complete.msc,
                                host_ns: complete.ust.saturating_mul(1000),
                                mode: CompletionMode::from_raw(complete.mode),
                            });
                        }
                    }
                    (self.xlib.XFreeEventData)(self.display, &mut cookie);
                    if let Some(found) = found {
                        return Ok(found);
                    }
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(format!(
                    "no Present completion within {} ms",
                    timeout.as_millis()
                ));
            }
            self.poll_connection((deadline - now).min(Duration::from_millis(2)));
            idle();
        }
    }

    /// Sleeps until the connection has something to read, or `timeout`.
    fn poll_connection(&self, timeout: Duration) {
        // SAFETY: the fd belongs to the live connection; poll only reads it.
        unsafe {
            let mut fd = libc::pollfd {
                fd: (self.xlib.XConnectionNumber)(self.display),
                events: libc::POLLIN,
                revents: 0,
            };
            libc::poll(&mut fd, 1, timeout.as_millis().max(1) as c_int);
        }
    }
}

impl Drop for PresentTarget {
    fn drop(&mut self) {
        // SAFETY: everything freed here was created in `open` on this connection; the
        // image's data is `buffer`, owned by Rust, so it is detached before destroying.
        unsafe {
            (*self.image).data = std::ptr::null_mut();
            (self.xlib.XDestroyImage)(self.image);
            (self.xlib.XFreeGC)(self.display, self.gc);
            for p in self.pixmaps {
                (self.xlib.XFreePixmap)(self.display, p);
            }
            (self.xlib.XCloseDisplay)(self.display);
        }
    }
}

/// Frame-locked flipping: the Present connection, the refresh period, and the latest
/// refresh the server reported (every flip's completion renews it). Asking the server
/// for the current refresh costs a refresh (it answers at the next one), so the refresh a
/// frame is due at is reckoned from the latest report instead.
pub struct FrameLock {
    target: PresentTarget,
    period_ns: u64,
    /// The first and the latest report, `(msc, host ns)`: the period is measured over
    /// the span between them, so it sharpens as the run goes on.
    first: (u64, u64),
    latest: (u64, u64),
    /// The longest recent upload of a frame (`XPutImage` into a pixmap and the request):
    /// a refresh that begins sooner than twice that from now cannot be met.
    upload_ns: u64,
}

/// Refreshes waited over when measuring the period at open.
const PERIOD_REFRESHES: u64 = 30;

impl FrameLock {
    /// Opens Present on X window `window`, puts `first` up, and measures the refresh period from
    /// two presentations of it a few refreshes apart. (Only a pixmap's completion pairs a
    /// refresh counter with that refresh's time; a counter query's time is not the
    /// refresh's.)
    pub fn open(
        window: u64,
        (w, h): (usize, usize),
        first: &[u32],
        nominal_ns: u64,
    ) -> Result<Self, String> {
        let mut target = PresentTarget::open(window, w, h)?;
        let timeout =
            Duration::from_nanos(nominal_ns * (PERIOD_REFRESHES + 4)) + Duration::from_millis(200);
        let serial = target.queue(first, 0)?;
        let start = target.wait(serial, timeout, &mut || {})?;
        let serial = target.queue(first, start.msc + PERIOD_REFRESHES)?;
        let end = target.wait(serial, timeout, &mut || {})?;
        let mut locked = FrameLock {
            target,
            period_ns: nominal_ns,
            first: (start.msc, start.host_ns),
            latest: (start.msc, start.host_ns),
            upload_ns: 0,
        };
        if !locked.report(end.msc, end.host_ns) {
            return Err(format!(
                "the refresh counter did not advance (msc {} → {})",
                start.msc, end.msc
            ));
        }
        Ok(locked)
    }

    /// The refresh period, as measured so far.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Takes a report of refresh `msc` at `host_ns`; false if it is not later than the
    /// first.
    fn report(&mut self, msc: u64, host_ns: u64) -> bool {
        let (msc0, t0) = self.first;
        if msc <= msc0 || host_ns <= t0 {
            return false;
        }
        self.period_ns = (host_ns - t0) / (msc - msc0);
        self.latest = (msc, host_ns);
        true
    }

    /// Queues `frame` for the first refresh at or after its due time `at_ns` (session
    /// clock), held back `hold_ns` first (a deliberately slow frame), and waits for it to
    /// reach the screen, calling `idle` (the keyboard) meanwhile. Returns when it did, on
    /// the session clock, and the refresh counters.
    pub fn flip(
        &mut self,
        clock: &dyn Clock,
        frame: &[u32],
        (at_ns, hold_ns): (u64, u64),
        idle: &mut dyn FnMut(),
    ) -> Result<(u64, RefreshCount), String> {
        let session = |host_ns: u64| {
            clock
                .session_ns_of_host(host_ns)
                .ok_or_else(|| "the session clock is not the host's monotonic clock".to_string())
        };
        // The refresh under way now, reckoned from the latest report.
        let (msc, t_ns) = self.latest;
        let since = host_monotonic_ns().saturating_sub(t_ns);
        let passed = since / self.period_ns;
        let now_msc = msc + passed;
        let now_ns = session(t_ns + passed * self.period_ns)?;
        let mut target = target_msc(now_msc, now_ns, at_ns, self.period_ns);
        // A refresh too close to upload the frame for is not the one to aim at; nor one
        // whose start is uncertain by more than the time left (the period's error grows
        // with the refreshes reckoned over: allow a thousandth of a period for each).
        let target_start = t_ns + (passed + (target - now_msc)) * self.period_ns;
        let margin = (2 * self.upload_ns).max(1_000_000) + passed * self.period_ns / 1000;
        let margin = margin.min(self.period_ns / 2);
        if target_start < host_monotonic_ns() + margin {
            target += 1;
        }
        if hold_ns > 0 {
            std::thread::sleep(Duration::from_nanos(hold_ns));
        }
        let upload_start = Instant::now();
        let serial = self.target.queue(frame, target)?;
        let upload_ns = upload_start.elapsed().as_nanos() as u64;
        // The longest recent upload, forgotten slowly (a hiccup does not last forever).
        self.upload_ns = upload_ns.max(self.upload_ns - self.upload_ns / 8);
        let wait = Duration::from_nanos(self.period_ns * (target - now_msc + 4))
            + Duration::from_nanos(hold_ns)
            + Duration::from_millis(200);
        let done = self.target.wait(serial, wait, idle)?;
        self.report(done.msc, done.host_ns);
        Ok((
            session(done.host_ns)?,
            RefreshCount {
                target_msc: target,
                msc: done.msc,
            },
        ))
    }
}

/// The refresh to queue a frame due at `due_ns` for, given refresh `now.msc` began at
/// `now_ns` (both on the session clock) and the refresh period: the first refresh that
/// begins at or after `due_ns` (less a tenth of a period, so a due time on the refresh
/// grid does not slip a frame by rounding), and never one that has begun.
pub fn target_msc(now_msc: u64, now_ns: u64, due_ns: u64, period_ns: u64) -> u64 {
    let period = period_ns.max(1) as i128;
    let ahead = due_ns as i128 - period / 10 - now_ns as i128;
    let refreshes = if ahead <= 0 {
        1
    } else {
        ((ahead + period - 1) / period).max(1)
    };
    now_msc + refreshes as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_due_time_maps_to_the_first_refresh_at_or_after_it() {
        // Refresh 100 began at 1000 ns; the period is 100 ns.
        assert_eq!(target_msc(100, 1000, 0, 100), 101, "past: the next refresh");
        assert_eq!(target_msc(100, 1000, 1000, 100), 101);
        assert_eq!(target_msc(100, 1000, 1100, 100), 101, "on the grid");
        assert_eq!(target_msc(100, 1000, 1105, 100), 101, "rounding slack");
        assert_eq!(
            target_msc(100, 1000, 1115, 100),
            102,
            "after: the one after"
        );
        assert_eq!(target_msc(100, 1000, 1500, 100), 105);
    }
}
