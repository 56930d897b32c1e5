//! SIGINT/SIGTERM as a flag: processes stop their loops cleanly (the base stops, samples are
//! returned, files are closed) instead of dying mid-write.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Installs the handlers (idempotent).
pub fn install() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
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
    REQUESTED.store(true, Ordering::SeqCst);
}
