//! Image topics: frames written once by their producer into loaned shared memory and read in
//! place by every subscriber. Payloads are slices of 64-byte cache lines, so every frame starts
//! aligned (a depth map reads as `&[f32]` in place). The node that creates these ports is
//! `pubsub::Ipc` (`image_publisher`, `image_subscriber`).

use std::cell::{Cell, RefCell};
use std::mem::MaybeUninit;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::header::publish_subscribe::Header as IoxHeader;
use ms3l_schemas::{Header, ImageEncoding, ImageHeader};

use crate::IpcError;
use crate::port::{SeqGaps, Svc, drain_listener, port_err, wait_on};
use crate::topics::{Delivery, TopicSpec};

/// Image payloads start on a cache line, so a depth map can be read as `&[f32]` in place and SIMD
/// code gets aligned rows.
pub(crate) const IMAGE_ALIGNMENT: usize = 64;

/// The element of an image payload: one cache line, so every frame starts 64-byte aligned. Not
/// `[u8]` with `payload_alignment(64)`: iceoryx2 0.10 pads every *element* of a slice to the
/// payload alignment, which reserves 64 bytes of shared memory per pixel byte.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable, ZeroCopySend)]
#[type_name("ms3l::CacheLine")]
#[repr(C)]
#[repr(align(64))]
pub(crate) struct CacheLine([u8; IMAGE_ALIGNMENT]);

/// Cache lines a frame of `bytes` occupies.
pub(crate) const fn cache_lines(bytes: usize) -> usize {
    bytes.div_ceil(IMAGE_ALIGNMENT)
}

/// Publisher of images: the producer writes pixels straight into shared memory.
pub struct ImagePublisher {
    pub(crate) inner: IoxPublisher<Svc, [CacheLine], ImageHeader>,
    pub(crate) notifier: Notifier<Svc>,
    pub(crate) spec: TopicSpec,
    pub(crate) seq: Cell<u64>,
    pub(crate) max_bytes: usize,
}

impl ImagePublisher {
    /// Loans a frame of `width`×`height` in `encoding` (tightly packed). Write the pixels into
    /// `ImageLoan::pixels_mut`, then `send` it.
    pub fn loan(
        &self,
        header: Header,
        width: u32,
        height: u32,
        encoding: ImageEncoding,
    ) -> Result<ImageLoan<'_>, IpcError> {
        let image = ImageHeader::packed(header, width, height, encoding);
        let bytes = image.payload_bytes();
        if bytes > self.max_bytes {
            return Err(IpcError::Refused {
                topic: self.spec.name.into(),
                op: "loan",
                reason: format!(
                    "{width}×{height} {} frame needs {bytes} B, publisher max is {} B",
                    encoding.name(),
                    self.max_bytes
                ),
            });
        }
        let sample = self
            .inner
            .loan_slice_uninit(cache_lines(bytes))
            .map_err(|e| port_err(&self.spec, "loan", e))?;
        Ok(ImageLoan { sample, image, bytes, publisher: self })
    }

    /// Connects to subscribers that appeared since the last send and delivers the topic's history
    /// to them, then wakes them: a publisher that is waiting (the lockstep simulator, waiting for
    /// the command of a frame nobody has yet) calls this so late subscribers get that frame.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.inner
            .update_connections()
            .map_err(|e| port_err(&self.spec, "update connections", e))?;
        self.notifier.notify().map(|_| ()).map_err(|e| port_err(&self.spec, "notify", e))
    }

    /// Largest frame this publisher can loan (bytes), fixed at creation.
    pub fn max_bytes(&self) -> usize {
        self.max_bytes
    }

    /// The topic this port is on.
    pub fn topic(&self) -> &TopicSpec {
        &self.spec
    }
}

/// A frame loaned from shared memory, not yet sent.
pub struct ImageLoan<'a> {
    sample: SampleMutUninit<Svc, [MaybeUninit<CacheLine>], ImageHeader>,
    image: ImageHeader,
    /// The frame's size as loaned (the slot holds at least this many bytes).
    bytes: usize,
    publisher: &'a ImagePublisher,
}

impl ImageLoan<'_> {
    /// The frame's bytes in shared memory, `stride_bytes` per row.
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        let slot = self.sample.payload_mut();
        debug_assert!(slot.len() * IMAGE_ALIGNMENT >= self.bytes);
        // SAFETY: the slot spans `cache_lines(bytes)` cache lines, so at least `bytes` bytes, of
        // shared-memory pages that always hold initialised bytes (zero-filled by the kernel or
        // left by an earlier frame); `u8` has no invalid values. Exposing it as `&mut [u8]` lets
        // producers write in place instead of through a copy.
        unsafe { std::slice::from_raw_parts_mut(slot.as_mut_ptr().cast::<u8>(), self.bytes) }
    }

    /// The frame as f32 (depth maps). Length is `bytes / 4`.
    pub fn depth_mut(&mut self) -> &mut [f32] {
        bytemuck::cast_slice_mut(self.pixels_mut())
    }

    /// The header that will be sent (its `seq` is assigned on `send`).
    pub fn header_mut(&mut self) -> &mut ImageHeader {
        &mut self.image
    }

    /// Stamps the frame's sequence number, sends it and wakes the subscribers.
    pub fn send(mut self) -> Result<ImageHeader, IpcError> {
        let publisher = self.publisher;
        self.image.header.seq = publisher.seq.get();
        *self.sample.user_header_mut() = self.image;
        // SAFETY: see `pixels_mut`; every byte of the slice is initialised memory.
        let sample = unsafe { self.sample.assume_init() };
        sample.send().map_err(|e| port_err(&publisher.spec, "send", e))?;
        publisher.seq.set(self.image.header.seq + 1);
        publisher.notifier.notify().map_err(|e| port_err(&publisher.spec, "notify", e))?;
        Ok(self.image)
    }
}

/// Subscriber of images; frames are read in place.
pub struct ImageSubscriber {
    pub(crate) inner: IoxSubscriber<Svc, [CacheLine], ImageHeader>,
    pub(crate) listener: Listener<Svc>,
    pub(crate) spec: TopicSpec,
    pub(crate) delivery: Delivery,
    // Interior mutability so a subscriber can be drained while a WaitSet guard borrows its listener.
    pub(crate) gaps: RefCell<SeqGaps>,
}

/// A received frame, still in shared memory; dropping it returns the memory to the publisher.
pub struct ImageSample {
    sample: Sample<Svc, [CacheLine], ImageHeader>,
    encoding: ImageEncoding,
}

impl ImageSample {
    /// The frame's header: stamps, sequence number, size and encoding.
    pub fn header(&self) -> &ImageHeader {
        self.sample.user_header()
    }

    /// The pixel encoding (already validated against the payload).
    pub fn encoding(&self) -> ImageEncoding {
        self.encoding
    }

    /// The frame's bytes (`height` rows of `stride_bytes`).
    pub fn pixels(&self) -> &[u8] {
        // `receive` validated that the header's size fits the payload.
        &bytemuck::cast_slice::<CacheLine, u8>(self.sample.payload())
            [..self.header().payload_bytes()]
    }

    /// The depth map in metres (NaN = invalid), if this is a `Depth32F` frame.
    pub fn depth(&self) -> Option<&[f32]> {
        (self.encoding == ImageEncoding::Depth32F).then(|| bytemuck::cast_slice(self.pixels()))
    }

    /// The iceoryx2 header (publisher id, for diagnostics).
    pub fn transport_header(&self) -> &IoxHeader {
        self.sample.header()
    }
}

impl ImageSubscriber {
    /// The next frame (`Buffered`) or the newest (`LatestWins`), without waiting. A frame whose
    /// header does not describe its payload is an error naming the topic and sequence number.
    pub fn receive(&self) -> Result<Option<ImageSample>, IpcError> {
        let mut newest = None;
        while let Some(sample) =
            self.inner.receive().map_err(|e| port_err(&self.spec, "receive", e))?
        {
            self.gaps
                .borrow_mut()
                .observe(sample.header().publisher_id(), sample.user_header().header.seq);
            let header = *sample.user_header();
            let encoding =
                header.validate(size_of_val(sample.payload())).map_err(|e| IpcError::BadFrame {
                    topic: self.spec.name.into(),
                    seq: header.header.seq,
                    source: e,
                })?;
            newest = Some(ImageSample { sample, encoding });
            if self.delivery != Delivery::LatestWins {
                break;
            }
        }
        Ok(newest)
    }

    /// Waits up to `timeout` for a frame, sleeping on the topic's event.
    pub fn wait(&self, timeout: Duration) -> Result<Option<ImageSample>, IpcError> {
        wait_on(&self.listener, &self.spec, timeout, || self.receive())
    }

    /// Clears pending wake-ups; call from a WaitSet callback before draining with `receive`.
    pub fn drain_events(&self) -> Result<(), IpcError> {
        drain_listener(&self.listener, &self.spec)
    }

    /// The event port to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }

    /// Frames published while this subscriber was connected that it never received.
    pub fn dropped(&self) -> u64 {
        self.gaps.borrow().dropped
    }

    /// The topic this port is on.
    pub fn topic(&self) -> &TopicSpec {
        &self.spec
    }
}
