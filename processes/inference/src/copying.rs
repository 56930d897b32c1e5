//! The copying baseline the latency benchmark measures shared memory against: camera frames and
//! depth maps copied through Unix stream sockets (`ms3l-sim --camera-uds DIR`, read here with
//! `ms3l-inference --camera-uds DIR`). Behind the same [`CameraSource`] as shared memory, so the
//! real-time loop has no branch for it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::{self, ImageLimits, TopicSpec};
use ms3l_ipc::uds::{self, UdsConnection, UdsImage, UdsReceiver};
use ms3l_ipc::{IpcError, monotonic_ns, shutdown};
use ms3l_runtime::join::Missing;
use ms3l_runtime::logging::error_chain;
use ms3l_schemas::ImageHeader;

use crate::FramePacer;
use crate::camera::{CameraFrame, CameraSource, DepthJoin, DepthMap, size};
use crate::camera::{FRAME_WAIT, LoopError};

/// Camera frames read from the producer's sockets in a folder.
pub struct UdsCamera {
    left: UdsReceiver,
    depth: UdsFrameJoin,
    dir: PathBuf,
}

impl UdsCamera {
    /// Connects to the producer's sockets in `dir`, waiting up to 30 s for them to appear. `None`
    /// when shutdown was asked for first.
    pub fn connect(dir: &Path) -> Result<Option<Self>, LoopError> {
        // A bound against a corrupt length, not the producer's size: the receive buffer grows
        // to the largest frame that arrives (4096×4096 and the image header at most).
        let limits = ImageLimits { width: 4096, height: 4096 };
        let connect = |topic: &TopicSpec| -> Result<Option<UdsReceiver>, LoopError> {
            let path = uds::socket_path(dir, topic.name)?;
            let max = size_of::<ImageHeader>() + limits.max_payload_bytes(topic);
            let start = Instant::now();
            loop {
                match UdsConnection::connect(&path, max) {
                    Ok(c) => return Ok(Some(c.receiver)),
                    Err(e) if start.elapsed() > Duration::from_secs(30) => return Err(e.into()),
                    Err(_) if shutdown::requested() => return Ok(None),
                    Err(_) => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        };
        let Some(left) = connect(&topics::CAMERA_LEFT)? else { return Ok(None) };
        let Some(depth) = connect(&topics::CAMERA_DEPTH)? else { return Ok(None) };
        tracing::info!(dir = %dir.display(), "camera frames over Unix sockets (copying)");
        let depth = UdsFrameJoin::new(depth, topics::CAMERA_DEPTH.name);
        Ok(Some(Self { left, depth, dir: dir.to_path_buf() }))
    }
}

impl CameraFrame for UdsImage<'_> {
    fn header(&self) -> &ImageHeader {
        UdsImage::header(self)
    }
    fn pixels(&self) -> &[u8] {
        UdsImage::pixels(self)
    }
}

impl DepthMap for UdsImage<'_> {
    fn values(&self) -> Option<(&[f32], (usize, usize))> {
        self.depth().map(|v| (v, size(UdsImage::header(self))))
    }
}

impl CameraSource for UdsCamera {
    type Frame<'a> = UdsImage<'a>;
    type Join = UdsFrameJoin;

    /// While it waits for the frame it also drains the depth socket: the producer writes a map
    /// whole before the next frame, and a map larger than the socket's buffer would otherwise hold
    /// both ends (it blocked on the map, this on the frame).
    fn next(
        &mut self,
        pacer: &FramePacer,
    ) -> Result<Option<(UdsImage<'_>, &mut UdsFrameJoin)>, LoopError> {
        let Self { left, depth, .. } = self;
        let mut got = false;
        if let Some((start, end)) = pacer.window() {
            if monotonic_ns() < start {
                got = poll_both(left, depth, start)?;
            }
            while !got && monotonic_ns() < end {
                depth.pump()?;
                got = left.receive()?.is_some();
                std::hint::spin_loop();
            }
        }
        if !got {
            let wait = u64::try_from(FRAME_WAIT.as_nanos()).unwrap_or(u64::MAX);
            got = poll_both(left, depth, monotonic_ns().saturating_add(wait))?;
        }
        let frame = if got { left.last() } else { None };
        match frame {
            Some(f) => Ok(Some((UdsImage::parse(f, topics::CAMERA_LEFT.name)?, depth))),
            None => Ok(None),
        }
    }

    /// The sockets lose nothing: a stream delivers every frame.
    fn dropped(&self) -> u64 {
        0
    }

    /// The producer went away (ended, restarted, or dropped this consumer after a stall):
    /// connect again, as a shared-memory subscriber would simply wait.
    fn recover(&mut self, error: &LoopError) -> Result<bool, LoopError> {
        let LoopError::Ipc(e @ IpcError::Io { .. }) = error else { return Ok(false) };
        tracing::warn!(error = %error_chain(e), "camera sockets lost; reconnecting");
        if let Some(camera) = UdsCamera::connect(&self.dir.clone())? {
            *self = camera;
        }
        Ok(true)
    }
}

/// Sleeps in `poll(2)` on both sockets until a whole frame is in on `left` or `until` (ns)
/// passes, draining `depth` whenever it has bytes. Returns whether the frame is in.
fn poll_both(
    left: &mut UdsReceiver,
    depth: &mut UdsFrameJoin,
    until: u64,
) -> Result<bool, LoopError> {
    loop {
        depth.pump()?;
        if left.receive()?.is_some() {
            return Ok(true);
        }
        let now = monotonic_ns();
        if now >= until {
            return Ok(false);
        }
        let mut fds = [
            libc::pollfd { fd: left.as_raw_fd(), events: libc::POLLIN, revents: 0 },
            libc::pollfd { fd: depth.as_raw_fd(), events: libc::POLLIN, revents: 0 },
        ];
        // Rounded up, so a wait shorter than a millisecond still sleeps instead of spinning.
        let ms =
            libc::c_int::try_from((until - now).div_ceil(1_000_000)).unwrap_or(libc::c_int::MAX);
        // SAFETY: two valid pollfds for sockets this process owns; poll only writes `revents`.
        if unsafe { libc::poll(fds.as_mut_ptr(), 2, ms) } < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(IpcError::Io {
                    context: "uds: poll the camera sockets".into(),
                    source: e,
                }
                .into());
            }
            if shutdown::requested() {
                return Ok(false);
            }
        }
    }
}

/// The depth join over the copying transport: a stream
/// socket delivers every map in order, so the map of frame N is the first one whose frame is ≥ N.
/// A map read for a later frame stays in the receiver's buffer for that frame's turn.
pub struct UdsFrameJoin {
    receiver: UdsReceiver,
    topic: &'static str,
}

impl UdsFrameJoin {
    /// Joins on `receiver`, which carries images of `topic` (named in errors).
    pub fn new(receiver: UdsReceiver, topic: &'static str) -> Self {
        Self { receiver, topic }
    }

    /// Drains what has arrived without waiting, keeping the newest map for its frame's turn: the
    /// consumer calls it while it waits for the next frame, so a producer blocked writing a map
    /// into a full socket can finish it and send the frame after.
    pub fn pump(&mut self) -> Result<(), IpcError> {
        self.receiver.pump()
    }

    /// The socket's descriptor, for a `poll(2)` beside the frames' socket.
    pub fn as_raw_fd(&self) -> std::os::fd::RawFd {
        self.receiver.as_raw_fd()
    }

    /// The image of camera frame `frame`, waiting at most `wait` for it to arrive.
    pub fn take(
        &mut self,
        frame: u64,
        wait: Duration,
    ) -> Result<Result<UdsImage<'_>, Missing>, IpcError> {
        let deadline = Instant::now() + wait;
        loop {
            let held = self.receiver.last().map(|f| f.header.source_frame().map(|(seq, _)| seq));
            match held {
                Some(Some(seq)) if seq == frame => break,
                Some(Some(later)) if later > frame => return Ok(Err(Missing::Skipped { later })),
                // Nothing held, an older frame's map, or one that names no frame: read on.
                _ => {}
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if self.receiver.wait(left)?.is_none() {
                return Ok(Err(Missing::Timeout));
            }
        }
        match self.receiver.last() {
            Some(f) => UdsImage::parse(f, self.topic).map(Ok),
            None => Ok(Err(Missing::Timeout)),
        }
    }
}

impl DepthJoin for UdsFrameJoin {
    type Map<'a> = UdsImage<'a>;
    fn take(
        &mut self,
        frame: u64,
        wait: Duration,
    ) -> Result<Result<UdsImage<'_>, Missing>, IpcError> {
        UdsFrameJoin::take(self, frame, wait)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_schemas::{Header, ImageEncoding};

    #[test]
    fn depth_is_joined_to_its_frame_through_a_unix_socket() {
        let (mut tx, rx) = UdsConnection::pair(64 + 4 * 4 * 4).unwrap();
        let mut send = |frame: u64, value: f32| {
            let mut header = Header::default();
            header.derive_from_frame(&Header {
                seq: frame,
                stamp_ns: frame * 10,
                ..Default::default()
            });
            let image = ms3l_schemas::ImageHeader::packed(header, 4, 4, ImageEncoding::Depth32F);
            tx.sender.send_image(image, bytemuck::cast_slice(&[value; 16])).unwrap();
        };
        let mut join = UdsFrameJoin::new(rx.receiver, "camera/depth");
        let mut depth = |frame: u64, wait: Duration| {
            join.take(frame, wait).unwrap().map(|image| image.depth().unwrap()[0])
        };
        send(1, 1.0);
        assert_eq!(depth(1, Duration::from_millis(100)), Ok(1.0));
        // Two queued: each found in turn.
        send(2, 2.0);
        send(3, 3.0);
        assert_eq!(depth(2, Duration::ZERO), Ok(2.0));
        assert_eq!(depth(3, Duration::ZERO), Ok(3.0));
        let start = Instant::now();
        assert_eq!(depth(4, Duration::from_millis(30)), Err(Missing::Timeout));
        assert!(start.elapsed() >= Duration::from_millis(25));
        // An older map is passed over; a later one proves frame 5's lost and waits for its turn.
        send(4, 4.0);
        send(6, 6.0);
        assert_eq!(depth(5, Duration::from_secs(5)), Err(Missing::Skipped { later: 6 }));
        assert_eq!(depth(6, Duration::ZERO), Ok(6.0));
    }
}
