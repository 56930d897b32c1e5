//! Faults a played-back camera source can act out (`ms3l-camera --source … --fault …`), so the
//! set's answer to a camera that stops or slows down can be tried without a camera:
//! - `stall:N:S`: after frame N, nothing for S seconds, as a camera whose USB stream stopped (the
//!   capture call blocks, so the driver's loop stops too, its heartbeat included);
//! - `rate:N:F`: from frame N on, F times the playback rate (`rate:150:0.5` is half rate).
//!
//! S is at most an hour and F between 0.01 and 100.

use std::str::FromStr;
use std::time::Duration;

/// One fault of a played-back source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SourceFault {
    /// After `after` frames, deliver nothing for `seconds`.
    Stall {
        /// Frames delivered before the stall.
        after: u64,
        /// How long nothing comes.
        seconds: f64,
    },
    /// From frame `after` on, deliver at `factor` times the rate.
    Rate {
        /// Frames delivered at the normal rate.
        after: u64,
        /// The rate's factor (0.01 ≤ factor ≤ 100).
        factor: f64,
    },
}

impl FromStr for SourceFault {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let usage = || format!("{s:?}: expected stall:FRAMES:SECONDS or rate:FRAMES:FACTOR");
        let [kind, after, value] = parts[..] else { return Err(usage()) };
        let after: u64 = after.parse().map_err(|_| usage())?;
        let value: f64 = value.parse().map_err(|_| usage())?;
        // Bounded, so the durations made from them cannot overflow.
        match kind {
            "stall" if (0.0..=3600.0).contains(&value) => {
                Ok(SourceFault::Stall { after, seconds: value })
            }
            "rate" if (0.01..=100.0).contains(&value) => {
                Ok(SourceFault::Rate { after, factor: value })
            }
            "stall" | "rate" => Err(format!("{s:?}: the value is out of range")),
            _ => Err(usage()),
        }
    }
}

/// What the faults ask of the frame after `delivered` frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pace {
    /// Extra time before it comes (a stall).
    pub stall: Duration,
    /// The time between it and the next one.
    pub period: Duration,
}

/// The pace of the frame after `delivered` frames at the source's own `period`.
pub fn pace(faults: &[SourceFault], delivered: u64, period: Duration) -> Pace {
    let mut pace = Pace { stall: Duration::ZERO, period };
    for f in faults {
        match *f {
            SourceFault::Stall { after, seconds } if after == delivered => {
                pace.stall += Duration::from_secs_f64(seconds);
            }
            SourceFault::Rate { after, factor } if delivered >= after => {
                pace.period = pace.period.div_f64(factor);
            }
            _ => {}
        }
    }
    pace
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_parse_and_pace_the_frames() {
        let stall: SourceFault = "stall:150:5".parse().unwrap();
        let half: SourceFault = "rate:300:0.5".parse().unwrap();
        assert_eq!(stall, SourceFault::Stall { after: 150, seconds: 5.0 });
        for bad in [
            "stall:1",
            "rate:x:1",
            "rate:1:0",
            "rate:1:-2",
            "jam:1:1",
            "stall:1:nan",
            "stall:1:1e30",
            "rate:1:1e-300",
            "rate:1:inf",
        ] {
            assert!(bad.parse::<SourceFault>().is_err(), "{bad}");
        }
        let p = Duration::from_millis(33);
        let faults = [stall, half];
        assert_eq!(pace(&faults, 149, p), Pace { stall: Duration::ZERO, period: p });
        assert_eq!(pace(&faults, 150, p).stall, Duration::from_secs(5));
        assert_eq!(pace(&faults, 151, p).stall, Duration::ZERO, "a stall happens once");
        assert_eq!(pace(&faults, 299, p).period, p);
        assert_eq!(pace(&faults, 300, p).period, Duration::from_millis(66));
        assert_eq!(pace(&faults, 5000, p).period, Duration::from_millis(66));
    }
}
