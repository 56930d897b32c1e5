//! The two front ultrasonic sensors: the line protocol of the microcontroller
//! that reads them, MaxBotix `R####` lines, and what becomes of each reading.
//!
//! ## The ms3l sonar line protocol (115200 8N1, ASCII, one line per pair of readings)
//!
//! ```text
//! $U,<seq>,<left_mm>,<right_mm>,<left_status>,<right_status>*<checksum>\r\n
//! $U,812,1234,65535,O,N*77
//! ```
//! * `seq`: 0–65535, +1 per line, wrapping (a gap is lines lost on the link);
//! * `left_mm`, `right_mm`: 0–65535, the echo distance in millimetres (ignored unless status O);
//! * status `O` echo, `N` no echo within the timeout (nothing within range or a specular
//!   surface: not free space), `F` sensor fault (echo line stuck high, sensor missing);
//! * `checksum`: two upper-case hex digits, the XOR of every byte between `$` and `*`
//!   (as NMEA 0183). The firmware in `drivers/firmware/ultrasonic_pair/` fires the sensors one
//!   after the other (no cross-talk), 30 ms echo timeout, one line every ≈ 70 ms.
//!
//! MaxBotix sensors (one per port) send `R` + 4 digits (mm) + CR; a reading at or above the
//! model's maximum (5000 mm for HRLV) is what they say when nothing echoes.

use ms3l_schemas::limits::sonar::{MAX_RANGE_M, MIN_RANGE_M};
use ms3l_schemas::{RangeStatus, UltrasonicRanges};

/// Longest line accepted; a longer run without a line end is garbage.
pub const MAX_LINE: usize = 64;

/// One sensor's reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Echo {
    /// An echo at this distance (mm).
    Range(u16),
    /// No echo within the timeout.
    NoEcho,
    /// The sensor did not work.
    Fault,
}

/// One line of the ms3l protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PairLine {
    /// Line sequence number.
    pub seq: u16,
    /// The left sensor.
    pub left: Echo,
    /// The right sensor.
    pub right: Echo,
}

impl PairLine {
    /// The line's bytes, checksum and CR LF included (what the firmware and the emulator send).
    pub fn encode(&self) -> String {
        let part = |e: Echo| match e {
            Echo::Range(mm) => (mm, 'O'),
            Echo::NoEcho => (u16::MAX, 'N'),
            Echo::Fault => (0, 'F'),
        };
        let ((l, ls), (r, rs)) = (part(self.left), part(self.right));
        let body = format!("U,{},{l},{r},{ls},{rs}", self.seq);
        format!("${body}*{:02X}\r\n", checksum(body.as_bytes()))
    }
}

/// XOR of the bytes (the protocol's checksum).
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |a, b| a ^ b)
}

/// Which lines a port carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// The ms3l pair protocol (one microcontroller, both sensors).
    Pair,
    /// MaxBotix `R####\r` (one sensor); readings ≥ `max_mm` mean no echo.
    MaxBotix {
        /// The model's maximum reading (mm).
        max_mm: u16,
    },
}

/// Why a line was not a reading.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    /// Not a line of the expected protocol.
    #[error("not a sonar line: {0:?}")]
    Garbage(String),
    /// The checksum does not match the content.
    #[error("checksum {got:02X} where the content gives {want:02X}: {line:?}")]
    Checksum {
        /// Checksum the line carried.
        got: u8,
        /// Checksum of its content.
        want: u8,
        /// The line.
        line: String,
    },
    /// More than `MAX_LINE` bytes without a line end.
    #[error("{0} bytes without a line end")]
    TooLong(usize),
}

/// Parses one line (without its line end).
pub fn parse_pair(line: &str) -> Result<PairLine, LineError> {
    let garbage = || LineError::Garbage(line.to_owned());
    let rest = line.strip_prefix('$').ok_or_else(garbage)?;
    let (body, sum) = rest.split_once('*').ok_or_else(garbage)?;
    let got = u8::from_str_radix(sum, 16).map_err(|_| garbage())?;
    if sum.len() != 2 {
        return Err(garbage());
    }
    let want = checksum(body.as_bytes());
    if got != want {
        return Err(LineError::Checksum { got, want, line: line.to_owned() });
    }
    let f: Vec<&str> = body.split(',').collect();
    let [tag, seq, l, r, ls, rs] = f[..] else { return Err(garbage()) };
    if tag != "U" {
        return Err(garbage());
    }
    let num = |s: &str| s.parse::<u16>().map_err(|_| garbage());
    let echo = |mm: u16, status: &str| match status {
        "O" => Ok(Echo::Range(mm)),
        "N" => Ok(Echo::NoEcho),
        "F" => Ok(Echo::Fault),
        _ => Err(garbage()),
    };
    Ok(PairLine { seq: num(seq)?, left: echo(num(l)?, ls)?, right: echo(num(r)?, rs)? })
}

/// Parses a MaxBotix line `R####` (mm) or `R###` (inches, LV-MaxSonar), optionally followed by a
/// space or a ` P1` proximity flag.
pub fn parse_maxbotix(line: &str, max_mm: u16) -> Result<Echo, LineError> {
    let garbage = || LineError::Garbage(line.to_owned());
    let digits = line.strip_prefix('R').ok_or_else(garbage)?;
    let digits = digits.split(' ').next().unwrap_or("");
    if !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(garbage());
    }
    let mm = match digits.len() {
        4 => digits.parse::<u16>().map_err(|_| garbage())?,
        3 => {
            let inches = digits.parse::<u16>().map_err(|_| garbage())?;
            (f32::from(inches) * 25.4).round() as u16
        }
        _ => return Err(garbage()),
    };
    Ok(if mm >= max_mm { Echo::NoEcho } else { Echo::Range(mm) })
}

/// Splits a byte stream into lines (CR, LF or CR LF), bounded in length, without allocating per
/// byte. A line's start byte (`$`, or `R` for MaxBotix) also ends whatever came before it, so a
/// good line right after garbage without a line end is not lost.
#[derive(Debug, Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    overflowed: bool,
    start: Option<u8>,
}

impl LineSplitter {
    /// A splitter for lines that begin with `start`.
    pub fn starting_with(start: u8) -> Self {
        Self { start: Some(start), ..Self::default() }
    }

    /// Feeds bytes; `on_line` gets each complete line (lossy UTF-8) or the overflow error.
    pub fn push(&mut self, bytes: &[u8], mut on_line: impl FnMut(Result<&str, LineError>)) {
        for &b in bytes {
            let restart = Some(b) == self.start && (!self.buf.is_empty() || self.overflowed);
            if b == b'\n' || b == b'\r' || restart {
                if self.overflowed {
                    on_line(Err(LineError::TooLong(self.buf.len())));
                } else if !self.buf.is_empty() {
                    match std::str::from_utf8(&self.buf) {
                        Ok(s) => on_line(Ok(s)),
                        Err(_) => on_line(Err(LineError::Garbage(
                            String::from_utf8_lossy(&self.buf).into_owned(),
                        ))),
                    }
                }
                self.buf.clear();
                self.overflowed = false;
                if restart {
                    self.buf.push(b);
                }
            } else if self.buf.len() < MAX_LINE {
                self.buf.push(b);
            } else {
                self.overflowed = true;
            }
        }
    }

    /// Drops a partial line (the port closed mid-line); returns whether there was one.
    pub fn reset(&mut self) -> bool {
        let partial = !self.buf.is_empty();
        self.buf.clear();
        self.overflowed = false;
        partial
    }
}

/// Counters of a sonar link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SonarStats {
    /// Readings published.
    pub readings: u64,
    /// Sensor readings with no echo.
    pub no_echo: u64,
    /// Sensor readings reported faulty.
    pub faults: u64,
    /// Lines with a wrong checksum.
    pub bad_checksum: u64,
    /// Lines that were not sonar lines, or too long.
    pub garbage: u64,
    /// Partial lines cut off by a disconnect.
    pub partial: u64,
    /// Lines lost, from sequence gaps.
    pub lost: u64,
    /// Periods without any line (each publishes a Fault reading).
    pub timeouts: u64,
}

impl SonarStats {
    /// Counts a reading's sensor states.
    pub fn count(&mut self, left: Echo, right: Echo) {
        self.readings += 1;
        for e in [left, right] {
            match e {
                Echo::NoEcho => self.no_echo += 1,
                Echo::Fault => self.faults += 1,
                Echo::Range(_) => {}
            }
        }
    }

    /// Counts a line error.
    pub fn count_error(&mut self, e: &LineError) {
        match e {
            LineError::Checksum { .. } => self.bad_checksum += 1,
            LineError::Garbage(_) | LineError::TooLong(_) => self.garbage += 1,
        }
    }
}

/// Tracks the sequence numbers of pair lines; returns the lines lost before this one.
#[derive(Debug, Default)]
pub struct SeqTracker {
    last: Option<u16>,
}

impl SeqTracker {
    /// The next line's number; the count of lines skipped since the last (0 after a restart of
    /// the firmware, which starts again at 0).
    pub fn observe(&mut self, seq: u16) -> u64 {
        let lost = match self.last {
            Some(last) if seq != 0 => u64::from(seq.wrapping_sub(last).wrapping_sub(1)),
            _ => 0,
        };
        self.last = Some(seq);
        lost
    }
}

/// `ultrasonic/ranges` for a pair of readings: ranges in metres within [0.05, 4.0] m (closer
/// reads as the minimum, as the sensors do); beyond 4 m is no echo (the sensors' range).
pub fn to_ranges(left: Echo, right: Echo) -> UltrasonicRanges {
    let side = |e: Echo| match e {
        Echo::Range(mm) => {
            let m = f32::from(mm) / 1000.0;
            if m > MAX_RANGE_M {
                (f32::NAN, RangeStatus::NoEcho)
            } else {
                (m.max(MIN_RANGE_M), RangeStatus::Ok)
            }
        }
        Echo::NoEcho => (f32::NAN, RangeStatus::NoEcho),
        Echo::Fault => (f32::NAN, RangeStatus::Fault),
    };
    let ((left_m, ls), (right_m, rs)) = (side(left), side(right));
    UltrasonicRanges {
        left_m,
        right_m,
        left_status: ls.raw(),
        right_status: rs.raw(),
        _pad: [0; 6],
    }
}

/// At most one log line per period, saying how many were held back.
#[derive(Debug)]
pub struct RateLimit {
    period_ns: u64,
    last_ns: Option<u64>,
    held: u64,
}

impl RateLimit {
    /// One line per `period_ns`.
    pub fn new(period_ns: u64) -> Self {
        Self { period_ns, last_ns: None, held: 0 }
    }

    /// Whether to log now; `Some(n)`: log, n similar messages were suppressed since the last.
    pub fn allow(&mut self, now_ns: u64) -> Option<u64> {
        match self.last_ns {
            Some(t) if now_ns.saturating_sub(t) < self.period_ns => {
                self.held += 1;
                None
            }
            _ => {
                self.last_ns = Some(now_ns);
                Some(std::mem::take(&mut self.held))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_lines_round_trip_and_bad_ones_say_why() {
        let line = PairLine { seq: 812, left: Echo::Range(1234), right: Echo::NoEcho };
        let text = line.encode();
        assert_eq!(text, "$U,812,1234,65535,O,N*77\r\n");
        assert_eq!(parse_pair(text.trim_end()), Ok(line));
        let fault = PairLine { seq: 0, left: Echo::Fault, right: Echo::Range(50) };
        assert_eq!(parse_pair(fault.encode().trim_end()), Ok(fault));
        // One digit changed: the checksum catches it.
        assert!(matches!(
            parse_pair("$U,812,1235,65535,O,N*77"),
            Err(LineError::Checksum { got: 0x77, want: 0x76, .. })
        ));
        for bad in
            ["U,1,2,3,O,O*00", "$U,1,2,3,O*7F", "hello", "$U,1,2,3,X,O*", "$U,70000,1,1,O,O*00"]
        {
            assert!(
                matches!(
                    parse_pair(bad),
                    Err(LineError::Garbage(_)) | Err(LineError::Checksum { .. })
                ),
                "{bad}"
            );
        }
        let e = parse_pair("$U,x,1,1,O,O*").unwrap_err().to_string();
        assert!(e.contains("$U,x,1,1,O,O*"), "{e}");
    }

    #[test]
    fn maxbotix_lines_in_mm_and_inches() {
        assert_eq!(parse_maxbotix("R0480", 5000), Ok(Echo::Range(480)));
        assert_eq!(parse_maxbotix("R0480 ", 5000), Ok(Echo::Range(480)));
        assert_eq!(parse_maxbotix("R5000", 5000), Ok(Echo::NoEcho));
        assert_eq!(parse_maxbotix("R008 P1", 5000), Ok(Echo::Range(203)));
        assert!(parse_maxbotix("R12", 5000).is_err() && parse_maxbotix("Rabcd", 5000).is_err());
    }

    #[test]
    fn split_reads_garbage_and_partial_lines() {
        let mut s = LineSplitter::starting_with(b'$');
        let text = PairLine { seq: 1, left: Echo::Range(300), right: Echo::Range(2000) }.encode();
        let mut got = vec![];
        // Byte by byte, then garbage, then an endless run, then a good line again.
        for b in text.as_bytes() {
            s.push(&[*b], |l| got.push(l.map(parse_pair)));
        }
        s.push(b"\x00\xffzz\n", |l| got.push(l.map(parse_pair)));
        s.push(&[b'7'; 200], |l| got.push(l.map(parse_pair)));
        s.push(text.as_bytes(), |l| got.push(l.map(parse_pair)));
        assert_eq!(got.len(), 4, "{got:?}");
        assert!(matches!(got[0], Ok(Ok(PairLine { seq: 1, .. }))));
        assert!(matches!(got[1], Err(LineError::Garbage(_))));
        assert!(matches!(got[2], Err(LineError::TooLong(64))));
        assert!(matches!(got[3], Ok(Ok(_))));
        s.push(b"$U,2,1", |_| panic!("not a whole line"));
        assert!(s.reset());
    }

    #[test]
    fn readings_become_ranges_and_gaps_are_counted() {
        let r = to_ranges(Echo::Range(1234), Echo::NoEcho);
        assert_eq!((r.left().unwrap(), r.right().unwrap()), (Some(1.234), None));
        let r = to_ranges(Echo::Range(20), Echo::Range(4500));
        assert_eq!(r.left().unwrap(), Some(MIN_RANGE_M));
        assert_eq!(r.right_status, RangeStatus::NoEcho.raw());
        assert_eq!(to_ranges(Echo::Fault, Echo::Fault).left_status, RangeStatus::Fault.raw());
        let mut t = SeqTracker::default();
        assert_eq!([t.observe(65534), t.observe(65535), t.observe(2), t.observe(0)], [0, 0, 2, 0]);
        let mut limit = RateLimit::new(1000);
        assert_eq!(limit.allow(0), Some(0));
        assert_eq!(limit.allow(10), None);
        assert_eq!(limit.allow(20), None);
        assert_eq!(limit.allow(1500), Some(2));
    }

    mod properties {
        use super::*;
        use proptest::collection::vec;
        use proptest::prelude::*;

        fn echo() -> impl Strategy<Value = Echo> {
            prop_oneof![
                (0u16..u16::MAX).prop_map(Echo::Range),
                Just(Echo::NoEcho),
                Just(Echo::Fault)
            ]
        }

        proptest! {
            /// No line, however broken, panics a parser: it is a reading or an error.
            #[test]
            fn any_line_is_a_reading_or_an_error(line in ".{0,120}", max_mm in 1u16..10_000) {
                let _ = parse_pair(&line);
                let _ = parse_maxbotix(&line, max_mm);
            }

            /// Every line the firmware can send reads back as itself.
            #[test]
            fn every_pair_line_round_trips(seq in any::<u16>(), left in echo(), right in echo()) {
                let line = PairLine { seq, left, right };
                prop_assert_eq!(parse_pair(line.encode().trim_end()), Ok(line));
            }

            /// Good lines survive any garbage without a line start before them, in any reads,
            /// and no line the splitter hands on is longer than its bound.
            #[test]
            fn good_lines_survive_garbage_and_reads(
                lines in vec((any::<u16>(), echo(), echo()), 1..8),
                garbage in vec(vec(any::<u8>().prop_map(|b| if b == b'$' { b'#' } else { b }), 0..300), 8),
                chunk in 1usize..64,
            ) {
                let mut bytes = vec![];
                let mut want = vec![];
                for (k, &(seq, left, right)) in lines.iter().enumerate() {
                    bytes.extend_from_slice(&garbage[k]);
                    let line = PairLine { seq, left, right };
                    bytes.extend_from_slice(line.encode().as_bytes());
                    want.push(line);
                }
                bytes.extend_from_slice(&garbage[lines.len()]);
                let mut splitter = LineSplitter::starting_with(b'$');
                let mut got = vec![];
                for part in bytes.chunks(chunk) {
                    splitter.push(part, |l| {
                        if let Ok(text) = l {
                            assert!(text.len() <= MAX_LINE);
                            if let Ok(p) = parse_pair(text) {
                                got.push(p);
                            }
                        }
                    });
                }
                prop_assert_eq!(got, want);
            }
        }
    }
}
