//! The Create 2 emulator behind a pseudo-terminal: real time, bytes through the pty master, a
//! stable symlink for the driver to open, faults injected from text commands (the emulator
//! binary reads them from stdin), and a log of every command executed (JSON lines from the
//! binary) so tests can see what the robot did and when.

use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::{Duration, Instant};

use super::emulator::{Emulator, Mode};
use crate::pty::Pty;

/// A fault (or query) injected into the running emulator.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// A wheel drops: Safe → Passive, wheels stop (`trip`).
    Trip,
    /// Wheel drops and cliffs cleared (`clear`).
    Clear,
    /// Bumper bits (`bump left|right|both|none`).
    Bump(u8),
    /// A wall at x metres ahead of the start (`wall X` / `wall none`).
    Wall(Option<f64>),
    /// Every n-th output byte flipped (`corrupt N`, 0 = off).
    Corrupt(usize),
    /// Every n-th output byte dropped (`drop N`, 0 = off).
    Drop(usize),
    /// The port disappears for this long, then a new one appears under the same link
    /// (`disconnect MS`); the robot keeps executing its last command meanwhile, as a real one does.
    Disconnect(Duration),
    /// Log the state now (`state`).
    State,
    /// End the emulator (`quit`).
    Quit,
}

impl std::str::FromStr for Fault {
    type Err = String;

    fn from_str(line: &str) -> Result<Self, String> {
        let mut words = line.split_whitespace();
        let word = words.next().unwrap_or("");
        let arg = words.next();
        let number = |what: &str| -> Result<usize, String> {
            arg.and_then(|a| a.parse().ok()).ok_or_else(|| format!("`{word}` needs {what}"))
        };
        Ok(match word {
            "trip" => Fault::Trip,
            "clear" => Fault::Clear,
            "bump" => Fault::Bump(match arg {
                Some("left") => 0b10,
                Some("right") => 0b01,
                Some("both") => 0b11,
                Some("none") => 0,
                _ => return Err("`bump` needs left, right, both or none".into()),
            }),
            "wall" => Fault::Wall(match arg {
                Some("none") => None,
                Some(x) => Some(x.parse().map_err(|_| format!("`wall {x}`: not a number"))?),
                None => return Err("`wall` needs X (m) or none".into()),
            }),
            "corrupt" => Fault::Corrupt(number("N")?),
            "drop" => Fault::Drop(number("N")?),
            "disconnect" => Fault::Disconnect(Duration::from_millis(number("MS")? as u64)),
            "state" => Fault::State,
            "quit" => Fault::Quit,
            _ => return Err(format!("unknown command `{line}`")),
        })
    }
}

/// What the emulator reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum EmuEvent {
    /// A port is ready under the link.
    Ready {
        /// Milliseconds since the emulator started.
        t_ms: f64,
        /// The pty slave the link names.
        device: PathBuf,
    },
    /// A whole command was executed.
    Command {
        /// Milliseconds since the emulator started.
        t_ms: f64,
        /// Its bytes, opcode first.
        bytes: Vec<u8>,
        /// OI mode after it (`off`, `passive`, `safe`, `full`).
        mode: &'static str,
        /// Requested right wheel speed after it (mm/s).
        right_mmps: i16,
        /// Requested left wheel speed after it (mm/s).
        left_mmps: i16,
    },
    /// The state, on request or after a fault.
    State {
        /// Milliseconds since the emulator started.
        t_ms: f64,
        /// OI mode.
        mode: &'static str,
        /// Body position x, y (m) and heading (rad).
        pose: (f64, f64, f64),
        /// Requested right and left wheel speed (mm/s).
        wheels_mmps: (i16, i16),
        /// Bumps and wheel drops (packet 7).
        bumps: u8,
        /// Whether a port is open now.
        connected: bool,
    },
    /// The port went away (a disconnect fault).
    Disconnected {
        /// Milliseconds since the emulator started.
        t_ms: f64,
    },
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::Off => "off",
        Mode::Passive => "passive",
        Mode::Safe => "safe",
        Mode::Full => "full",
    }
}

/// Runs `emu` behind a pty linked at `link` until `Quit` arrives or `stop()` says so. With
/// `trace`, one CSV line `read_ns,right_mmps,left_mmps` per Drive Direct, stamped (CLOCK_MONOTONIC)
/// when its bytes were read: where `ms3l bench latency` ends a frame's journey.
pub fn serve(
    mut emu: Emulator,
    link: &Path,
    faults: &Receiver<Fault>,
    stop: impl Fn() -> bool,
    mut log: impl FnMut(&EmuEvent),
    mut trace: Option<&mut dyn Write>,
) -> io::Result<()> {
    let start = Instant::now();
    let ms = |at: Instant| at.duration_since(start).as_secs_f64() * 1e3;
    let mut pty = Some(Pty::open(Some(link))?);
    let mut back_at: Option<Instant> = None;
    if let Some(p) = &pty {
        log(&EmuEvent::Ready { t_ms: 0.0, device: p.slave_path().to_path_buf() });
    }
    let mut last = Instant::now();
    let mut buf = [0u8; 512];
    let mut out = Vec::with_capacity(1024);
    while !stop() {
        let fd = pty.as_ref().map(Pty::master_fd);
        crate::serial::poll_readable([fd], Duration::from_millis(1))?;
        let now = Instant::now();
        if let Some(p) = pty.as_mut() {
            loop {
                let read = p.master().read(&mut buf);
                let read_ns = crate::monotonic_ns();
                let mut traced = Ok(());
                match read {
                    Ok(0) => break,
                    Ok(n) => emu.receive_logged(&buf[..n], |cmd, e| {
                        if cmd[0] == super::oi::opcode::DRIVE_DIRECT
                            && let Some(t) = trace.as_mut()
                            && traced.is_ok()
                        {
                            let (r, l) = e.requested_mmps;
                            traced = writeln!(t, "{read_ns},{r},{l}");
                        }
                        log(&EmuEvent::Command {
                            t_ms: ms(now),
                            bytes: cmd.to_vec(),
                            mode: mode_name(e.mode),
                            right_mmps: e.requested_mmps.0,
                            left_mmps: e.requested_mmps.1,
                        })
                    }),
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                    // EIO: no slave open; nothing to read.
                    Err(e) if e.raw_os_error() == Some(libc::EIO) => break,
                    Err(e) => return Err(e),
                }
                traced?;
            }
        }
        out.clear();
        emu.advance(now.duration_since(last).as_secs_f64(), &mut out);
        last = now;
        if let Some(p) = pty.as_mut() {
            // A full pty buffer (no reader) drops the bytes, as a UART would.
            match p.master().write(&out) {
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) if e.raw_os_error() == Some(libc::EIO) => {}
                Err(e) => return Err(e),
            }
        }
        if back_at.is_some_and(|t| now >= t) {
            back_at = None;
            let p = Pty::open(Some(link))?;
            log(&EmuEvent::Ready { t_ms: ms(now), device: p.slave_path().to_path_buf() });
            pty = Some(p);
        }
        loop {
            let fault = match faults.try_recv() {
                Ok(f) => f,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => break,
            };
            match fault {
                Fault::Trip => emu.trip_safe_mode(),
                Fault::Clear => emu.bumps &= 0b11,
                Fault::Bump(bits) => emu.bumps = (emu.bumps & !0b11) | bits,
                Fault::Wall(x) => emu.wall_x_m = x,
                Fault::Corrupt(n) => emu.corrupt_every = n,
                Fault::Drop(n) => emu.drop_every = n,
                Fault::Disconnect(d) => {
                    pty = None;
                    back_at = Some(now + d);
                    log(&EmuEvent::Disconnected { t_ms: ms(now) });
                }
                Fault::State => {}
                Fault::Quit => return Ok(()),
            }
            log(&EmuEvent::State {
                t_ms: ms(now),
                mode: mode_name(emu.mode),
                pose: emu.pose,
                wheels_mmps: emu.requested_mmps,
                bumps: emu.bumps,
                connected: pty.is_some(),
            });
        }
        let _ = io::stdout().flush();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_commands_parse_and_bad_ones_say_why() {
        assert_eq!("trip".parse::<Fault>(), Ok(Fault::Trip));
        assert_eq!("bump left".parse::<Fault>(), Ok(Fault::Bump(2)));
        assert_eq!("wall 1.5".parse::<Fault>(), Ok(Fault::Wall(Some(1.5))));
        assert_eq!(
            "disconnect 300".parse::<Fault>(),
            Ok(Fault::Disconnect(Duration::from_millis(300)))
        );
        assert_eq!("corrupt x".parse::<Fault>(), Err("`corrupt` needs N".into()));
        assert!("fly".parse::<Fault>().unwrap_err().contains("unknown command `fly`"));
    }
}
