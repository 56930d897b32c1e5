//! Reading datasets: every frame of every episode into one CHW byte buffer, cut files recovered.

use std::path::{Path, PathBuf};

use crate::image::Resizer;
use crate::protobuf::decode_raw_image;

use super::*;
use crate::sample::{Action, LabelSource, SampleRecord, clip};

/// Every sample of one or more datasets, images at `side`×`side`, ready for batching.
#[derive(Debug, Clone, Default)]
pub struct SampleSet {
    /// Side of the square images after resizing (px); the networks' input size.
    pub side: usize,
    /// N × 3 × side × side bytes (CHW, the layout of the network's input).
    pub images: Vec<u8>,
    /// The training label of each sample.
    pub labels: Vec<Action>,
    /// Whose action each label is.
    pub sources: Vec<LabelSource>,
    /// π_h's action per sample, where there was one (clipped); a reference of the deviation e.
    pub human: Vec<Option<Action>>,
    /// π_s's action per sample (clipped); the other reference of e.
    pub sensor: Vec<Action>,
    /// Index into `episodes` per sample.
    pub episode: Vec<u32>,
    /// `dataset/file` of each episode read.
    pub episodes: Vec<String>,
    /// Labels that were outside [-1, 1] and were clipped.
    pub clipped: u64,
    /// Frames lost at the end of cut files.
    pub lost_frames: u64,
}

impl SampleSet {
    /// Number of samples N.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// Sample `i`'s image: 3 × side × side bytes, CHW. Panics when `i` is out of range.
    pub fn image(&self, i: usize) -> &[u8] {
        let n = 3 * self.side * self.side;
        &self.images[i * n..(i + 1) * n]
    }

    /// Reads every episode of `dirs` (D_n⁰ ∪ … ∪ D_nⁱ ∪ D_r, in order), resizing images to `side`.
    pub fn load(dirs: &[PathBuf], side: usize) -> Result<Self, DatasetError> {
        let mut set = SampleSet { side, ..Default::default() };
        for dir in dirs {
            for (file, sha256) in episode_files_with_digests(dir)? {
                set.read_episode(dir, &file, sha256.as_deref())?;
            }
        }
        if set.is_empty() {
            let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
            return Err(DatasetError::Empty(names.join(", ")));
        }
        Ok(set)
    }

    /// Keeps the samples `keep` accepts (by index, in order); returns how many were dropped.
    pub fn retain(&mut self, mut keep: impl FnMut(usize) -> bool) -> usize {
        let per_image = 3 * self.side * self.side;
        let n = self.len();
        let mut kept = 0;
        for i in 0..n {
            if !keep(i) {
                continue;
            }
            if kept != i {
                self.images.copy_within(i * per_image..(i + 1) * per_image, kept * per_image);
                self.labels[kept] = self.labels[i];
                self.sources[kept] = self.sources[i];
                self.human[kept] = self.human[i];
                self.sensor[kept] = self.sensor[i];
                self.episode[kept] = self.episode[i];
            }
            kept += 1;
        }
        self.images.truncate(kept * per_image);
        self.labels.truncate(kept);
        self.sources.truncate(kept);
        self.human.truncate(kept);
        self.sensor.truncate(kept);
        self.episode.truncate(kept);
        n - kept
    }

    /// Drops the operator's idle frames: a human label with both sticks centred, (v, ω) = (0, 0),
    /// as at the start of an episode before the operator reacts. The image shows a scene the
    /// operator drives through a moment later, so such a frame teaches "stand still here" where
    /// the next frames teach "go": a contradiction no image can resolve, and in a short
    /// demonstration it dominates the spread of v. Returns how many were dropped.
    pub fn drop_idle(&mut self) -> usize {
        let idle: Vec<bool> = (self.sources.iter().zip(&self.labels))
            .map(|(s, l)| *s == LabelSource::Human && *l == [0.0, 0.0])
            .collect();
        self.retain(|i| !idle[i])
    }

    fn read_episode(
        &mut self,
        dir: &Path,
        file: &str,
        sha256: Option<&str>,
    ) -> Result<(), DatasetError> {
        let path = dir.join(file);
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        if let Some(expected) = sha256 {
            let found = crate::digest::sha256_hex(&bytes);
            if found != expected {
                return Err(DatasetError::Digest { path, expected: expected.into(), found });
            }
        }
        let episode = self.episodes.len() as u32;
        self.episodes.push(format!("{}/{file}", dir.display()));
        let mut stream = EpisodeMessages::new(&bytes);
        let per_image = 3 * self.side * self.side;
        let mut resizer: Option<Resizer> = None;
        let mut hwc = vec![0u8; per_image];
        let mut pending: Option<u32> = None;
        loop {
            let msg = match stream.next() {
                None => break,
                Some(Ok(m)) => m,
                Some(Err(e)) => {
                    // A cut file: keep what was read, say what was lost.
                    tracing::warn!(
                        "{}: read stopped: {e}; frames before it are kept",
                        path.display()
                    );
                    break;
                }
            };
            let seq = msg.seq;
            let frame_err = |why: String| DatasetError::Frame { path: path.clone(), seq, why };
            match &*msg.topic {
                IMAGE_TOPIC => {
                    let img = decode_raw_image(&msg.data).map_err(|e| frame_err(e.to_string()))?;
                    if img.encoding != "rgb8" {
                        return Err(frame_err(format!(
                            "image encoding {} (want rgb8)",
                            img.encoding
                        )));
                    }
                    let (w, h) = (img.width as usize, img.height as usize);
                    if w == 0 || h == 0 || (img.step as usize) < 3 * w {
                        return Err(frame_err(format!(
                            "image {w}×{h} with step {} is not a valid rgb8 image",
                            img.step
                        )));
                    }
                    if resizer.as_ref().is_none_or(|r| r.source() != (w, h)) {
                        resizer = Some(Resizer::new((w, h), (self.side, self.side)));
                    }
                    if let Some(r) = resizer.as_mut() {
                        r.resize(img.data, img.step as usize, &mut hwc)
                            .map_err(|e| frame_err(e.to_string()))?;
                    }
                    if pending.is_some() {
                        self.images.truncate(self.images.len() - per_image);
                    }
                    // HWC → CHW, appended to the one buffer.
                    let plane = self.side * self.side;
                    let at = self.images.len();
                    self.images.resize(at + per_image, 0);
                    let chw = &mut self.images[at..];
                    for (p, px) in hwc.chunks_exact(3).enumerate() {
                        chw[p] = px[0];
                        chw[plane + p] = px[1];
                        chw[2 * plane + p] = px[2];
                    }
                    pending = Some(seq);
                }
                SAMPLE_TOPIC => {
                    if pending != Some(seq) {
                        return Err(frame_err("sample record without its image".into()));
                    }
                    pending = None;
                    let r: SampleRecord = serde_json::from_slice(&msg.data)
                        .map_err(|e| frame_err(format!("sample record: {e}")))?;
                    if !r.label.iter().all(|x| x.is_finite()) {
                        return Err(frame_err("label is not finite".into()));
                    }
                    let label = r.label.map(clip);
                    if label != r.label {
                        self.clipped += 1;
                    }
                    self.labels.push(label);
                    self.sources.push(r.label_source);
                    self.human.push(r.human.map(|h| h.map(clip)));
                    self.sensor.push(r.sensor.map(clip));
                    self.episode.push(episode);
                }
                _ => {}
            }
        }
        if pending.is_some() {
            self.images.truncate(self.images.len() - per_image);
            self.lost_frames += 1;
        }
        Ok(())
    }
}

/// One message of an episode file.
#[derive(Debug, Clone)]
pub struct EpisodeMessage {
    /// Its channel's topic ([`super::IMAGE_TOPIC`], …).
    pub topic: std::sync::Arc<str>,
    /// The frame's index in the episode (the MCAP `sequence`).
    pub seq: u32,
    /// The MCAP log time (ns; the frame's stamp).
    pub log_time_ns: u64,
    /// The encoded message.
    pub data: Vec<u8>,
}

/// The messages of an episode file in file order, every length bounded and each chunk's CRC
/// checked before its records are parsed. A cut file ends with the error that stopped it.
pub struct EpisodeMessages<'a> {
    records: crate::bounded::Records<'a>,
    topics: std::collections::HashMap<u16, std::sync::Arc<str>>,
}

impl<'a> EpisodeMessages<'a> {
    /// The messages of the episode file `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { records: crate::bounded::Records::file(bytes), topics: Default::default() }
    }
}

impl Iterator for EpisodeMessages<'_> {
    type Item = Result<EpisodeMessage, mcap::McapError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            match self.records.next_record()? {
                Err(e) => return Some(Err(e)),
                Ok(mcap::records::Record::Channel(c)) => {
                    self.topics.insert(c.id, c.topic.into());
                }
                Ok(mcap::records::Record::Message { header, data }) => {
                    // A message of a channel never declared is not ours to read.
                    let Some(topic) = self.topics.get(&header.channel_id).cloned() else {
                        continue;
                    };
                    return Some(Ok(EpisodeMessage {
                        topic,
                        seq: header.sequence,
                        log_time_ns: header.log_time,
                        data: data.into_owned(),
                    }));
                }
                Ok(_) => {}
            }
        }
    }
}
