//! SIGINT/SIGTERM as a flag: processes stop their loops cleanly (the base stops, samples are
//! returned, files are closed) instead of dying mid-write.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

static REQUESTED: AtomicBool = AtomicBool::new(false);
/// CLOCK_MONOTONIC nanoseconds of the first request (0: none yet), so a process can say how long
/// it took to wind down.
static REQUESTED_AT_NS: AtomicU64 = AtomicU64::new(0);

/// Never 0 (0 marks "not requested").
fn monotonic_ns() -> u64 {
    crate::clock::monotonic_ns().max(1)
}

fn mark_requested() {
    let _ = REQUESTED_AT_NS.compare_exchange(0, monotonic_ns(), Ordering::SeqCst, Ordering::SeqCst);
    REQUESTED.store(true, Ordering::SeqCst);
}

extern "C" fn on_signal(_: libc::c_int) {
    mark_requested();
}

/// Installs the handlers (idempotent).
pub fn install() {
    // SAFETY: the handler only reads the monotonic clock and stores to atomics, both
    // async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// Whether SIGINT/SIGTERM arrived (or [`request`] was called): loops should wind down.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// The flag itself, for code that takes an `&AtomicBool` to stop on (the training loop's hooks).
pub fn flag() -> &'static AtomicBool {
    &REQUESTED
}

/// Asks the loops of this process to stop (tests, and a process ending itself).
pub fn request() {
    mark_requested();
}

/// Time since the first stop request (`None`: none yet).
pub fn since_request() -> Option<Duration> {
    match REQUESTED_AT_NS.load(Ordering::SeqCst) {
        0 => None,
        at => Some(Duration::from_nanos(monotonic_ns().saturating_sub(at))),
    }
}
