//! The copying baseline: frames over a Unix stream socket.
//!
//! A frame is a [`Header`] plus a payload of bytes, the same shape as a sample on an iceoryx2
//! topic, but the payload lies in the sender's memory: the sender writes it into the socket and the
//! receiver reads every byte into a buffer of its own. Latency harnesses measure the zero-copy
//! topics against this (`ms3l bench ipc`).
//!
//! ```no_run
//! # use ms3l_ipc::uds::{UdsConnection, UdsListener};
//! # use std::time::Duration;
//! # fn main() -> Result<(), ms3l_ipc::IpcError> {
//! let listener = UdsListener::bind("/tmp/frames.sock")?;              // process A
//! let mut b = UdsConnection::connect("/tmp/frames.sock", 1 << 20)?;    // process B
//! let mut a = listener.accept(Duration::from_secs(1), 1 << 20)?.expect("B connected");
//! a.sender.send(Default::default(), &[1, 2, 3])?;                     // seq assigned, bytes copied
//! let frame = b.receiver.wait(Duration::from_secs(1))?.expect("a frame");  // sleeps until it is in
//! assert_eq!(frame.payload, &[1, 2, 3]);
//! # Ok(()) }
//! ```
//!
//! Wire format (one host, native byte order): the header's bytes, the payload length as a `u64`,
//! the payload. Wake-up styles: [`UdsReceiver::wait`] sleeps in the kernel (a blocking read, the
//! counterpart of an iceoryx2 event), [`UdsReceiver::receive`] never sleeps (the counterpart of
//! busy-polling a subscriber); [`UdsSender::send`] sleeps while the socket buffer is full,
//! [`UdsSender::send_spinning`] spins. Both styles work on the same connection at any time: the
//! socket stays in blocking mode and the non-blocking calls pass `MSG_DONTWAIT`.
//!
//! After an error (peer gone, a frame larger than the receiver's maximum) the byte stream is out
//! of step; drop the connection.

use std::io::{self, ErrorKind, IoSlice};
use std::os::fd::{AsRawFd, RawFd};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ms3l_schemas::{Header, ImageEncoding, ImageHeader};

use crate::IpcError;

/// Bytes in front of every payload on the wire: the [`Header`] and the payload length (`u64`).
pub const FRAME_PREFIX_BYTES: usize = size_of::<Header>() + size_of::<u64>();

fn io_err(context: impl Into<String>, source: io::Error) -> IpcError {
    IpcError::Io { context: context.into(), source }
}

/// A socket file that peers connect to; the file is removed when the listener is dropped.
#[derive(Debug)]
pub struct UdsListener {
    inner: UnixListener,
    path: PathBuf,
}

impl UdsListener {
    /// Listens on `path`, replacing a stale socket file left there.
    pub fn bind(path: impl AsRef<Path>) -> Result<Self, IpcError> {
        let path = path.as_ref().to_path_buf();
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == ErrorKind::NotFound => {}
            Err(e) => return Err(io_err(format!("uds: remove stale {}", path.display()), e)),
        }
        let inner = UnixListener::bind(&path)
            .map_err(|e| io_err(format!("uds: bind {}", path.display()), e))?;
        inner.set_nonblocking(true).map_err(|e| io_err("uds: listener mode", e))?;
        Ok(Self { inner, path })
    }

    /// The socket file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Waits up to `timeout` for one peer to connect, sleeping in `poll(2)` on the listening
    /// socket. Frames it receives may carry up to `max_payload` bytes.
    pub fn accept(
        &self,
        timeout: Duration,
        max_payload: usize,
    ) -> Result<Option<UdsConnection>, IpcError> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.inner.accept() {
                Ok((stream, _)) => {
                    stream.set_nonblocking(false).map_err(|e| io_err("uds: socket mode", e))?;
                    return UdsConnection::from_stream(stream, max_payload).map(Some);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Ok(None);
                    }
                    let mut fd = libc::pollfd {
                        fd: self.inner.as_raw_fd(),
                        events: libc::POLLIN,
                        revents: 0,
                    };
                    let ms =
                        libc::c_int::try_from(left.as_millis().max(1)).unwrap_or(libc::c_int::MAX);
                    // SAFETY: one valid pollfd for the listener we own; poll only writes `revents`.
                    if unsafe { libc::poll(&mut fd, 1, ms) } < 0 {
                        let e = io::Error::last_os_error();
                        if e.kind() != ErrorKind::Interrupted {
                            return Err(io_err("uds: poll", e));
                        }
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(io_err("uds: accept", e)),
            }
        }
    }
}

impl Drop for UdsListener {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Both directions of one connected socket.
#[derive(Debug)]
pub struct UdsConnection {
    /// Frames to the peer.
    pub sender: UdsSender,
    /// Frames from the peer, copied into a buffer of `max_payload` bytes.
    pub receiver: UdsReceiver,
}

impl UdsConnection {
    /// Connects to a [`UdsListener`] at `path`. Frames it receives may carry up to `max_payload`
    /// bytes.
    pub fn connect(path: impl AsRef<Path>, max_payload: usize) -> Result<Self, IpcError> {
        let path = path.as_ref();
        let stream = UnixStream::connect(path)
            .map_err(|e| io_err(format!("uds: connect {}", path.display()), e))?;
        Self::from_stream(stream, max_payload)
    }

    /// Two connected ends in this process (threads, tests).
    pub fn pair(max_payload: usize) -> Result<(Self, Self), IpcError> {
        let (a, b) = UnixStream::pair().map_err(|e| io_err("uds: socketpair", e))?;
        Ok((Self::from_stream(a, max_payload)?, Self::from_stream(b, max_payload)?))
    }

    fn from_stream(stream: UnixStream, max_payload: usize) -> Result<Self, IpcError> {
        let reader = stream.try_clone().map_err(|e| io_err("uds: duplicate socket", e))?;
        Ok(Self {
            sender: UdsSender { stream, seq: 0, send_timeout: None },
            receiver: UdsReceiver::new(reader, max_payload),
        })
    }
}

/// Sends frames; numbers them like a [`Publisher`](crate::Publisher) does (`seq` +1 per frame).
#[derive(Debug)]
pub struct UdsSender {
    stream: UnixStream,
    seq: u64,
    /// `SO_SNDTIMEO`: how long a sleeping send may wait for the peer to read.
    send_timeout: Option<Duration>,
}

impl UdsSender {
    /// Sends `header` (its `seq` is assigned here) and `payload`, sleeping while the socket
    /// buffer is full; returns the header as sent. Blocks for as long as the peer does not read.
    pub fn send(&mut self, header: Header, payload: &[u8]) -> Result<Header, IpcError> {
        self.send_with(header, [payload, &[]], Wait::Sleep)
    }

    /// Sends an image frame: `image` (its `header.seq` is assigned here) and its pixel bytes,
    /// which must be at least `image.payload_bytes()` long. On the wire the payload is the
    /// [`ImageHeader`] followed by the pixels; read it back with [`UdsImage::parse`]. Sleeps while
    /// the socket buffer is full, like [`UdsSender::send`].
    pub fn send_image(
        &mut self,
        mut image: ImageHeader,
        pixels: &[u8],
    ) -> Result<ImageHeader, IpcError> {
        let pixels = pixels.get(..image.payload_bytes()).ok_or_else(|| {
            let why = format!(
                "{}×{} image needs {} B, {} B given",
                image.width,
                image.height,
                image.payload_bytes(),
                pixels.len()
            );
            io_err("uds: send image", io::Error::new(ErrorKind::InvalidInput, why))
        })?;
        image.header.seq = self.seq;
        image.header =
            self.send_with(image.header, [bytemuck::bytes_of(&image), pixels], Wait::Sleep)?;
        Ok(image)
    }

    /// The `seq` the next frame gets. A producer that accepts a new peer continues its own count
    /// ([`UdsSender::set_next_seq`]), so a reconnected consumer sees the same numbering.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Numbers the next frame `seq` (and the ones after it from there).
    pub fn set_next_seq(&mut self, seq: u64) {
        self.seq = seq;
    }

    /// Bounds how long a sleeping send ([`UdsSender::send`], [`UdsSender::send_image`]) waits for
    /// the peer to read: past it the send fails with `TimedOut`, and since part of the frame may
    /// be written, the connection is out of step (drop it). `None` waits for as long as it takes.
    pub fn set_send_timeout(&mut self, timeout: Option<Duration>) -> Result<(), IpcError> {
        self.stream.set_write_timeout(timeout).map_err(|e| io_err("uds: set send timeout", e))?;
        self.send_timeout = timeout;
        Ok(())
    }

    /// Like [`UdsSender::send`], but never sleeps: spins while the socket buffer is full (the
    /// busy-poll style).
    pub fn send_spinning(&mut self, header: Header, payload: &[u8]) -> Result<Header, IpcError> {
        self.send_with(header, [payload, &[]], Wait::Spin)
    }

    /// Sends one frame whose payload is `payload[0]` then `payload[1]` (one `sendmsg`, no copy
    /// into a staging buffer).
    fn send_with(
        &mut self,
        mut header: Header,
        payload: [&[u8]; 2],
        wait: Wait,
    ) -> Result<Header, IpcError> {
        header.seq = self.seq;
        let len = payload[0].len() + payload[1].len();
        let mut prefix = [0u8; FRAME_PREFIX_BYTES];
        prefix[..size_of::<Header>()].copy_from_slice(bytemuck::bytes_of(&header));
        prefix[size_of::<Header>()..].copy_from_slice(&(len as u64).to_ne_bytes());
        let mut parts = [IoSlice::new(&prefix), IoSlice::new(payload[0]), IoSlice::new(payload[1])];
        let mut parts = &mut parts[..];
        while !parts.is_empty() {
            match send_vectored(self.stream.as_raw_fd(), parts, wait) {
                Ok(0) => {
                    return Err(io_err("uds: send", io::Error::from(ErrorKind::WriteZero)));
                }
                Ok(n) => IoSlice::advance_slices(&mut parts, n),
                // A sleeping send with a timeout: SO_SNDTIMEO passed with the peer not reading.
                Err(e) if e.kind() == ErrorKind::WouldBlock && wait == Wait::Sleep => {
                    let why = format!("the peer read nothing for {:?}", self.send_timeout);
                    return Err(io_err("uds: send", io::Error::new(ErrorKind::TimedOut, why)));
                }
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
                Err(e) => return Err(io_err("uds: send", e)),
            }
        }
        self.seq += 1;
        Ok(header)
    }
}

/// How a call behaves when the socket is not ready.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wait {
    /// Block in the kernel.
    Sleep,
    /// Return `WouldBlock` at once (`MSG_DONTWAIT`).
    Spin,
}

impl Wait {
    fn flags(self) -> libc::c_int {
        match self {
            Wait::Sleep => 0,
            Wait::Spin => libc::MSG_DONTWAIT,
        }
    }
}

/// `sendmsg(2)` of `parts`; never raises SIGPIPE (a gone peer is an `EPIPE` error).
fn send_vectored(fd: RawFd, parts: &[IoSlice<'_>], wait: Wait) -> io::Result<usize> {
    // SAFETY: a zeroed msghdr is valid (no name, no control data); `IoSlice` is guaranteed to be
    // ABI-compatible with `iovec`, and `parts` outlives the call, which only reads it.
    let sent = unsafe {
        let mut msg: libc::msghdr = std::mem::zeroed();
        msg.msg_iov = parts.as_ptr() as *mut libc::iovec;
        msg.msg_iovlen = parts.len() as _;
        libc::sendmsg(fd, &msg, wait.flags() | libc::MSG_NOSIGNAL)
    };
    if sent < 0 { Err(io::Error::last_os_error()) } else { Ok(sent as usize) }
}

/// `recv(2)` into `buf`.
fn recv(fd: RawFd, buf: &mut [u8], wait: Wait) -> io::Result<usize> {
    // SAFETY: `buf` is valid for writes of `buf.len()` bytes for the duration of the call.
    let got = unsafe { libc::recv(fd, buf.as_mut_ptr().cast(), buf.len(), wait.flags()) };
    if got < 0 { Err(io::Error::last_os_error()) } else { Ok(got as usize) }
}

/// A received frame; its payload lies in the receiver's buffer until the next receive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UdsFrame<'a> {
    /// The header as the sender sent it (with the sender's `seq`).
    pub header: Header,
    /// The payload, copied out of the socket.
    pub payload: &'a [u8],
}

/// Receives frames into a buffer of its own. A frame that arrives in pieces is assembled across
/// calls: a call that returns `None` keeps what it read so far.
#[derive(Debug)]
pub struct UdsReceiver {
    stream: UnixStream,
    prefix: [u8; FRAME_PREFIX_BYTES],
    /// The payload buffer, in `u64`s so a payload starts 8-byte aligned (an image's pixels, after
    /// its 64-byte [`ImageHeader`], can be read as `f32` in place). It grows to the largest frame
    /// seen (allocating only when a frame is larger than every one before).
    buf: Vec<u64>,
    /// Largest payload accepted (bytes).
    max_payload: usize,
    /// Bytes of the current frame read so far, prefix included.
    got: usize,
    /// Payload length of the current frame, once its prefix is in.
    len: Option<usize>,
    /// The last whole frame (header, payload length) while its bytes are still in `buf`.
    last: Option<(Header, usize)>,
    /// The `SO_RCVTIMEO` last set, so a steady timeout costs no system call.
    read_timeout: Option<Duration>,
}

impl UdsReceiver {
    fn new(stream: UnixStream, max_payload: usize) -> Self {
        Self {
            stream,
            prefix: [0; FRAME_PREFIX_BYTES],
            buf: Vec::new(),
            max_payload,
            got: 0,
            len: None,
            last: None,
            read_timeout: None,
        }
    }

    /// Largest payload this receiver accepts (bytes); a larger frame is an error.
    pub fn max_payload(&self) -> usize {
        self.max_payload
    }

    /// Reads whatever has arrived without sleeping, keeping only the newest whole frame (for
    /// [`UdsReceiver::last`]): a consumer that is not ready for this stream's frames still drains
    /// it, so a producer blocked on a full socket buffer can go on to its other streams.
    pub fn pump(&mut self) -> Result<(), IpcError> {
        while self.read(Wait::Spin)?.is_some() {}
        Ok(())
    }

    /// The socket's descriptor, for a `poll(2)` over several receivers.
    pub fn as_raw_fd(&self) -> RawFd {
        self.stream.as_raw_fd()
    }

    /// Sleeps in the kernel until a whole frame is in; returns `None` when no byte arrived for
    /// `timeout` (a zero timeout only takes what is there, like [`UdsReceiver::receive`]).
    pub fn wait(&mut self, timeout: Duration) -> Result<Option<UdsFrame<'_>>, IpcError> {
        if timeout.is_zero() {
            return self.receive();
        }
        if self.read_timeout != Some(timeout) {
            self.stream
                .set_read_timeout(Some(timeout))
                .map_err(|e| io_err("uds: set read timeout", e))?;
            self.read_timeout = Some(timeout);
        }
        self.read(Wait::Sleep)
    }

    /// Takes whatever has arrived without sleeping; returns the frame once all of it is in,
    /// `None` until then (call again: the busy-poll style).
    pub fn receive(&mut self) -> Result<Option<UdsFrame<'_>>, IpcError> {
        self.read(Wait::Spin)
    }

    /// The frame the last successful receive returned, again, until the next receive reads a
    /// byte of the frame after it (a consumer that read a frame too early keeps it this way).
    pub fn last(&self) -> Option<UdsFrame<'_>> {
        let (header, len) = self.last?;
        Some(UdsFrame { header, payload: &bytemuck::cast_slice(&self.buf)[..len] })
    }

    fn read(&mut self, wait: Wait) -> Result<Option<UdsFrame<'_>>, IpcError> {
        let fd = self.stream.as_raw_fd();
        loop {
            let target = match self.len {
                None => &mut self.prefix[self.got..],
                Some(len) => {
                    &mut bytemuck::cast_slice_mut(&mut self.buf)[self.got - FRAME_PREFIX_BYTES..len]
                }
            };
            if target.is_empty() {
                // `len` is set here: an empty prefix slice means the prefix was parsed.
                let len = self.len.unwrap_or(0);
                self.got = 0;
                self.len = None;
                let header = bytemuck::pod_read_unaligned(&self.prefix[..size_of::<Header>()]);
                self.last = Some((header, len));
                return Ok(self.last());
            }
            match recv(fd, target, wait) {
                Ok(0) => {
                    let e = io::Error::new(ErrorKind::UnexpectedEof, "the peer closed the socket");
                    return Err(io_err("uds: receive", e));
                }
                Ok(n) => {
                    // The next frame's bytes now overwrite the last one's.
                    self.last = None;
                    self.got += n;
                    if self.len.is_none() && self.got == FRAME_PREFIX_BYTES {
                        let len = self.payload_len()?;
                        let words = len.div_ceil(size_of::<u64>());
                        if self.buf.len() < words {
                            self.buf.resize(words, 0);
                        }
                        self.len = Some(len);
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                // Spin: nothing more now. Sleep: SO_RCVTIMEO passed without a byte.
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(None),
                Err(e) => return Err(io_err("uds: receive", e)),
            }
        }
    }

    fn payload_len(&self) -> Result<usize, IpcError> {
        let mut raw = [0u8; size_of::<u64>()];
        raw.copy_from_slice(&self.prefix[size_of::<Header>()..]);
        let len = u64::from_ne_bytes(raw);
        match usize::try_from(len) {
            Ok(len) if len <= self.max_payload => Ok(len),
            _ => Err(io_err(
                "uds: receive",
                io::Error::new(
                    ErrorKind::InvalidData,
                    format!(
                        "frame of {len} B exceeds the receiver's maximum {} B",
                        self.max_payload
                    ),
                ),
            )),
        }
    }
}

/// An image frame received over a socket ([`UdsSender::send_image`]): its header and its pixels,
/// which lie in the receiver's buffer (copied there out of the socket).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UdsImage<'a> {
    header: ImageHeader,
    data: &'a [u8],
}

// The pixels follow the header in an 8-byte-aligned buffer: f32 depth can be read in place.
const _: () = assert!(size_of::<ImageHeader>().is_multiple_of(size_of::<f32>()));

impl<'a> UdsImage<'a> {
    /// Reads an image out of a received frame of `topic` (named in the error of a malformed one).
    pub fn parse(frame: UdsFrame<'a>, topic: &str) -> Result<Self, IpcError> {
        let bad = |why: String| IpcError::BadFrame {
            topic: topic.into(),
            seq: frame.header.seq,
            source: ms3l_schemas::SchemaError::BadImage(why),
        };
        let split = size_of::<ImageHeader>();
        let Some((head, data)) = frame.payload.split_at_checked(split) else {
            return Err(bad(format!(
                "{} B frame is shorter than an image header",
                frame.payload.len()
            )));
        };
        let mut header: ImageHeader = bytemuck::pod_read_unaligned(head);
        header.header = frame.header;
        header.validate(data.len()).map_err(|source| IpcError::BadFrame {
            topic: topic.into(),
            seq: frame.header.seq,
            source,
        })?;
        Ok(Self { header, data: &data[..header.payload_bytes()] })
    }

    /// The image header (its `header` is the frame's, with the sender's `seq`).
    pub fn header(&self) -> &ImageHeader {
        &self.header
    }

    /// The pixel bytes, `stride_bytes` per row.
    pub fn pixels(&self) -> &'a [u8] {
        self.data
    }

    /// The pixels as f32 (a `Depth32F` image); `None` for another encoding.
    pub fn depth(&self) -> Option<&'a [f32]> {
        if self.header.encoding().ok()? != ImageEncoding::Depth32F {
            return None;
        }
        bytemuck::try_cast_slice(self.data).ok()
    }
}

/// The socket file of `topic` in `dir` (`camera/left` → `DIR/camera_left.sock`); refused when the
/// path does not fit a Unix socket address (107 bytes).
pub fn socket_path(dir: &Path, topic: &str) -> Result<PathBuf, IpcError> {
    let path = dir.join(format!("{}.sock", topic.replace('/', "_")));
    let limit = 107;
    if path.as_os_str().len() > limit {
        let why =
            format!("{} B is longer than a socket path may be ({limit} B)", path.as_os_str().len());
        return Err(io_err(
            format!("uds: socket for {topic} in {}", dir.display()),
            io::Error::new(ErrorKind::InvalidInput, why),
        ));
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use super::*;

    const WAIT: Duration = Duration::from_secs(10);

    fn header(stamp_ns: u64) -> Header {
        Header { stamp_ns, frame_seq: 7, flags: Header::HAS_FRAME, ..Header::default() }
    }

    fn pattern(len: usize, seed: u8) -> Vec<u8> {
        (0..len).map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed)).collect()
    }

    #[test]
    fn frames_arrive_whole_and_numbered() {
        let (mut a, mut b) = UdsConnection::pair(64).unwrap();
        for (i, len) in [0usize, 1, 64].into_iter().enumerate() {
            let sent = a.sender.send(header(100 + i as u64), &pattern(len, i as u8)).unwrap();
            assert_eq!(sent.seq, i as u64);
            let frame = b.receiver.wait(WAIT).unwrap().expect("a frame");
            assert_eq!(frame.header, sent);
            assert_eq!(frame.payload, pattern(len, i as u8));
        }
        // The other direction of the same connection is independent.
        b.sender.send(header(5), b"ack").unwrap();
        let frame = a.receiver.receive().unwrap().expect("already in");
        assert_eq!((frame.header.seq, frame.payload), (0, &b"ack"[..]));
    }

    #[test]
    fn a_frame_larger_than_the_socket_buffer_is_copied_whole() {
        // 2×672×376×3: several socket buffers, so the sender blocks until the reader drains.
        const BYTES: usize = 2 * 672 * 376 * 3;
        let (mut a, mut b) = UdsConnection::pair(BYTES).unwrap();
        let sender = std::thread::spawn(move || {
            a.sender.send(header(1), &pattern(BYTES, 3)).unwrap();
            a.sender.send_spinning(header(2), &pattern(BYTES, 4)).unwrap();
        });
        let frame = b.receiver.wait(WAIT).unwrap().expect("event-style frame");
        assert_eq!(frame.header.stamp_ns, 1);
        assert!(frame.payload == pattern(BYTES, 3));
        let deadline = Instant::now() + WAIT;
        let frame = loop {
            if let Some(f) = b.receiver.receive().unwrap() {
                break f;
            }
            assert!(Instant::now() < deadline, "no poll-style frame");
        };
        assert_eq!((frame.header.stamp_ns, frame.header.seq), (2, 1));
        assert!(frame.payload == pattern(BYTES, 4));
        sender.join().unwrap();
    }

    /// A receiver over one end of a raw socket pair, so a test can write partial frames.
    fn raw_pair(max: usize) -> (UnixStream, UdsReceiver) {
        let (raw, end) = UnixStream::pair().unwrap();
        (raw, UdsReceiver::new(end, max))
    }

    fn wire(header: Header, payload: &[u8]) -> Vec<u8> {
        let mut v = bytemuck::bytes_of(&header).to_vec();
        v.extend_from_slice(&(payload.len() as u64).to_ne_bytes());
        v.extend_from_slice(payload);
        v
    }

    #[test]
    fn a_frame_in_pieces_is_assembled_across_calls() {
        let (mut raw, mut rx) = raw_pair(16);
        let bytes = wire(header(9), b"0123456789");
        assert_eq!(rx.receive().unwrap(), None, "nothing sent yet");
        raw.write_all(&bytes[..10]).unwrap(); // part of the header
        assert_eq!(rx.receive().unwrap(), None);
        raw.write_all(&bytes[10..FRAME_PREFIX_BYTES + 4]).unwrap(); // the rest and 4 bytes
        assert_eq!(rx.receive().unwrap(), None);
        // A sleeping wait that times out keeps the progress, too.
        assert_eq!(rx.wait(Duration::from_millis(5)).unwrap(), None);
        raw.write_all(&bytes[FRAME_PREFIX_BYTES + 4..]).unwrap();
        let frame = rx.wait(WAIT).unwrap().expect("completed");
        assert_eq!(frame.header, header(9));
        assert_eq!(frame.payload, b"0123456789");
        // And the next frame starts clean.
        raw.write_all(&wire(header(10), b"x")).unwrap();
        assert_eq!(rx.receive().unwrap().unwrap().payload, b"x");
        // The last frame stays readable until a byte of the next one arrives.
        assert_eq!(rx.last().unwrap().payload, b"x");
        assert_eq!(rx.receive().unwrap(), None);
        assert_eq!(rx.last().unwrap().header, header(10));
        raw.write_all(&wire(header(11), b"yz")[..3]).unwrap();
        assert_eq!(rx.receive().unwrap(), None);
        assert_eq!(rx.last(), None, "its bytes are being overwritten");
    }

    #[test]
    fn wait_sleeps_for_the_timeout_when_nothing_comes() {
        let (_a, mut b) = UdsConnection::pair(8).unwrap();
        let start = Instant::now();
        assert_eq!(b.receiver.wait(Duration::from_millis(30)).unwrap(), None);
        assert!(start.elapsed() >= Duration::from_millis(25), "{:?}", start.elapsed());
        assert_eq!(b.receiver.wait(Duration::ZERO).unwrap(), None);
    }

    #[test]
    fn oversized_frames_and_a_closed_peer_are_errors() {
        let (mut a, mut b) = UdsConnection::pair(4).unwrap();
        a.sender.send(header(1), b"12345").unwrap();
        let err = b.receiver.wait(WAIT).unwrap_err();
        let cause = std::error::Error::source(&err).map(|e| e.to_string()).unwrap_or_default();
        assert!(cause.contains("exceeds the receiver's maximum 4 B"), "{err}: {cause}");

        let (a, mut b) = UdsConnection::pair(4).unwrap();
        drop(a);
        let err = b.receiver.wait(WAIT).unwrap_err();
        assert!(
            matches!(&err, IpcError::Io { source, .. } if source.kind() == ErrorKind::UnexpectedEof)
        );
        let (a, mut b) = UdsConnection::pair(4).unwrap();
        drop(a);
        assert!(b.sender.send(header(1), b"1").is_err(), "EPIPE, not SIGPIPE");
    }

    #[test]
    fn images_cross_with_their_header_and_depth_reads_in_place() {
        let (mut a, mut b) = UdsConnection::pair(64 + 4 * 3 * 2).unwrap();
        let depth = [0.5f32, 1.0, 1.5, 2.0, f32::NAN, 3.0];
        let image = ImageHeader::packed(header(42), 3, 2, ImageEncoding::Depth32F);
        a.sender.set_next_seq(9);
        let sent = a.sender.send_image(image, bytemuck::cast_slice(&depth)).unwrap();
        assert_eq!((sent.header.seq, a.sender.next_seq()), (9, 10));
        let frame = b.receiver.wait(WAIT).unwrap().unwrap();
        let got = UdsImage::parse(frame, "camera/depth").unwrap();
        assert_eq!(*got.header(), sent);
        let values = got.depth().expect("f32 in place");
        assert_eq!(&values[..4], &depth[..4]);
        assert!(values[4].is_nan());
        // Kept until the next frame's bytes arrive.
        assert_eq!(b.receiver.last().unwrap().header, sent.header);
        let rgb = ImageHeader::packed(header(43), 2, 1, ImageEncoding::Rgb8);
        a.sender.send_image(rgb, &[1, 2, 3, 4, 5, 6, 7]).unwrap();
        let frame = b.receiver.wait(WAIT).unwrap().unwrap();
        let got = UdsImage::parse(frame, "camera/left").unwrap();
        assert_eq!((got.pixels(), got.depth()), (&[1u8, 2, 3, 4, 5, 6][..], None));

        // Too few pixels to send; a frame that is not an image is named by topic and seq.
        let err = a.sender.send_image(rgb, &[1, 2]).unwrap_err();
        assert!(format!("{:?}", err).contains("needs 6 B, 2 B given"), "{err:?}");
        a.sender.send(header(44), b"short").unwrap();
        let frame = b.receiver.wait(WAIT).unwrap().unwrap();
        let err = UdsImage::parse(frame, "camera/left").unwrap_err();
        assert_eq!(err.to_string(), "topic camera/left: frame seq 11 is malformed");
        let mut lying = ImageHeader::packed(header(45), 100, 100, ImageEncoding::Rgb8);
        lying.header.seq = 12;
        let mut bytes = bytemuck::bytes_of(&lying).to_vec();
        bytes.extend_from_slice(&[0; 8]);
        a.sender.send(lying.header, &bytes).unwrap();
        let frame = b.receiver.wait(WAIT).unwrap().unwrap();
        let err = UdsImage::parse(frame, "camera/left").unwrap_err();
        let cause = std::error::Error::source(&err).unwrap().to_string();
        assert!(cause.contains("needs 30000 B, payload has 8 B"), "{cause}");
    }

    #[test]
    fn a_send_to_a_peer_that_does_not_read_times_out() {
        let (mut a, _b) = UdsConnection::pair(8).unwrap();
        a.sender.set_send_timeout(Some(Duration::from_millis(50))).unwrap();
        let big = vec![0u8; 4 << 20]; // larger than any socket buffer
        let start = Instant::now();
        let err = a.sender.send(header(1), &big).unwrap_err();
        assert!(
            matches!(&err, IpcError::Io { source, .. } if source.kind() == ErrorKind::TimedOut),
            "{err:?}"
        );
        assert!(start.elapsed() < Duration::from_secs(5), "{:?}", start.elapsed());
    }

    #[test]
    fn pumping_keeps_the_newest_whole_frame() {
        let (mut a, mut b) = UdsConnection::pair(16).unwrap();
        for i in 0..3 {
            a.sender.send(header(i), &[i as u8; 4]).unwrap();
        }
        b.receiver.pump().unwrap();
        let last = b.receiver.last().unwrap();
        assert_eq!((last.header.stamp_ns, last.payload), (2, &[2u8; 4][..]));
        assert_eq!(b.receiver.receive().unwrap(), None);
    }

    #[test]
    fn socket_paths_name_the_topic_and_fit_an_address() {
        let p = socket_path(Path::new("/run/ms3l"), "camera/left").unwrap();
        assert_eq!(p, Path::new("/run/ms3l/camera_left.sock"));
        let long = "/x".repeat(60);
        let err = socket_path(Path::new(&long), "camera/depth").unwrap_err();
        let cause = std::error::Error::source(&err).unwrap().to_string();
        assert!(cause.contains("longer than a socket path may be"), "{cause}");
    }

    #[test]
    fn a_listener_accepts_a_peer_by_path_and_removes_its_file() {
        let path = std::env::temp_dir().join(format!("ms3l-uds-test-{}.sock", std::process::id()));
        let listener = UdsListener::bind(&path).unwrap();
        assert!(listener.accept(Duration::from_millis(5), 8).unwrap().is_none());
        let peer = {
            let path = path.clone();
            std::thread::spawn(move || {
                let mut c = UdsConnection::connect(&path, 8).unwrap();
                let ping = c.receiver.wait(WAIT).unwrap().expect("ping");
                let mut ack = Header::default();
                ack.derive_from_frame(&ping.header);
                c.sender.send(ack, ping.payload).unwrap();
            })
        };
        let mut c = listener.accept(WAIT, 8).unwrap().expect("the peer connects");
        let ping = c.sender.send(header(77), b"ping").unwrap();
        let ack = c.receiver.wait(WAIT).unwrap().expect("ack");
        assert_eq!(ack.header.source_frame(), Some((ping.seq, 77)));
        assert_eq!(ack.payload, b"ping");
        peer.join().unwrap();
        drop(listener);
        assert!(!path.exists());
    }
}
