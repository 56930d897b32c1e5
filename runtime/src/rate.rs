//! Limits how often a stream is forwarded: the camera images the visualizer and the ROS 2 bridge
//! send on (bandwidth to the viewer, CPU of the conversion).

use std::time::{Duration, Instant};

/// Admits at most `hz` samples per second on average.
///
/// Samples arrive on the producer's clock (30 fps), not on ours, so a plain "at least `1/hz` since
/// the last one" rule would skip a frame that comes a few microseconds early and land on every
/// fourth frame (7.5 Hz) instead of every third (10 Hz). The limiter therefore keeps a schedule:
/// a sample is admitted once it is within a tenth of a period of its slot, and the next slot is
/// one period after this one, so early and late frames average out. After a pause (no samples, or
/// nobody watching) the schedule restarts from now instead of letting a burst through.
#[derive(Debug, Clone)]
pub struct RateLimiter {
    /// `None`: no limit.
    period: Option<Duration>,
    next: Option<Instant>,
}

impl RateLimiter {
    /// At most `hz` per second; `hz` ≤ 0 or not finite means no limit.
    pub fn new(hz: f64) -> Self {
        // A rate too small for a `Duration` admits one sample, then none for 136 years (a period
        // an `Instant` can still be added to).
        let longest = Duration::from_secs(1 << 32);
        let period = (hz.is_finite() && hz > 0.0)
            .then(|| Duration::try_from_secs_f64(1.0 / hz).map_or(longest, |p| p.min(longest)));
        Self { period, next: None }
    }

    /// Whether a sample arriving at `now` goes through (and if so, books its slot).
    pub fn admit(&mut self, now: Instant) -> bool {
        let Some(period) = self.period else { return true };
        if let Some(next) = self.next
            && now + period / 10 < next
        {
            return false;
        }
        let slot = self.next.unwrap_or(now);
        let following = slot + period;
        self.next = Some(if following <= now { now + period } else { following });
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn admitted(limiter: &mut RateLimiter, start: Instant, times_ms: &[f64]) -> usize {
        times_ms
            .iter()
            .filter(|&&t| limiter.admit(start + Duration::from_secs_f64(t / 1000.0)))
            .count()
    }

    #[test]
    fn thirty_fps_with_jitter_gives_ten_hz() {
        let start = Instant::now();
        let mut limiter = RateLimiter::new(10.0);
        // 30 fps for 3 s, every frame up to 0.2 ms early or late.
        let times: Vec<f64> = (0..90)
            .map(|i| i as f64 * 1000.0 / 30.0 + if i % 2 == 0 { -0.2 } else { 0.2 })
            .map(|t| t.max(0.0))
            .collect();
        assert_eq!(admitted(&mut limiter, start, &times), 30);
    }

    #[test]
    fn never_more_than_the_rate() {
        let start = Instant::now();
        let mut limiter = RateLimiter::new(10.0);
        // 1 kHz for 2 s.
        let times: Vec<f64> = (0..2000).map(|i| i as f64).collect();
        let n = admitted(&mut limiter, start, &times);
        assert!((20..=21).contains(&n), "{n}");
    }

    #[test]
    fn no_burst_after_a_pause() {
        let start = Instant::now();
        let mut limiter = RateLimiter::new(10.0);
        assert!(limiter.admit(start));
        // Ten seconds of silence, then 30 fps again: still one frame per 100 ms.
        let times: Vec<f64> = (0..30).map(|i| 10_000.0 + i as f64 * 1000.0 / 30.0).collect();
        let n = admitted(&mut limiter, start, &times);
        assert!((10..=11).contains(&n), "{n}");
    }

    #[test]
    fn zero_means_unlimited() {
        let start = Instant::now();
        let mut limiter = RateLimiter::new(0.0);
        assert!((0..100).all(|_| limiter.admit(start)));
    }
}
