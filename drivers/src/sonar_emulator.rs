//! An emulated sonar microcontroller (or a MaxBotix sensor) behind a pseudo-terminal: it sends
//! lines at its rate, with ranges and faults set from text commands (the `ms3l-ultrasonic-emu`
//! binary reads them from stdin): `range L R` (mm), `noecho left|right|both`,
//! `fault left|right|both`, `garbage`, `partial`, `badsum`, `silence MS`, `disconnect MS`,
//! `quit`.

use std::io::{self, Write};
use std::path::Path;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use crate::pty::Pty;
use crate::ultrasonic::{Echo, PairLine};

/// Which lines the emulated device sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Device {
    /// The ms3l firmware: both sensors, one `$U` line per pair.
    Pair,
    /// One MaxBotix HRLV sensor: `R####\r`, 5000 = nothing.
    MaxBotix,
}

/// A command to the emulated device.
#[derive(Debug, Clone, PartialEq)]
pub enum SonarCommand {
    /// Both sensors see these distances (mm).
    Range(u16, u16),
    /// The sensors (left, right) that lose their echo.
    NoEcho(bool, bool),
    /// The sensors (left, right) that fail.
    Fault(bool, bool),
    /// A burst of bytes that are no line.
    Garbage,
    /// Half a line, then the next whole one.
    Partial,
    /// One line with a wrong checksum.
    BadChecksum,
    /// No lines for this long.
    Silence(Duration),
    /// The port disappears for this long.
    Disconnect(Duration),
    /// End.
    Quit,
}

impl std::str::FromStr for SonarCommand {
    type Err = String;

    fn from_str(line: &str) -> Result<Self, String> {
        let w: Vec<&str> = line.split_whitespace().collect();
        let sides = |s: Option<&&str>| match s.copied() {
            Some("left") => Ok((true, false)),
            Some("right") => Ok((false, true)),
            Some("both") => Ok((true, true)),
            _ => Err(format!("`{line}`: say left, right or both")),
        };
        let ms = |s: Option<&&str>| {
            s.and_then(|v| v.parse().ok())
                .map(Duration::from_millis)
                .ok_or_else(|| format!("`{line}`: needs MS"))
        };
        Ok(match w.first().copied() {
            Some("range") => {
                let mm = |i: usize| {
                    w.get(i).and_then(|v| v.parse().ok()).ok_or(format!("`{line}`: range L R (mm)"))
                };
                SonarCommand::Range(mm(1)?, mm(2)?)
            }
            Some("noecho") => {
                let (l, r) = sides(w.get(1))?;
                SonarCommand::NoEcho(l, r)
            }
            Some("fault") => {
                let (l, r) = sides(w.get(1))?;
                SonarCommand::Fault(l, r)
            }
            Some("garbage") => SonarCommand::Garbage,
            Some("partial") => SonarCommand::Partial,
            Some("badsum") => SonarCommand::BadChecksum,
            Some("silence") => SonarCommand::Silence(ms(w.get(1))?),
            Some("disconnect") => SonarCommand::Disconnect(ms(w.get(1))?),
            Some("quit") => SonarCommand::Quit,
            _ => return Err(format!("unknown command `{line}`")),
        })
    }
}

/// Runs the emulated device behind a pty linked at `link`, one line per `period`, until `Quit`
/// or `stop()`. `log` gets a line for each state change (the binary prints them).
pub fn serve(
    device: Device,
    link: &Path,
    period: Duration,
    commands: &Receiver<SonarCommand>,
    stop: impl Fn() -> bool,
    mut log: impl FnMut(&str),
) -> io::Result<()> {
    let mut pty = Some(Pty::open(Some(link))?);
    log(&format!("ready {}", link.display()));
    let (mut left, mut right) = (Echo::Range(1500), Echo::Range(1500));
    let mut seq: u16 = 0;
    let mut next = Instant::now();
    let mut quiet_until: Option<Instant> = None;
    let mut back_at: Option<Instant> = None;
    let mut pending: Vec<Vec<u8>> = vec![];
    while !stop() {
        std::thread::sleep(
            next.saturating_duration_since(Instant::now()).min(Duration::from_millis(5)),
        );
        let now = Instant::now();
        while let Ok(c) = commands.try_recv() {
            let set = |e: &mut Echo, on: bool, to: Echo| {
                if on {
                    *e = to
                }
            };
            match c {
                SonarCommand::Range(l, r) => (left, right) = (Echo::Range(l), Echo::Range(r)),
                SonarCommand::NoEcho(l, r) => {
                    set(&mut left, l, Echo::NoEcho);
                    set(&mut right, r, Echo::NoEcho);
                }
                SonarCommand::Fault(l, r) => {
                    set(&mut left, l, Echo::Fault);
                    set(&mut right, r, Echo::Fault);
                }
                SonarCommand::Garbage => pending.push(b"\x00\xff#garbage!\xfe".to_vec()),
                SonarCommand::Partial => {
                    let line = PairLine { seq: 9999, left, right }.encode();
                    pending.push(line.as_bytes()[..line.len() / 2].to_vec());
                }
                SonarCommand::BadChecksum => {
                    let line = PairLine { seq, left, right }.encode();
                    // The last checksum digit changed.
                    let mut bytes = line.into_bytes();
                    let i = bytes.len() - 3;
                    bytes[i] = if bytes[i] == b'0' { b'1' } else { b'0' };
                    seq = seq.wrapping_add(1);
                    pending.push(bytes);
                }
                SonarCommand::Silence(d) => quiet_until = Some(now + d),
                SonarCommand::Disconnect(d) => {
                    pty = None;
                    back_at = Some(now + d);
                    log("disconnected");
                }
                SonarCommand::Quit => return Ok(()),
            }
        }
        if back_at.is_some_and(|t| now >= t) {
            back_at = None;
            pty = Some(Pty::open(Some(link))?);
            log(&format!("ready {}", link.display()));
        }
        if now < next {
            continue;
        }
        next += period;
        let Some(p) = pty.as_mut() else { continue };
        if quiet_until.is_some_and(|t| now < t) {
            continue;
        }
        let line = match device {
            Device::Pair => {
                let l = PairLine { seq, left, right }.encode();
                seq = seq.wrapping_add(1);
                l
            }
            Device::MaxBotix => match left {
                Echo::Range(mm) => format!("R{:04}\r", mm.min(9999)),
                Echo::NoEcho | Echo::Fault => "R5000\r".to_owned(),
            },
        };
        pending.push(line.into_bytes());
        for bytes in pending.drain(..) {
            match p.master().write(&bytes) {
                Ok(_) => {}
                // No reader (or a full buffer): the bytes are lost, as on a UART.
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                Err(e) if e.raw_os_error() == Some(libc::EIO) => {}
                Err(e) => return Err(e),
            }
        }
    }
    Ok(())
}
