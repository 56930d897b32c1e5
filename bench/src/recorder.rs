//! `ms3l bench recorder`: the dataset writer's throughput (the recorder's writer thread: frame
//! image and depth at the quick preset's 64×64, the sample record, lz4 chunks, fsync at the end)
//! against the disk's plain sequential write speed, measured in the same run on the same folder
//! with the same number of bytes.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use ms3l_formats::dataset::{DatasetWriter, EpisodeMeta, Frame};
use ms3l_schemas::{Header, LabelOrigin, PolicyDecision};
use ms3l_sim::{DepthMode, Sim, SimConfig};
use serde::Serialize;

/// The result.
#[derive(Debug, Clone, Serialize)]
pub struct RecorderBench {
    /// Frames written.
    pub frames: u64,
    /// Dataset bytes on disk.
    pub bytes: u64,
    /// Frames per second the writer sustained.
    pub frames_per_s: f64,
    /// Its MB/s (10⁶ bytes).
    pub writer_mb_s: f64,
    /// Plain sequential write + fsync of the same bytes (MB/s).
    pub disk_mb_s: f64,
    /// writer / disk.
    pub ratio: f64,
    /// Frames per second the recorder needs (30) ÷ what it sustained: the share of its budget.
    pub load_at_30fps: f64,
}

/// Writes `frames` simulator frames (64×64, modelled depth, a recorded human label each) into a
/// fresh dataset in `dir`, then the same number of bytes sequentially, and compares.
pub fn run(dir: &Path, frames: u64) -> Result<RecorderBench> {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    let path = ms3l_sim::scene::resolve("hallway")?;
    let scene = ms3l_sim::scene::load(&path)?;
    let side = 64u32;
    let config = SimConfig {
        width: side,
        height: side,
        depth_mode: DepthMode::Model,
        ..SimConfig::default()
    };
    let mut sim = Sim::new(scene, config)?;
    // A few hundred distinct frames (rendering is not what is measured), cycled.
    let distinct = 300usize.min(frames as usize).max(1);
    let n = (side * side) as usize;
    let mut images = Vec::with_capacity(distinct);
    for _ in 0..distinct {
        let (mut rgb, mut depth) = (vec![0u8; n * 3], vec![0f32; n]);
        sim.render(&mut rgb, &mut depth)?;
        let t = sim.expert_twist();
        sim.step(t);
        images.push((rgb, depth));
    }
    let data = dir.join("dataset");
    let mut writer = DatasetWriter::open(&data)?;
    let mut episode = writer.begin(EpisodeMeta { mode: "teleop".into(), ..Default::default() })?;
    let started = Instant::now();
    for i in 0..frames {
        let (rgb, depth) = &images[i as usize % distinct];
        let mut header = Header { stamp_ns: 1_000_000_000 + i * 33_333_333, ..Header::default() };
        header.derive_from_frame(&Header {
            seq: i,
            stamp_ns: header.stamp_ns,
            ..Header::default()
        });
        let decision = PolicyDecision {
            flags: PolicyDecision::RECORDED | PolicyDecision::HAS_HUMAN,
            label_source: LabelOrigin::Human.raw(),
            label_v: 0.3,
            label_omega: 0.1,
            human_v: 0.3,
            human_omega: 0.1,
            ..Default::default()
        };
        let record = ms3l_recorder::sample_record(&header, &decision)
            .context("a recorded decision gives a record")?;
        let frame = Frame {
            image: rgb,
            image_size: (side, side),
            depth: Some((depth, (side, side))),
            record: &record,
        };
        episode.write(&frame)?;
    }
    writer.finish(episode)?;
    let writer_s = started.elapsed().as_secs_f64();
    let bytes: u64 = walk_bytes(&data)?;
    // The baseline: the same bytes, 1 MiB writes, one fsync, on the same file system.
    let plain = dir.join("plain.bin");
    let chunk = vec![0xa5u8; 1 << 20];
    let started = Instant::now();
    let mut f = std::fs::File::create(&plain)?;
    let mut left = bytes;
    while left > 0 {
        let k = left.min(chunk.len() as u64) as usize;
        f.write_all(&chunk[..k])?;
        left -= k as u64;
    }
    f.sync_all()?;
    let disk_s = started.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(dir);
    let mb = bytes as f64 / 1e6;
    let frames_per_s = frames as f64 / writer_s;
    Ok(RecorderBench {
        frames,
        bytes,
        frames_per_s,
        writer_mb_s: mb / writer_s,
        disk_mb_s: mb / disk_s,
        ratio: disk_s / writer_s,
        load_at_30fps: 30.0 / frames_per_s,
    })
}

fn walk_bytes(dir: &Path) -> Result<u64> {
    let mut total = 0;
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let m = e.metadata()?;
        total += if m.is_dir() { walk_bytes(&e.path())? } else { m.len() };
    }
    Ok(total)
}
