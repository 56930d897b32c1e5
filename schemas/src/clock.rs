//! The one clock of the pipeline: `CLOCK_MONOTONIC`, comparable across processes on one host.
//! Every `stamp_ns` in a message is on it, so the drivers, the emulators and the pipeline stamp
//! alike.

use nix::time::{ClockId, clock_gettime};

/// Nanoseconds of `CLOCK_MONOTONIC` (async-signal-safe: one `clock_gettime` call).
pub fn monotonic_ns() -> u64 {
    // CLOCK_MONOTONIC always exists on Linux; 0 would read as "no time yet", never a panic.
    clock_gettime(ClockId::CLOCK_MONOTONIC)
        .map(|ts| ts.tv_sec() as u64 * 1_000_000_000 + ts.tv_nsec() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_never_goes_back() {
        let mut last = super::monotonic_ns();
        assert!(last > 0);
        for _ in 0..10_000 {
            let now = super::monotonic_ns();
            assert!(now >= last);
            last = now;
        }
    }
}
