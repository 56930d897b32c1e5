//! Where the simulator's camera frames go: [`CameraOut`], chosen once at start-up — shared memory
//! ([`ShmCameraOut`], what the robot's camera driver does) or the copying baseline of the latency
//! benchmark ([`CopyingCamera`], Unix sockets).

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use ms3l_ipc::topics::{self, ImageLimits};
use ms3l_ipc::uds::{self, UdsListener, UdsSender};
use ms3l_ipc::{ImagePublisher, Ipc, monotonic_ns};
use ms3l_runtime::logging::error_chain;
use ms3l_schemas::{Header, ImageEncoding, ImageHeader};
use ms3l_sim::Sim;

/// Renders a frame and its depth map and sends both.
pub trait CameraOut {
    /// Renders, stamps when rendering ends (the moment a camera would deliver the frame), and
    /// sends the frame then its depth map; returns the frame's header and the render time (ns).
    fn publish(&mut self, sim: &mut Sim, born: Header) -> Result<(Header, u64)>;
    /// Hands the last samples to subscribers that joined since (nothing to do for sockets).
    fn update_connections(&self) -> Result<()> {
        Ok(())
    }
}

/// Shared memory: rendered in place into loaned samples.
pub struct ShmCameraOut {
    left: ImagePublisher,
    depth: ImagePublisher,
}

impl ShmCameraOut {
    /// Publishers of `camera/left` and `camera/depth` sized for `limits`.
    pub fn new(ipc: &Ipc, limits: ImageLimits) -> Result<Self> {
        Ok(Self {
            left: ipc.image_publisher(
                topics::CAMERA_LEFT,
                limits.max_payload_bytes(&topics::CAMERA_LEFT),
            )?,
            depth: ipc.image_publisher(
                topics::CAMERA_DEPTH,
                limits.max_payload_bytes(&topics::CAMERA_DEPTH),
            )?,
        })
    }
}

impl CameraOut for ShmCameraOut {
    fn publish(&mut self, sim: &mut Sim, born: Header) -> Result<(Header, u64)> {
        let cam = *sim.camera();
        let mut left = self.left.loan(born, cam.width, cam.height, ImageEncoding::Rgb8)?;
        let mut depth = self.depth.loan(born, cam.width, cam.height, ImageEncoding::Depth32F)?;
        let render_start = monotonic_ns();
        sim.render(left.pixels_mut(), depth.depth_mut())?;
        let rendered = monotonic_ns();
        left.header_mut().header.stamp_ns = rendered;
        let frame = left.send()?.header;
        depth.header_mut().header.derive_from_frame(&frame);
        depth.send()?;
        Ok((frame, rendered.saturating_sub(render_start)))
    }

    fn update_connections(&self) -> Result<()> {
        self.left.update_connections()?;
        self.depth.update_connections()?;
        Ok(())
    }
}

/// Frames rendered into buffers of the simulator's own and written into Unix sockets.
pub struct CopyingCamera {
    left: SocketOut,
    depth: SocketOut,
    rgb: Vec<u8>,
    depth_map: Vec<f32>,
    /// The next frame's number (kept across consumers, as a topic's publisher keeps its count).
    seq: u64,
}

/// How long a frame's send may wait for a socket consumer that does not read.
const SOCKET_SEND_TIMEOUT: Duration = Duration::from_millis(500);

/// One socket with at most one consumer.
struct SocketOut {
    listener: UdsListener,
    peer: Option<UdsSender>,
    topic: &'static str,
}

impl SocketOut {
    fn bind(dir: &Path, topic: &'static str) -> Result<Self> {
        let path = uds::socket_path(dir, topic)?;
        Ok(Self { listener: UdsListener::bind(&path)?, peer: None, topic })
    }

    /// Sends `image` to the consumer, taking one that connected since; a consumer that went away
    /// is dropped (the next one may connect).
    fn send(&mut self, image: ImageHeader, bytes: &[u8]) -> Result<()> {
        if self.peer.is_none()
            && let Some(c) = self.listener.accept(Duration::ZERO, 0)?
        {
            tracing::info!(topic = self.topic, "socket consumer connected");
            let mut sender = c.sender;
            // A consumer that stops reading must not stop the world: past this it is dropped.
            sender.set_send_timeout(Some(SOCKET_SEND_TIMEOUT))?;
            self.peer = Some(sender);
        }
        if let Some(peer) = &mut self.peer {
            peer.set_next_seq(image.header.seq);
            if let Err(e) = peer.send_image(image, bytes) {
                tracing::warn!(topic = self.topic, error = %error_chain(&e), "socket consumer gone");
                self.peer = None;
            }
        }
        Ok(())
    }
}

impl CopyingCamera {
    /// Binds the two sockets in `dir` (created if missing) for frames of `width`×`height`.
    pub fn new(dir: &Path, width: u32, height: u32) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
        let pixels = width as usize * height as usize;
        Ok(Self {
            left: SocketOut::bind(dir, topics::CAMERA_LEFT.name)?,
            depth: SocketOut::bind(dir, topics::CAMERA_DEPTH.name)?,
            rgb: vec![0; pixels * 3],
            depth_map: vec![0.0; pixels],
            seq: 0,
        })
    }
}

impl CameraOut for CopyingCamera {
    fn publish(&mut self, sim: &mut Sim, born: Header) -> Result<(Header, u64)> {
        let cam = *sim.camera();
        let render_start = monotonic_ns();
        sim.render(&mut self.rgb, &mut self.depth_map)?;
        let mut frame = Header { stamp_ns: monotonic_ns(), seq: self.seq, ..born };
        self.seq += 1;
        let left = ImageHeader::packed(frame, cam.width, cam.height, ImageEncoding::Rgb8);
        self.left.send(left, &self.rgb)?;
        frame = left.header;
        let mut depth = born;
        depth.seq = frame.seq;
        depth.derive_from_frame(&frame);
        let map = ImageHeader::packed(depth, cam.width, cam.height, ImageEncoding::Depth32F);
        self.depth.send(map, bytemuck::cast_slice(&self.depth_map))?;
        Ok((frame, frame.stamp_ns.saturating_sub(render_start)))
    }
}
