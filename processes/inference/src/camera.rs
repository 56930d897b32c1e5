//! Where the control loop's camera frames come from. The loop is generic over [`CameraSource`]
//! and the source is chosen once at start-up, so a turn carries no transport branch: the
//! real-time path is [`ShmCamera`] (frames read in place from shared memory); the copying baseline
//! that the latency benchmark compares it with is [`crate::copying::UdsCamera`].

use std::time::Duration;

use ms3l_ipc::topics::{self, Delivery};
use ms3l_ipc::{ImageSample, ImageSubscriber, Ipc, IpcError, monotonic_ns};
use ms3l_runtime::join::{FrameJoin, Missing};
use ms3l_schemas::{ImageHeader, SchemaError};

use crate::FramePacer;

/// A turn of the loop failed; the process ends with it. (A frame the control step cannot use is
/// skipped and logged; a frame whose header does not describe its bytes, or a failed port, is
/// this error.)
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// A topic or socket failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A camera frame whose header does not describe its pixels.
    #[error("camera/left frame {seq}: bad header")]
    BadFrame {
        /// The frame's sequence number.
        seq: u64,
        /// What is inconsistent.
        #[source]
        source: SchemaError,
    },
}

/// How long a turn sleeps on the frame's event when no busy-poll window is open.
pub const FRAME_WAIT: Duration = Duration::from_millis(100);

/// A camera frame as taken, its header already checked against its pixels.
pub trait CameraFrame {
    /// The frame's image header.
    fn header(&self) -> &ImageHeader;
    /// Its pixels, `header().stride_bytes` per row.
    fn pixels(&self) -> &[u8];
}

/// A depth map as a transport delivers it.
pub trait DepthMap {
    /// The values and their grid (width, height), for a `Depth32F` map.
    fn values(&self) -> Option<(&[f32], (usize, usize))>;
}

/// Joins a camera frame to the depth map made from it, waiting a bounded time.
pub trait DepthJoin {
    /// The map as held (in place where the transport allows).
    type Map<'a>: DepthMap
    where
        Self: 'a;
    /// The map of camera frame `frame`, waiting at most `wait` for it.
    fn take(
        &mut self,
        frame: u64,
        wait: Duration,
    ) -> Result<Result<Self::Map<'_>, Missing>, IpcError>;
}

/// A source of camera frames and their depth maps.
pub trait CameraSource {
    /// A frame as the source holds it.
    type Frame<'a>: CameraFrame
    where
        Self: 'a;
    /// The depth join beside the frames.
    type Join: DepthJoin;

    /// The next frame with the depth join (borrowed apart, so the frame stays held while its map
    /// is joined): sleeps until the pacer's window opens, spins through it, and sleeps on the
    /// transport's wake-up when there is no window, at most [`FRAME_WAIT`]. `None`: no frame.
    #[allow(clippy::type_complexity)]
    fn next(
        &mut self,
        pacer: &FramePacer,
    ) -> Result<Option<(Self::Frame<'_>, &mut Self::Join)>, LoopError>;

    /// Frames skipped for a newer one.
    fn dropped(&self) -> u64;

    /// After a failed turn: whether the source recovered (the loop goes on) or the error ends the
    /// process. Shared memory has nothing to recover; a subscriber simply waits for a producer.
    fn recover(&mut self, _error: &LoopError) -> Result<bool, LoopError> {
        Ok(false)
    }
}

/// The camera topics in shared memory: frames and maps are read where they lie.
pub struct ShmCamera {
    left: ImageSubscriber,
    depth: FrameJoin<ImageSubscriber>,
}

impl ShmCamera {
    /// Subscribes to `camera/left` (latest wins) and `camera/depth` (buffered for the join).
    pub fn new(ipc: &Ipc) -> Result<Self, LoopError> {
        Ok(Self {
            left: ipc.image_subscriber(topics::CAMERA_LEFT, Delivery::LatestWins)?,
            depth: FrameJoin::new(
                ipc.image_subscriber(topics::CAMERA_DEPTH, Delivery::Buffered(4))?,
                topics::CAMERA_DEPTH.max_borrowed,
            ),
        })
    }

    fn wait(&self, pacer: &FramePacer) -> Result<Option<ImageSample>, IpcError> {
        if let Some((start, end)) = pacer.window() {
            let now = monotonic_ns();
            if now < start
                && let Some(frame) = self.left.wait(Duration::from_nanos(start - now))?
            {
                return Ok(Some(frame));
            }
            while monotonic_ns() < end {
                if let Some(frame) = self.left.receive()? {
                    // Its wake-up is still pending: clear it so the next sleep does not end at once.
                    self.left.drain_events()?;
                    return Ok(Some(frame));
                }
                std::hint::spin_loop();
            }
        }
        self.left.wait(FRAME_WAIT)
    }
}

/// A shared-memory frame with its header copied out once (it is read several times per turn).
pub struct ShmFrame {
    header: ImageHeader,
    sample: ImageSample,
}

impl CameraFrame for ShmFrame {
    fn header(&self) -> &ImageHeader {
        &self.header
    }
    fn pixels(&self) -> &[u8] {
        self.sample.pixels()
    }
}

impl DepthMap for ImageSample {
    fn values(&self) -> Option<(&[f32], (usize, usize))> {
        self.depth().map(|v| (v, size(self.header())))
    }
}

impl DepthJoin for FrameJoin<ImageSubscriber> {
    type Map<'a> = ImageSample;
    fn take(
        &mut self,
        frame: u64,
        wait: Duration,
    ) -> Result<Result<ImageSample, Missing>, IpcError> {
        FrameJoin::take(self, frame, wait)
    }
}

impl CameraSource for ShmCamera {
    type Frame<'a> = ShmFrame;
    type Join = FrameJoin<ImageSubscriber>;

    fn next(
        &mut self,
        pacer: &FramePacer,
    ) -> Result<Option<(ShmFrame, &mut Self::Join)>, LoopError> {
        let Some(sample) = self.wait(pacer)? else { return Ok(None) };
        let header = *sample.header();
        header
            .validate(sample.pixels().len())
            .map_err(|source| LoopError::BadFrame { seq: header.header.seq, source })?;
        Ok(Some((ShmFrame { header, sample }, &mut self.depth)))
    }

    fn dropped(&self) -> u64 {
        self.left.dropped()
    }
}

/// An image's (width, height) in px.
pub fn size(image: &ImageHeader) -> (usize, usize) {
    (image.width as usize, image.height as usize)
}
