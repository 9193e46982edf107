//! Termination signals take the same path as Ctrl-C: SIGINT, SIGTERM, SIGHUP and SIGQUIT set
//! the command's interrupt flag (so a session puts the lens in its safe state and journals
//! why) instead of killing the process, and the exit code says which signal it was
//! (128 + its number, as a shell reports a killed process). Also the other process limit
//! a session leans on: open files.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, OnceLock};

const HANDLED: [libc::c_int; 4] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT];

/// The flag the handler sets (created before the handler is installed).
static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
/// The first signal received, 0 before any.
static RECEIVED: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(signal: libc::c_int) {
    // Only atomics here: a signal handler may not lock or allocate.
    let _ = RECEIVED.compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst);
    if let Some(flag) = FLAG.get() {
        flag.store(true, Ordering::SeqCst);
    }
}

/// The process's interrupt flag, with the handlers installed on first use.
pub(super) fn interrupt_flag() -> Arc<AtomicBool> {
    let mut first = false;
    let flag = FLAG.get_or_init(|| {
        first = true;
        Arc::new(AtomicBool::new(false))
    });
    if first {
        for signal in HANDLED {
            // SAFETY: `sigaction` with a zeroed struct, an empty mask and a handler that
            // only touches atomics; SA_RESTART so interrupted reads and writes resume.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
                action.sa_flags = libc::SA_RESTART;
                libc::sigemptyset(&mut action.sa_mask);
                libc::sigaction(signal, &action, std::ptr::null_mut());
            }
        }
    }
    Arc::clone(flag)
}

/// The signal that interrupted the command, if one did: its exit code (128 + its number)
/// and its name.
pub(super) fn received() -> Option<(i32, &'static str)> {
    let signal = RECEIVED.load(Ordering::SeqCst);
    let name = match signal {
        libc::SIGINT => "SIGINT (Ctrl-C)",
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        libc::SIGQUIT => "SIGQUIT",
        _ => return None,
    };
    Some((128 + signal, name))
}

/// Forgets a signal that ended only a wait the user asked for (the monitor serving a
/// finished session), so the exit code is the work's own.
pub(super) fn forget_received() {
    RECEIVED.store(0, Ordering::SeqCst);
}

/// Raises the soft limit on open files to the hard limit: a session holds frames, the
/// journal, the lens port and the monitor's clients at once, and the usual soft limit
/// (1024) is far below what most systems allow.
pub(super) fn raise_open_file_limit() {
    // SAFETY: getrlimit/setrlimit on a local struct.
    unsafe {
        let mut limit: libc::rlimit = std::mem::zeroed();
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) == 0 && limit.rlim_cur < limit.rlim_max
        {
            limit.rlim_cur = limit.rlim_max;
            libc::setrlimit(libc::RLIMIT_NOFILE, &limit);
        }
    }
}
