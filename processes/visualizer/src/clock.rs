//! ms3l stamps are `CLOCK_MONOTONIC` nanoseconds (comparable across processes, immune to clock
//! steps), Foxglove expects Unix time. [`WallClock`] maps one onto the other with the offset between
//! the two clocks measured once, so stamps keep their spacing exactly (a later NTP step moves the
//! wall clock, not the mapping).

use std::time::{SystemTime, UNIX_EPOCH};

use foxglove::schemas::Timestamp;

const NS_PER_S: u64 = 1_000_000_000;

/// Maps `CLOCK_MONOTONIC` nanoseconds to Unix time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WallClock {
    /// `CLOCK_REALTIME − CLOCK_MONOTONIC` (ns).
    offset_ns: i128,
}

impl WallClock {
    /// The offset between the two clocks now (the two reads are back to back, so it is exact to
    /// well under a microsecond).
    pub fn now() -> Self {
        let monotonic = ms3l_ipc::monotonic_ns() as i128;
        // A clock before 1970 is a broken machine; offset 0 then still gives ordered stamps.
        let unix = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as i128)
            .unwrap_or(monotonic);
        Self { offset_ns: unix - monotonic }
    }

    /// A clock with a given offset (tests, replays).
    pub const fn with_offset(offset_ns: i128) -> Self {
        Self { offset_ns }
    }

    /// Unix nanoseconds of the monotonic instant `monotonic_ns`. A stamp of 0 means "not set" in
    /// ms3l headers, so it maps to now rather than to a moment before boot.
    pub fn unix_ns(&self, monotonic_ns: u64) -> u64 {
        let monotonic = if monotonic_ns == 0 { ms3l_ipc::monotonic_ns() } else { monotonic_ns };
        (monotonic as i128 + self.offset_ns).clamp(0, u64::MAX as i128) as u64
    }

    /// The Foxglove timestamp of the monotonic instant `monotonic_ns`.
    pub fn timestamp(&self, monotonic_ns: u64) -> Timestamp {
        let ns = self.unix_ns(monotonic_ns);
        // u32 seconds last until 2106.
        let sec = u32::try_from(ns / NS_PER_S).unwrap_or(u32::MAX);
        Timestamp::new(sec, (ns % NS_PER_S) as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_is_applied_and_spacing_kept() {
        let clock = WallClock::with_offset(1_700_000_000 * NS_PER_S as i128);
        let a = clock.timestamp(5 * NS_PER_S + 250);
        let b = clock.timestamp(6 * NS_PER_S + 500);
        assert_eq!((a.sec(), a.nsec()), (1_700_000_005, 250));
        assert_eq!(b.total_nanos() - a.total_nanos(), NS_PER_S + 250);
    }

    #[test]
    fn now_maps_the_present_to_the_present() {
        let clock = WallClock::now();
        let unix = SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64;
        let mapped = clock.unix_ns(ms3l_ipc::monotonic_ns());
        assert!(mapped.abs_diff(unix) < 50_000_000, "{mapped} vs {unix}");
        // An unset stamp is now, not 1970.
        assert!(clock.unix_ns(0).abs_diff(unix) < 50_000_000);
    }
}
