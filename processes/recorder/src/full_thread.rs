//! The full log on a thread of its own.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc;

use ms3l_ipc::Message;
use ms3l_schemas::*;

use crate::Refused;

use ms3l_formats::full::{
    FullLogError, FullLogOptions, FullLogSummary, FullLogWriter, HEADER_BYTES, type_name,
};

/// Work for the log thread.
enum Entry {
    Message { topic: &'static str, type_name: String, bytes: Vec<u8> },
    Image { topic: &'static str, header: ImageHeader, pixels: Vec<u8> },
}

impl Entry {
    fn bytes(&self) -> usize {
        match self {
            Entry::Message { bytes, .. } => bytes.len(),
            Entry::Image { pixels, .. } => pixels.len(),
        }
    }
}

/// A [`FullLogWriter`] on a thread of its own: the receiving thread copies each sample out of
/// shared memory into a queue (so the sample is released at once) and never waits for the disk.
/// When the writer falls behind by the queue's bytes or entries, samples are dropped and counted.
pub struct FullLogThread {
    jobs: Option<mpsc::SyncSender<Entry>>,
    /// Pixel buffers the thread is done with, reused so a frame costs no allocation.
    spare: mpsc::Receiver<Vec<u8>>,
    queued: Arc<AtomicUsize>,
    max_queued_bytes: usize,
    dropped: AtomicU64,
    handle: Option<std::thread::JoinHandle<Result<FullLogSummary, FullLogError>>>,
}

impl FullLogThread {
    /// Opens the log in `dir` here (so a bad folder is an error now, not later) and starts the
    /// thread, with room for `max_queued_bytes` of samples (at least one frame) waiting to be
    /// written.
    pub fn spawn(
        dir: &Path,
        options: FullLogOptions,
        max_queued_bytes: usize,
    ) -> Result<Self, FullLogError> {
        let mut writer = FullLogWriter::create(dir, options)?;
        let (jobs, inbox) = mpsc::sync_channel::<Entry>(4096);
        let (give_back, spare) = mpsc::channel::<Vec<u8>>();
        let queued = Arc::new(AtomicUsize::new(0));
        let in_queue = queued.clone();
        let handle = std::thread::Builder::new()
            .name("full-log".into())
            .spawn(move || {
                while let Ok(entry) = inbox.recv() {
                    in_queue.fetch_sub(entry.bytes(), Ordering::Relaxed);
                    let written = match entry {
                        Entry::Message { topic, type_name, bytes } => {
                            writer.raw_message(topic, &type_name, &bytes)
                        }
                        Entry::Image { topic, header, pixels } => {
                            let written = writer.image(topic, &header, &pixels);
                            let _ = give_back.send(pixels);
                            written
                        }
                    };
                    match written {
                        Ok(()) => {}
                        // One malformed sample from another process is skipped, not the log.
                        Err(e @ FullLogError::Sample { .. }) => {
                            tracing::warn!(error = %e, "full log: sample skipped");
                        }
                        // The disk or the MCAP writer failed: what was synced stays readable.
                        Err(e) => return Err(e),
                    }
                }
                writer.finish()
            })
            .map_err(|source| FullLogError::Io { path: dir.to_path_buf(), source })?;
        Ok(Self {
            jobs: Some(jobs),
            spare,
            queued,
            max_queued_bytes,
            dropped: AtomicU64::new(0),
            handle: Some(handle),
        })
    }

    fn queue(&self, entry: Entry) -> Result<(), Refused> {
        let Some(jobs) = self.jobs.as_ref() else { return Err(Refused::Gone) };
        let bytes = entry.bytes();
        // One sample is always admitted into an empty queue, so a frame larger than the limit
        // is still logged when the writer keeps up.
        let queued = self.queued.load(Ordering::Relaxed);
        if queued > 0 && queued + bytes > self.max_queued_bytes {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return Err(Refused::Full);
        }
        self.queued.fetch_add(bytes, Ordering::Relaxed);
        jobs.try_send(entry).map_err(|e| {
            self.queued.fetch_sub(bytes, Ordering::Relaxed);
            match e {
                mpsc::TrySendError::Full(_) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                    Refused::Full
                }
                mpsc::TrySendError::Disconnected(_) => Refused::Gone,
            }
        })
    }

    /// Queues one fixed-size sample (`header` as received).
    pub fn message<M: Message>(&self, header: &Header, msg: &M) -> Result<(), Refused> {
        let mut bytes = Vec::with_capacity(HEADER_BYTES + size_of::<M>());
        bytes.extend_from_slice(bytemuck::bytes_of(header));
        bytes.extend_from_slice(bytemuck::bytes_of(msg));
        self.queue(Entry::Message { topic: M::TOPIC.name, type_name: type_name::<M>(), bytes })
    }

    /// Queues one frame of `topic` (e.g. `topics::CAMERA_LEFT.name`): its header and pixels, as
    /// `ImageSample::header` and `ImageSample::pixels` give them. The pixels are copied here, so
    /// the sample can be dropped right after.
    pub fn image(
        &self,
        topic: &'static str,
        header: &ImageHeader,
        pixels: &[u8],
    ) -> Result<(), Refused> {
        let mut buf = self.spare.try_recv().unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(&pixels[..header.payload_bytes().min(pixels.len())]);
        self.queue(Entry::Image { topic, header: *header, pixels: buf })
    }

    /// Samples dropped because the writer was behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Writes what is queued, closes the file and says what was written (or why writing
    /// stopped: the files keep what was synced before the error).
    pub fn finish(mut self) -> Result<FullLogSummary, FullLogError> {
        self.jobs = None;
        match self.handle.take().map(std::thread::JoinHandle::join) {
            Some(Ok(result)) => result,
            Some(Err(_)) => Err(FullLogError::Io {
                path: PathBuf::new(),
                source: std::io::Error::other("the full-log thread panicked"),
            }),
            None => Ok(FullLogSummary::default()),
        }
    }
}

impl Drop for FullLogThread {
    fn drop(&mut self) {
        // Closing the queue ends the thread after what was queued; the file is closed properly.
        self.jobs = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_formats::full::FullLogReader;

    const W: u32 = 40;
    const H: u32 = 30;

    fn frame_header(seq: u64) -> Header {
        Header {
            stamp_ns: 1_000_000_000 + seq * 33_333_333,
            seq,
            sim_time_ns: seq * 33_333_333,
            flags: Header::SIMULATED,
            ..Default::default()
        }
    }

    #[test]
    fn the_thread_logs_what_the_receiving_thread_hands_it() {
        let dir = std::env::temp_dir().join(format!("ms3l-full-thread-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let log = FullLogThread::spawn(&dir, FullLogOptions::default(), 64 << 20).unwrap();
        let mut expected = 0;
        for i in 0..10u64 {
            let born = frame_header(i);
            let rgb = vec![i as u8; (W * H * 3) as usize];
            log.image("camera/left", &ImageHeader::packed(born, W, H, ImageEncoding::Rgb8), &rgb)
                .unwrap();
            log.message(&born, &UltrasonicRanges { left_m: 1.0, ..Default::default() }).unwrap();
            expected += 2;
        }
        // A frame whose header does not describe its pixels is skipped; the log goes on.
        let bad = ImageHeader::packed(frame_header(10), W, H, ImageEncoding::Rgb8);
        log.image("camera/left", &bad, &[1, 2, 3]).unwrap();
        log.message(&frame_header(11), &UltrasonicRanges::default()).unwrap();
        expected += 1;
        assert_eq!(log.dropped(), 0);
        let summary = log.finish().unwrap();
        assert_eq!(summary.samples.values().sum::<u64>(), expected);
        let samples: Vec<_> = FullLogReader::open(&dir).unwrap().map(|s| s.unwrap()).collect();
        assert_eq!(samples.len() as u64, expected);
        let last = samples.iter().rfind(|s| s.topic == "camera/left").unwrap();
        assert_eq!(last.image().unwrap().1, &vec![9u8; (W * H * 3) as usize][..]);
        let sonar = samples.iter().find(|s| s.topic == "ultrasonic/ranges").unwrap();
        assert_eq!(sonar.message::<UltrasonicRanges>().unwrap().1.left_m, 1.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
