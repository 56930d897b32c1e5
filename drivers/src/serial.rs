//! Serial ports for the drivers: `serialport` (8N1, no flow control) opened by path, read after
//! `poll(2)` says so, and reopened after a disconnect (a USB cable pulled: the path disappears and
//! comes back, through a stable udev symlink) without restarting the process.

use std::io::{ErrorKind, Read, Write};
use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, Instant};

use serialport::{DataBits, FlowControl, Parity, StopBits, TTYPort};

/// How long a read or write may wait once poll said the port is ready.
const IO_TIMEOUT: Duration = Duration::from_millis(20);
/// Retry period while the port cannot be opened.
pub const RETRY: Duration = Duration::from_millis(250);

/// Opens `path` at `baud`, 8N1 without flow control. `dtr` false keeps DTR low on open, so an
/// Arduino on the port is not reset by opening it (an Arduino resets on the DTR edge).
pub fn open(path: &str, baud: u32, dtr: bool) -> serialport::Result<TTYPort> {
    serialport::new(path, baud)
        .data_bits(DataBits::Eight)
        .parity(Parity::None)
        .stop_bits(StopBits::One)
        .flow_control(FlowControl::None)
        .timeout(IO_TIMEOUT)
        .dtr_on_open(dtr)
        .open_native()
}

/// What happened to the link in a call.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// The port is open (the first time or again).
    Connected,
    /// The port failed and was closed; the text says why.
    Lost(String),
    /// Opening failed (reported once per outage); retried every `RETRY`.
    OpenFailed(String),
}

/// A serial port that reopens itself.
pub struct Link {
    path: String,
    baud: u32,
    dtr: bool,
    port: Option<TTYPort>,
    retry_at: Instant,
    open_failure_reported: bool,
    /// Successful opens so far.
    pub connects: u64,
}

impl Link {
    /// A link to `path`; nothing is opened until `ensure`.
    pub fn new(path: &str, baud: u32, dtr: bool) -> Self {
        Self {
            path: path.to_owned(),
            baud,
            dtr,
            port: None,
            retry_at: Instant::now(),
            open_failure_reported: false,
            connects: 0,
        }
    }

    /// The port's path.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The port is open.
    pub fn is_open(&self) -> bool {
        self.port.is_some()
    }

    /// The open port's descriptor, for `poll(2)`.
    pub fn fd(&self) -> Option<RawFd> {
        self.port.as_ref().map(|p| p.as_raw_fd())
    }

    /// When a closed link tries again.
    pub fn retry_at(&self) -> Instant {
        self.retry_at
    }

    /// Opens the port if it is closed and a retry is due.
    pub fn ensure(&mut self, now: Instant) -> Option<LinkEvent> {
        if self.port.is_some() || now < self.retry_at {
            return None;
        }
        match open(&self.path, self.baud, self.dtr) {
            Ok(port) => {
                self.port = Some(port);
                self.connects += 1;
                self.open_failure_reported = false;
                Some(LinkEvent::Connected)
            }
            Err(e) => {
                self.retry_at = now + RETRY;
                let first = !std::mem::replace(&mut self.open_failure_reported, true);
                first.then(|| LinkEvent::OpenFailed(format!("open {}: {e}", self.path)))
            }
        }
    }

    /// Reads what is there into `buf` (0 when nothing is); a failure closes the port.
    pub fn read(&mut self, buf: &mut [u8]) -> Result<usize, LinkEvent> {
        let Some(port) = self.port.as_mut() else { return Ok(0) };
        match port.read(buf) {
            // A tty read of 0 bytes after poll said readable: the other end hung up.
            Ok(0) => Err(self.lose("end of file".into())),
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => Ok(0),
            Err(e) if e.kind() == ErrorKind::WouldBlock => Ok(0),
            Err(e) => Err(self.lose(format!("read {}: {e}", self.path))),
        }
    }

    /// Writes all of `bytes`; a failure closes the port.
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), LinkEvent> {
        let Some(port) = self.port.as_mut() else { return Ok(()) };
        match port.write_all(bytes) {
            Ok(()) => Ok(()),
            Err(e) => Err(self.lose(format!("write {}: {e}", self.path))),
        }
    }

    fn lose(&mut self, why: String) -> LinkEvent {
        self.port = None;
        self.retry_at = Instant::now() + RETRY;
        LinkEvent::Lost(why)
    }
}

/// Waits until one of `fds` is readable or `timeout` passes; returns which are readable (`None`
/// entries are skipped). A hang-up or error counts as readable (the read then reports it). No
/// allocation: the driver loops call this every cycle.
pub fn poll_readable<const N: usize>(
    fds: [Option<RawFd>; N],
    timeout: Duration,
) -> std::io::Result<[bool; N]> {
    // poll(2) ignores negative descriptors.
    let mut set =
        fds.map(|fd| libc::pollfd { fd: fd.unwrap_or(-1), events: libc::POLLIN, revents: 0 });
    let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
    // SAFETY: `set` is a valid array of N pollfd structs for the call's duration.
    let n = unsafe { libc::poll(set.as_mut_ptr(), N as libc::nfds_t, ms) };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        return if e.kind() == ErrorKind::Interrupted { Ok([false; N]) } else { Err(e) };
    }
    let hit = libc::POLLIN | libc::POLLHUP | libc::POLLERR | libc::POLLNVAL;
    Ok(set.map(|p| p.fd >= 0 && p.revents & hit != 0))
}
