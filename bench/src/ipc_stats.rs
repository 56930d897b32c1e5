//! `ms3l ipc hz`: rate, age and drops of every sensor topic, like `ros2 topic hz` — listening the
//! way a consumer does (WaitSet on the topics' events, samples read in place).

use std::time::{Duration, Instant};

use ms3l_ipc::topics::{self, Delivery, Message};
use ms3l_ipc::{CallbackProgression, Ipc, IpcError, Subscriber, monotonic_ns};
use ms3l_schemas::{BaseState, SimTruth, TeleopCmd, UltrasonicRanges};

/// What one topic did during the window.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TopicStats {
    /// The topic's name.
    pub topic: &'static str,
    /// Samples read in the window.
    pub samples: u64,
    /// Samples per second over the window.
    pub rate_hz: f64,
    /// Age of a sample when it was read: now − header stamp (µs).
    pub age_p50_us: f64,
    /// The oldest sample's age when it was read (µs).
    pub age_max_us: f64,
    /// Samples the publisher's sequence numbers say this reader missed.
    pub dropped: u64,
}

#[derive(Default)]
struct Tally {
    ages_ns: Vec<u64>,
}

impl Tally {
    fn add(&mut self, stamp_ns: u64) {
        self.ages_ns.push(monotonic_ns().saturating_sub(stamp_ns));
    }

    fn finish(mut self, topic: &'static str, seconds: f64, dropped: u64) -> TopicStats {
        self.ages_ns.sort_unstable();
        let n = self.ages_ns.len();
        let p50 = if n == 0 { 0 } else { self.ages_ns[n / 2] };
        TopicStats {
            topic,
            samples: n as u64,
            rate_hz: n as f64 / seconds,
            age_p50_us: p50 as f64 / 1000.0,
            age_max_us: self.ages_ns.last().copied().unwrap_or(0) as f64 / 1000.0,
            dropped,
        }
    }
}

fn drain<M: Message>(sub: &Subscriber<M>, tally: &mut Tally) -> Result<(), IpcError> {
    sub.drain_events()?;
    while let Some((h, _)) = sub.receive()? {
        tally.add(h.stamp_ns);
    }
    Ok(())
}

/// Listens for `window` and reports per topic.
pub fn measure(ipc: &Ipc, window: Duration) -> Result<Vec<TopicStats>, IpcError> {
    let left = ipc.image_subscriber(
        topics::CAMERA_LEFT,
        Delivery::Buffered(topics::CAMERA_LEFT.max_buffer),
    )?;
    let depth = ipc.image_subscriber(
        topics::CAMERA_DEPTH,
        Delivery::Buffered(topics::CAMERA_DEPTH.max_buffer),
    )?;
    let ranges = ipc.subscriber::<UltrasonicRanges>(Delivery::Buffered(4))?;
    let state = ipc.subscriber::<BaseState>(Delivery::Buffered(4))?;
    let teleop = ipc.subscriber::<TeleopCmd>(Delivery::Buffered(4))?;
    let truth = ipc.subscriber::<SimTruth>(Delivery::Buffered(16))?;
    let mut tallies: Vec<Tally> = (0..6).map(|_| Tally::default()).collect();
    let waitset = ipc.waitset()?;
    let attach_err = |e| IpcError::waitset("attach", e);
    let guards = [
        waitset.attach_notification(left.listener()).map_err(attach_err)?,
        waitset.attach_notification(depth.listener()).map_err(attach_err)?,
        waitset.attach_notification(ranges.listener()).map_err(attach_err)?,
        waitset.attach_notification(state.listener()).map_err(attach_err)?,
        waitset.attach_notification(teleop.listener()).map_err(attach_err)?,
        waitset.attach_notification(truth.listener()).map_err(attach_err)?,
    ];
    let start = Instant::now();
    let mut failure = None;
    while start.elapsed() < window && failure.is_none() && !ms3l_ipc::shutdown::requested() {
        let left_time = window.saturating_sub(start.elapsed());
        waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    let result = (|| -> Result<(), IpcError> {
                        if id.has_event_from(&guards[0]) {
                            left.drain_events()?;
                            while let Some(f) = left.receive()? {
                                tallies[0].add(f.header().header.stamp_ns);
                            }
                        }
                        if id.has_event_from(&guards[1]) {
                            depth.drain_events()?;
                            while let Some(f) = depth.receive()? {
                                tallies[1].add(f.header().header.stamp_ns);
                            }
                        }
                        if id.has_event_from(&guards[2]) {
                            drain(&ranges, &mut tallies[2])?;
                        }
                        if id.has_event_from(&guards[3]) {
                            drain(&state, &mut tallies[3])?;
                        }
                        if id.has_event_from(&guards[4]) {
                            drain(&teleop, &mut tallies[4])?;
                        }
                        if id.has_event_from(&guards[5]) {
                            drain(&truth, &mut tallies[5])?;
                        }
                        Ok(())
                    })();
                    match result {
                        Ok(()) => CallbackProgression::Continue,
                        Err(e) => {
                            failure = Some(e);
                            CallbackProgression::Stop
                        }
                    }
                },
                left_time.max(Duration::from_millis(1)),
            )
            .map_err(|e| IpcError::waitset("wait", e))?;
    }
    if let Some(e) = failure {
        return Err(e);
    }
    let seconds = start.elapsed().as_secs_f64();
    let drops = [
        left.dropped(),
        depth.dropped(),
        ranges.dropped(),
        state.dropped(),
        teleop.dropped(),
        truth.dropped(),
    ];
    let names = [
        "camera/left",
        "camera/depth",
        "ultrasonic/ranges",
        "base/state",
        "teleop/cmd",
        "sim/truth",
    ];
    Ok(tallies
        .into_iter()
        .zip(names)
        .zip(drops)
        .map(|((t, n), d)| t.finish(n, seconds, d))
        .collect())
}

/// The stats as an aligned text table, one row per topic.
pub fn table(stats: &[TopicStats]) -> String {
    let mut out = format!(
        "{:<18} {:>8} {:>8} {:>12} {:>12} {:>8}\n",
        "topic", "samples", "rate Hz", "age p50 µs", "age max µs", "dropped"
    );
    for s in stats {
        out.push_str(&format!(
            "{:<18} {:>8} {:>8.1} {:>12.1} {:>12.1} {:>8}\n",
            s.topic, s.samples, s.rate_hz, s.age_p50_us, s.age_max_us, s.dropped
        ));
    }
    out
}
