//! Joining samples of two topics by the camera frame they derive from (`Header::frame_seq`): the
//! inference process takes each `camera/left` frame and needs the `camera/depth` map made from that
//! same frame, which may arrive a little later. `FrameJoin::take` finds it, waiting at most a bounded
//! time; a depth map of a *later* frame proves the wanted one lost, so it returns at once instead of
//! waiting out the bound. Samples stay where they lie (shared memory): nothing is copied.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use ms3l_ipc::{ImageSample, ImageSubscriber, IpcError};

/// A stream of samples that name their source frame.
pub trait FrameSource {
    /// The sample type (held, not copied).
    type Sample;
    /// The next sample without waiting.
    fn try_next(&mut self) -> Result<Option<Self::Sample>, IpcError>;
    /// The next sample, waiting up to `timeout`.
    fn next_within(&mut self, timeout: Duration) -> Result<Option<Self::Sample>, IpcError>;
    /// The camera frame a sample derives from; `None` for a sample that names none.
    fn frame_seq(sample: &Self::Sample) -> Option<u64>;
}

impl FrameSource for ImageSubscriber {
    type Sample = ImageSample;

    fn try_next(&mut self) -> Result<Option<ImageSample>, IpcError> {
        self.receive()
    }

    fn next_within(&mut self, timeout: Duration) -> Result<Option<ImageSample>, IpcError> {
        self.wait(timeout)
    }

    fn frame_seq(sample: &ImageSample) -> Option<u64> {
        sample.header().header.source_frame().map(|(seq, _)| seq)
    }
}

/// Why `take` came back without a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Missing {
    /// Nothing for the frame within the wait.
    Timeout,
    /// A later frame's sample arrived first: the wanted one was dropped upstream.
    Skipped {
        /// The earliest later frame seen.
        later: u64,
    },
}

/// Holds samples of one source that arrived ahead of their frame's turn.
pub struct FrameJoin<S: FrameSource> {
    source: S,
    ahead: VecDeque<(u64, S::Sample)>,
    /// At most this many samples are held (the topic's `max_borrowed` bounds what a subscriber may
    /// hold at once).
    capacity: usize,
}

impl<S: FrameSource> FrameJoin<S> {
    /// Joins on `source`, holding up to `capacity` (≥ 1) early samples.
    pub fn new(source: S, capacity: usize) -> Self {
        Self { source, ahead: VecDeque::new(), capacity: capacity.max(1) }
    }

    /// The source (to attach its listener to a WaitSet, read its drop count…).
    pub fn source(&self) -> &S {
        &self.source
    }

    /// Files a received sample: older than `frame` → released; otherwise kept in frame order.
    fn file(&mut self, frame: u64, sample: S::Sample) {
        let Some(seq) = S::frame_seq(&sample) else { return };
        if seq < frame {
            return;
        }
        if self.ahead.len() == self.capacity {
            self.ahead.pop_front();
        }
        let at = self.ahead.partition_point(|(s, _)| *s <= seq);
        self.ahead.insert(at, (seq, sample));
    }

    /// Releases held samples older than `frame`, then answers from what is held.
    fn answer(&mut self, frame: u64) -> Option<Result<S::Sample, Missing>> {
        while self.ahead.front().is_some_and(|(s, _)| *s < frame) {
            self.ahead.pop_front();
        }
        match self.ahead.front() {
            Some((s, _)) if *s == frame => self.ahead.pop_front().map(|(_, sample)| Ok(sample)),
            Some((s, _)) => Some(Err(Missing::Skipped { later: *s })),
            None => None,
        }
    }

    /// The sample of camera frame `frame`, waiting at most `wait` for it to arrive.
    pub fn take(
        &mut self,
        frame: u64,
        wait: Duration,
    ) -> Result<Result<S::Sample, Missing>, IpcError> {
        // Drain what is queued, stopping once the wanted frame is held (so a small hold never
        // evicts it for samples that can wait in the subscriber's queue).
        while self.ahead.front().is_none_or(|(s, _)| *s != frame) {
            match self.source.try_next()? {
                Some(sample) => self.file(frame, sample),
                None => break,
            }
        }
        let deadline = Instant::now() + wait;
        loop {
            if let Some(answer) = self.answer(frame) {
                return Ok(answer);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(Err(Missing::Timeout));
            }
            match self.source.next_within(left)? {
                Some(sample) => self.file(frame, sample),
                None => return Ok(Err(Missing::Timeout)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_ipc::{Delivery, Ipc, ScopedDomain, topics};
    use ms3l_schemas::{Header, ImageEncoding};

    #[test]
    fn depth_is_joined_to_its_frame_through_shared_memory() {
        let domain = ScopedDomain::new("ms3l_join").unwrap();
        let send = |publisher: &ms3l_ipc::ImagePublisher, frame: u64, value: f32| {
            let mut header = Header::default();
            let source = Header { seq: frame, stamp_ns: frame * 10, ..Default::default() };
            header.derive_from_frame(&source);
            let mut loan = publisher.loan(header, 4, 4, ImageEncoding::Depth32F).unwrap();
            loan.depth_mut().fill(value);
            loan.send().unwrap();
        };
        let ipc = Ipc::with_config("join-test", domain.config().clone()).unwrap();
        let subscriber = ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4)).unwrap();
        let mut join = FrameJoin::new(subscriber, 3);
        let depth = |r: Result<ImageSample, Missing>| r.map(|s| s.depth().unwrap()[0]);
        {
            let publisher = ipc.image_publisher(topics::CAMERA_DEPTH, 4 * 4 * 4).unwrap();
            // In order: frame 1's depth is there.
            send(&publisher, 1, 1.0);
            assert_eq!(depth(join.take(1, Duration::from_millis(100)).unwrap()), Ok(1.0));
            // Frames 2 and 3 arrive before 2 is asked for: each is found, nothing is lost.
            send(&publisher, 2, 2.0);
            send(&publisher, 3, 3.0);
            assert_eq!(depth(join.take(2, Duration::ZERO).unwrap()), Ok(2.0));
            assert_eq!(depth(join.take(3, Duration::ZERO).unwrap()), Ok(3.0));
            // Nothing for frame 4: the bounded wait ends, and it does end.
            let start = Instant::now();
            let r = join.take(4, Duration::from_millis(30)).unwrap();
            assert_eq!(depth(r), Err(Missing::Timeout));
            assert!(start.elapsed() >= Duration::from_millis(30));
            // Frame 5's depth was dropped upstream: frame 6's proves it, with no wait.
            send(&publisher, 6, 6.0);
            let start = Instant::now();
            let r = join.take(5, Duration::from_secs(5)).unwrap();
            assert_eq!(depth(r), Err(Missing::Skipped { later: 6 }));
            assert!(start.elapsed() < Duration::from_secs(1));
            assert_eq!(depth(join.take(6, Duration::ZERO).unwrap()), Ok(6.0));
        }
        // A depth map that arrives during the wait (from another thread's publisher) is taken as
        // soon as it arrives.
        let config = domain.config().clone();
        std::thread::scope(|s| {
            s.spawn(move || {
                let ipc = Ipc::with_config("join-test-late", config).unwrap();
                let publisher = ipc.image_publisher(topics::CAMERA_DEPTH, 4 * 4 * 4).unwrap();
                std::thread::sleep(Duration::from_millis(50));
                send(&publisher, 7, 7.0);
                std::thread::sleep(Duration::from_millis(200));
            });
            let start = Instant::now();
            assert_eq!(depth(join.take(7, Duration::from_secs(5)).unwrap()), Ok(7.0));
            assert!(start.elapsed() < Duration::from_secs(1));
        });
    }

    /// A scripted source, to test the bookkeeping without timing.
    struct Script(VecDeque<u64>);

    impl FrameSource for Script {
        type Sample = u64;
        fn try_next(&mut self) -> Result<Option<u64>, IpcError> {
            Ok(self.0.pop_front())
        }
        fn next_within(&mut self, _: Duration) -> Result<Option<u64>, IpcError> {
            Ok(self.0.pop_front())
        }
        fn frame_seq(sample: &u64) -> Option<u64> {
            Some(*sample)
        }
    }

    #[test]
    fn out_of_order_and_stale_samples_are_filed_right_and_the_hold_is_bounded() {
        let mut join = FrameJoin::new(Script([4, 2, 3, 1].into()), 8);
        // 1 is older than the asked 2 and released; 2, 3, 4 are held in order.
        assert_eq!(join.take(2, Duration::ZERO).unwrap(), Ok(2));
        assert_eq!(join.take(3, Duration::ZERO).unwrap(), Ok(3));
        assert_eq!(join.take(4, Duration::ZERO).unwrap(), Ok(4));
        assert_eq!(join.take(5, Duration::ZERO).unwrap(), Err(Missing::Timeout));
        // The wanted frame is never evicted by later ones still queued behind it.
        let mut tight = FrameJoin::new(Script([5, 6, 7, 8].into()), 2);
        assert_eq!(tight.take(5, Duration::ZERO).unwrap(), Ok(5));
        assert_eq!(tight.take(6, Duration::ZERO).unwrap(), Ok(6));
        // Capacity 2: of 10, 11, 12 arriving early the oldest is let go.
        let mut small = FrameJoin::new(Script([10, 11, 12].into()), 2);
        assert_eq!(small.take(9, Duration::ZERO).unwrap(), Err(Missing::Skipped { later: 11 }));
        assert_eq!(small.take(11, Duration::ZERO).unwrap(), Ok(11));
    }
}
