//! ms3l stamps in ROS time. ms3l stamps every sample with CLOCK_MONOTONIC where its data was born
//! (comparable across the processes of one host, never stepped). ROS stamps are wall time, or the
//! simulator's time under `use_sim_time`. The rule:
//! - **wall**: ROS stamp = monotonic stamp + (CLOCK_REALTIME − CLOCK_MONOTONIC), the offset read once
//!   when the bridge starts (the tightest of a few paired reads). Stamps keep the monotonic
//!   clock's order and spacing; a later step of the wall clock (NTP) does not move them;
//! - **sim**: ROS stamp = the header's simulated time (ns since the simulator's episode began), the
//!   time `/clock` announces; a sample without one falls back to the wall rule.

use ms3l_schemas::Header;

use crate::msg::Time;

/// How ms3l stamps become ROS time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeRule {
    /// Monotonic stamp plus this offset (ns): CLOCK_REALTIME − CLOCK_MONOTONIC.
    Wall {
        /// CLOCK_REALTIME − CLOCK_MONOTONIC (ns).
        offset_ns: i128,
    },
    /// Simulated time where the header has it (`use_sim_time`), else as `Wall` with the offset.
    Sim {
        /// For samples that are not simulated.
        offset_ns: i128,
    },
}

fn monotonic() -> i128 {
    ms3l_schemas::clock::monotonic_ns() as i128
}

fn realtime() -> i128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128)
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC now (ns), from the paired read that took least time.
pub fn realtime_offset_ns() -> i128 {
    let mut best = (i128::MAX, 0);
    for _ in 0..5 {
        let a = monotonic();
        let r = realtime();
        let b = monotonic();
        if b - a < best.0 {
            best = (b - a, r - (a + b) / 2);
        }
    }
    best.1
}

impl TimeRule {
    /// The wall rule, offset read now.
    pub fn wall() -> Self {
        Self::Wall { offset_ns: realtime_offset_ns() }
    }

    /// The simulated-time rule (wall offset read now for samples that are not simulated).
    pub fn sim() -> Self {
        Self::Sim { offset_ns: realtime_offset_ns() }
    }

    /// The ROS stamp of a sample with `header`.
    pub fn stamp(&self, header: &Header) -> Time {
        match *self {
            Self::Wall { offset_ns } => Time::from_ns(header.stamp_ns as i128 + offset_ns),
            Self::Sim { offset_ns } => match header.sim_time_ns() {
                Some(sim) => Time::from_ns(sim as i128),
                None => Time::from_ns(header.stamp_ns as i128 + offset_ns),
            },
        }
    }

    /// The ROS time of a CLOCK_MONOTONIC instant `ns` (the bridge's own, such as a status).
    pub fn at_monotonic(&self, ns: u64) -> Time {
        match *self {
            Self::Wall { offset_ns } | Self::Sim { offset_ns } => {
                Time::from_ns(ns as i128 + offset_ns)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wall_stamps_keep_monotonic_spacing_and_land_near_the_wall_clock() {
        let rule = TimeRule::wall();
        let now = ms3l_schemas::clock::monotonic_ns();
        let a = rule.stamp(&Header { stamp_ns: now, ..Default::default() });
        let b = rule.stamp(&Header { stamp_ns: now + 33_333_333, ..Default::default() });
        assert_eq!(b.ns() - a.ns(), 33_333_333);
        let wall =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos()
                as i128;
        assert!((a.ns() - wall).abs() < 50_000_000, "{} vs {wall}", a.ns());
    }

    #[test]
    fn sim_stamps_are_the_simulated_time_and_real_samples_fall_back() {
        let rule = TimeRule::Sim { offset_ns: 1_000 };
        let mut h = Header { stamp_ns: 5, sim_time_ns: 2_500_000_000, ..Default::default() };
        assert_eq!(rule.stamp(&h).ns(), 1_005, "not flagged simulated");
        h.flags = Header::SIMULATED;
        assert_eq!(rule.stamp(&h), Time { sec: 2, nanosec: 500_000_000 });
    }
}
