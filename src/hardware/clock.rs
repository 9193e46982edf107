//! The session's one monotonic clock: real, or virtual for the simulated rig.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Time since the session started, in nanoseconds, on one clock.
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
    /// Returns once `now_ns() >= t_ns`.
    fn sleep_until(&self, t_ns: u64);
    /// Longest a caller should sleep in one call, so it can poll for Ctrl-C and frames.
    fn poll_interval_ns(&self) -> u64 {
        10_000_000
    }
    /// A virtual clock jumps; a real one passes.
    fn is_virtual(&self) -> bool {
        false
    }
    /// A `CLOCK_MONOTONIC` time (a V4L2 frame's timestamp) on this clock, if it runs on
    /// the machine's monotonic clock.
    fn session_ns_of_host(&self, _host_ns: u64) -> Option<u64> {
        None
    }
}

/// The machine's monotonic clock (`CLOCK_MONOTONIC`, the clock V4L2 drivers stamp
/// frames with), starting at `offset_ns` (a resumed session continues after the time its
/// journal reached).
pub struct MonotonicClock {
    host_start_ns: u64,
    offset_ns: u64,
}

/// `CLOCK_MONOTONIC` now, in ns.
pub fn host_monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl MonotonicClock {
    pub fn starting_at(offset_ns: u64) -> Self {
        MonotonicClock {
            host_start_ns: host_monotonic_ns(),
            offset_ns,
        }
    }
}

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        self.offset_ns + host_monotonic_ns().saturating_sub(self.host_start_ns)
    }

    fn session_ns_of_host(&self, host_ns: u64) -> Option<u64> {
        // A frame stamped before the session began is put at its start.
        Some(self.offset_ns + host_ns.saturating_sub(self.host_start_ns))
    }

    fn sleep_until(&self, t_ns: u64) {
        loop {
            let now = self.now_ns();
            if now >= t_ns {
                return;
            }
            std::thread::sleep(Duration::from_nanos(t_ns - now));
        }
    }
}

/// Simulated time: sleeping jumps to the wake-up time at once, or, with a speed,
/// no faster than `speed` times real time (to watch a simulated session, or to give a
/// test time to interrupt it).
pub struct VirtualClock {
    now_ns: AtomicU64,
    origin_ns: u64,
    real_start: Instant,
    speed: Option<f64>,
}

impl VirtualClock {
    pub fn starting_at(offset_ns: u64, speed: Option<f64>) -> Self {
        VirtualClock {
            now_ns: AtomicU64::new(offset_ns),
            origin_ns: offset_ns,
            real_start: Instant::now(),
            speed: speed.filter(|s| s.is_finite() && *s > 0.0),
        }
    }
}

impl Clock for VirtualClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.load(Ordering::SeqCst)
    }

    fn sleep_until(&self, t_ns: u64) {
        if let Some(speed) = self.speed {
            let real =
                Duration::from_secs_f64(t_ns.saturating_sub(self.origin_ns) as f64 * 1e-9 / speed);
            if let Some(left) = real.checked_sub(self.real_start.elapsed()) {
                std::thread::sleep(left);
            }
        }
        self.now_ns.fetch_max(t_ns, Ordering::SeqCst);
    }

    fn poll_interval_ns(&self) -> u64 {
        // Nothing to poll between jumps, except when paced like a real clock.
        if self.speed.is_some() {
            50_000_000
        } else {
            u64::MAX
        }
    }

    fn is_virtual(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_clock_jumps_and_never_goes_back() {
        let clock = VirtualClock::starting_at(5, None);
        assert_eq!(clock.now_ns(), 5);
        clock.sleep_until(1_000_000_000_000);
        assert_eq!(clock.now_ns(), 1_000_000_000_000);
        clock.sleep_until(10);
        assert_eq!(clock.now_ns(), 1_000_000_000_000);
    }

    #[test]
    fn monotonic_clock_starts_at_its_offset() {
        let clock = MonotonicClock::starting_at(7_000_000_000);
        let t = clock.now_ns();
        assert!(t >= 7_000_000_000);
        clock.sleep_until(t + 2_000_000);
        assert!(clock.now_ns() >= t + 2_000_000);
    }
}
