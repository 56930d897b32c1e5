//! Pseudo-terminal pairs for the device emulators: the emulator owns the
//! master end and publishes the slave's path under a stable symlink, which the driver opens with
//! `serialport` exactly as it opens `/dev/ttyUSB0`. Closing the pair and removing the link is a
//! USB disconnect; a new pair under the same link is the device coming back.

use std::fs::File;
use std::io;
use std::os::fd::{AsFd, AsRawFd, OwnedFd, RawFd};
use std::path::{Path, PathBuf};

use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::pty::{OpenptyResult, openpty};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use nix::unistd::ttyname;

/// One pseudo-terminal pair.
pub struct Pty {
    master: File,
    // Held open so the master never reads EIO while no driver has the slave open.
    _slave: OwnedFd,
    slave_path: PathBuf,
    link: Option<PathBuf>,
}

impl Pty {
    /// A new pair in raw mode (no echo, no line editing), its master non-blocking; with `link`,
    /// a symlink at that path names the slave (replacing an old link atomically).
    pub fn open(link: Option<&Path>) -> io::Result<Self> {
        let OpenptyResult { master, slave } = openpty(None, None)?;
        let master = File::from(master);
        set_raw(&slave)?;
        set_raw(&master)?;
        let flags = OFlag::from_bits_retain(fcntl(&master, FcntlArg::F_GETFL)?);
        fcntl(&master, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK))?;
        let slave_path = ttyname(&slave)?;
        if let Some(link) = link {
            let tmp = link.with_extension(format!("tmp{}", std::process::id()));
            let _ = std::fs::remove_file(&tmp);
            std::os::unix::fs::symlink(&slave_path, &tmp)?;
            std::fs::rename(&tmp, link)?;
        }
        Ok(Self { master, _slave: slave, slave_path, link: link.map(Path::to_path_buf) })
    }

    /// The slave's device path (`/dev/pts/N`).
    pub fn slave_path(&self) -> &Path {
        &self.slave_path
    }

    /// The master end: what the emulated device reads and writes.
    pub fn master(&mut self) -> &mut File {
        &mut self.master
    }

    /// The master's descriptor, for `poll(2)`.
    pub fn master_fd(&self) -> RawFd {
        self.master.as_raw_fd()
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        // Remove the link only while it still names this pair (a newer pair may own it).
        if let Some(link) = &self.link
            && std::fs::read_link(link).is_ok_and(|target| target == self.slave_path)
        {
            let _ = std::fs::remove_file(link);
        }
    }
}

fn set_raw(fd: impl AsFd) -> io::Result<()> {
    let mut t = tcgetattr(&fd)?;
    cfmakeraw(&mut t);
    tcsetattr(&fd, SetArg::TCSANOW, &t)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};
    use std::time::Duration;

    #[test]
    fn bytes_cross_a_pty_pair_through_serialport_and_the_link_tracks_the_pair() {
        let dir = std::env::temp_dir().join(format!("ms3l-pty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("create");
        let mut pty = Pty::open(Some(&link)).unwrap();
        assert_eq!(std::fs::read_link(&link).unwrap(), pty.slave_path());
        let mut port = crate::serial::open(link.to_str().unwrap(), 115_200, true).unwrap();
        // The spec's example frame passes unchanged both ways (raw mode: no CR/LF mapping).
        let frame = [19u8, 5, 29, 2, 25, 13, 0, 163, 10, 13, 0x11, 0x13];
        port.write_all(&frame).unwrap();
        let mut got = vec![];
        let deadline = std::time::Instant::now() + Duration::from_secs(2);
        while got.len() < frame.len() && std::time::Instant::now() < deadline {
            let mut buf = [0u8; 64];
            match pty.master().read(&mut buf) {
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(1))
                }
                Err(e) => panic!("{e}"),
            }
        }
        assert_eq!(got, frame);
        pty.master().write_all(&frame).unwrap();
        let mut back = [0u8; 12];
        port.read_exact(&mut back).unwrap();
        assert_eq!(back, frame);
        drop(pty);
        assert!(std::fs::symlink_metadata(&link).is_err(), "the link outlived its pair");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
