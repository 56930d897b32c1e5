//! MCAP records through mcap's sans-io reader with every length bounded and each chunk's CRC
//! checked before any record in it is parsed. mcap's own message stream and chunk reader trust
//! the lengths written inside a chunk and allocate them up front: one flipped byte in a recorded
//! file asked for 256 GB and aborted the process, and a flipped bit in a compressed chunk could
//! decode to valid records with changed contents.

use mcap::McapError;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// The longest record (and decompressed chunk) a file of ours may hold: far above a chunk of
/// frames, far below what a damaged length asks for.
pub(crate) const RECORD_LIMIT: usize = 256 << 20;

/// The records of an MCAP file, or of one chunk record, in order; chunks are opened.
pub(crate) struct Records<'a> {
    bytes: std::borrow::Cow<'a, [u8]>,
    at: usize,
    reader: LinearReader,
}

impl<'a> Records<'a> {
    fn with(bytes: std::borrow::Cow<'a, [u8]>, magic: bool) -> Self {
        let options = LinearReaderOptions::default()
            .with_skip_start_magic(!magic)
            .with_skip_end_magic(!magic)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT);
        Self { bytes, at: 0, reader: LinearReader::new_with_options(options) }
    }

    /// A whole file, magic bytes included.
    pub(crate) fn file(bytes: &'a [u8]) -> Self {
        Self::with(bytes.into(), true)
    }

    /// The records inside one chunk record (its opcode's body as read from the file).
    pub(crate) fn chunk(body: &[u8]) -> Self {
        let mut record = Vec::with_capacity(9 + body.len());
        record.push(mcap::records::op::CHUNK);
        record.extend_from_slice(&(body.len() as u64).to_le_bytes());
        record.extend_from_slice(body);
        Self::with(record.into(), false)
    }

    /// The next record, parsed and owned; `None` at the end.
    pub(crate) fn next_record(&mut self) -> Option<Result<Record<'static>, McapError>> {
        loop {
            match self.reader.next_event()? {
                Err(e) => return Some(Err(e)),
                Ok(LinearReadEvent::ReadRequest(n)) => {
                    let n = n.min(self.bytes.len() - self.at);
                    self.reader.insert(n).copy_from_slice(&self.bytes[self.at..self.at + n]);
                    self.reader.notify_read(n);
                    self.at += n;
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(Record::into_owned));
                }
            }
        }
    }
}
