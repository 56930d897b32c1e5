//! Tests of the full log.

use super::*;
use std::collections::HashMap;
use std::fs::File;
use std::path::PathBuf;

use crate::protobuf::decode_raw_image;
use mcap::records::{self, Record, op};

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ms3l-full-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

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

/// What was written, as the reader should give it back: (topic, log time, bytes).
type Expected = Vec<(String, u64, Vec<u8>)>;

/// Writes `frames` frames the way `ms3l-sim` publishes them (left, depth of that frame, base
/// state and truth derived from it, tele-op and sonar born with it), with the base state
/// written *before* the frame it is stamped with to exercise the reorder window.
fn write_frames(w: &mut FullLogWriter, frames: u64) -> Expected {
    let mut expected = Vec::new();
    for i in 0..frames {
        let born = frame_header(i);
        let rgb: Vec<u8> = (0..W * H * 3).map(|p| (p as u64 * 7 + i * 13) as u8).collect();
        let left = ImageHeader::packed(born, W, H, ImageEncoding::Rgb8);
        let mut derived = Header { seq: i, ..born };
        derived.derive_from_frame(&born);
        let depth_values: Vec<f32> = (0..W * H)
            .map(|p| if p % 17 == 0 { f32::NAN } else { 0.5 + (p + i as u32) as f32 * 0.01 })
            .collect();
        let depth = ImageHeader::packed(derived, W, H, ImageEncoding::Depth32F);
        let state = BaseState { x_m: i as f64 * 0.1, v_mps: 0.3, ..Default::default() };
        // Born 10 ms before the frame but logged after it: the reader must put it first.
        let mut late_state = derived;
        late_state.stamp_ns -= 10_000_000;
        w.image("camera/left", &left, &rgb).unwrap();
        w.image("camera/depth", &depth, bytemuck::cast_slice(&depth_values)).unwrap();
        let teleop = TeleopCmd { linear: 0.5, angular: -0.1, deadman: 1, ..Default::default() };
        w.message(&born, &teleop).unwrap();
        w.message(&late_state, &state).unwrap();
        let bytes = |h: &ImageHeader, px: &[u8]| {
            let mut b = bytemuck::bytes_of(h).to_vec();
            b.extend_from_slice(px);
            b
        };
        expected.push(("camera/left".into(), born.stamp_ns, bytes(&left, &rgb)));
        expected.push((
            "camera/depth".into(),
            born.stamp_ns,
            bytes(&depth, bytemuck::cast_slice(&depth_values)),
        ));
        expected.push(("teleop/cmd".into(), born.stamp_ns, {
            let mut b = bytemuck::bytes_of(&born).to_vec();
            b.extend_from_slice(bytemuck::bytes_of(&teleop));
            b
        }));
        expected.push(("base/state".into(), late_state.stamp_ns, {
            let mut b = bytemuck::bytes_of(&late_state).to_vec();
            b.extend_from_slice(bytemuck::bytes_of(&state));
            b
        }));
    }
    expected
}

fn read_all(path: &Path) -> (Vec<LoggedSample>, Vec<Cut>) {
    let mut reader = FullLogReader::open(path).unwrap();
    let samples: Vec<LoggedSample> = reader.by_ref().map(|s| s.unwrap()).collect();
    (samples, reader.cuts().to_vec())
}

fn sorted(mut expected: Expected) -> Expected {
    // Stable: equal stamps keep the written order, as the reader keeps it.
    expected.sort_by_key(|(_, t, _)| *t);
    expected
}

#[test]
fn every_sample_comes_back_byte_identical_in_log_time_order() {
    let dir = scratch("roundtrip");
    let mut w = FullLogWriter::create(&dir, FullLogOptions::default()).unwrap();
    let expected = sorted(write_frames(&mut w, 6));
    let summary = w.finish().unwrap();
    assert_eq!(summary.files.len(), 1);
    assert_eq!(summary.samples["camera/left"], 6);
    assert_eq!(summary.samples.values().sum::<u64>(), 24);
    let (samples, cuts) = read_all(&dir);
    assert_eq!(cuts, Vec::new());
    let got: Expected =
        samples.iter().map(|s| (s.topic.clone(), s.log_time_ns, s.bytes.clone())).collect();
    assert_eq!(got.len(), expected.len());
    assert!(got == expected, "samples differ from what was written");
    // Typed access.
    let (h, state) = samples[0].message::<BaseState>().unwrap();
    assert_eq!((h.seq, state.x_m), (0, 0.0));
    let depth = samples.iter().find(|s| s.topic == "camera/depth").unwrap();
    let (image, px) = depth.image().unwrap();
    assert_eq!(image.encoding().unwrap(), ImageEncoding::Depth32F);
    let values: Vec<f32> =
        px.chunks_exact(4).map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]])).collect();
    assert!(values[0].is_nan() && values[1] == 0.5 + 0.01);
    assert_eq!(image.header.source_frame().map(|f| f.0), Some(0));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_file_is_a_foxglove_image_log_with_the_format_declared() {
    let dir = scratch("foxglove");
    let mut w = FullLogWriter::create(&dir, FullLogOptions::default()).unwrap();
    write_frames(&mut w, 2);
    let summary = w.finish().unwrap();
    let bytes = std::fs::read(&summary.files[0]).unwrap();
    let summary_section = mcap::Summary::read(&bytes).unwrap().unwrap();
    let topics: Vec<(&str, &str)> = summary_section
        .channels
        .values()
        .map(|c| (c.topic.as_str(), c.schema.as_ref().map_or("", |s| s.name.as_str())))
        .collect();
    assert!(topics.contains(&("/camera/left", "foxglove.RawImage")), "{topics:?}");
    assert!(topics.contains(&("/camera/depth", "foxglove.RawImage")), "{topics:?}");
    assert!(topics.contains(&("/raw/base/state", "ms3l::BaseState")), "{topics:?}");
    assert!(topics.contains(&("/raw/camera/left", "ms3l::ImageHeader")), "{topics:?}");
    let depth = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .find(|m| m.channel.topic == "/camera/depth")
        .unwrap();
    let image = decode_raw_image(&depth.data).unwrap();
    assert_eq!((image.encoding, image.step, image.width), ("32FC1", W * 4, W));
    let index = &summary_section.metadata_indexes;
    assert_eq!(index.iter().filter(|m| m.name == RECORDING_METADATA).count(), 1);
    let meta = mcap::read::metadata(&bytes, &index[0]).unwrap();
    let v: serde_json::Value = serde_json::from_str(&meta.metadata["json"]).unwrap();
    assert_eq!(v["format"], 1);
    assert!(v["topics"].as_array().unwrap().iter().any(|t| t["type"] == "ms3l::SimTruth"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// (start, end) of every top-level chunk record, found by walking the records.
fn chunk_spans(file: &[u8]) -> Vec<(usize, usize)> {
    let mut chunks = Vec::new();
    let mut at = 8;
    while at + 9 <= file.len() {
        let len = u64::from_le_bytes(file[at + 1..at + 9].try_into().unwrap()) as usize;
        if file[at] == op::CHUNK {
            chunks.push((at, at + 9 + len));
        }
        if file[at] == op::DATA_END {
            break;
        }
        at += 9 + len;
    }
    chunks
}

#[test]
fn a_file_cut_mid_chunk_yields_the_complete_chunks() {
    let dir = scratch("cut");
    let options = FullLogOptions { chunk_bytes: 16 << 10, ..Default::default() };
    let mut w = FullLogWriter::create(&dir, options).unwrap();
    let expected = write_frames(&mut w, 20);
    let summary = w.finish().unwrap();
    let path = &summary.files[0];
    let full = std::fs::read(path).unwrap();
    let chunks = chunk_spans(&full);
    assert!(chunks.len() > 4, "{} chunks", chunks.len());
    // Cut in the middle of the 4th chunk: the first three are whole.
    let (start, end) = chunks[3];
    let cut_at = (start + end) / 2;
    std::fs::write(path, &full[..cut_at]).unwrap();
    let (samples, cuts) = read_all(&dir);
    assert_eq!(cuts.len(), 1, "{cuts:?}");
    assert_eq!(cuts[0].unreadable_bytes, (cut_at - start) as u64, "{cuts:?}");
    assert_eq!(cuts[0].offset, start as u64);
    assert!(cuts[0].path == *path);
    // Independently: the samples the three whole chunks hold (a frame is its header and
    // pixel messages; a header whose pixels are in the lost chunk is no sample).
    let mut topics = HashMap::new();
    let (mut whole, mut open_header) = (0usize, false);
    for &(s, e) in &chunks[..3] {
        let Record::Chunk { header, data } =
            mcap::parse_record(op::CHUNK, &full[s + 9..e]).unwrap()
        else {
            panic!("not a chunk")
        };
        for r in mcap::read::ChunkReader::new(header, &data).unwrap() {
            match r.unwrap() {
                Record::Channel(c) => {
                    topics.insert(c.id, c.metadata[LAYOUT_KEY].clone());
                }
                Record::Message { header, .. } => match topics[&header.channel_id].as_str() {
                    "image_header" => open_header = true,
                    "image_pixels" => {
                        whole += 1;
                        open_header = false;
                    }
                    _ => whole += 1,
                },
                _ => {}
            }
        }
    }
    assert_eq!(samples.len(), whole);
    assert_eq!(cuts[0].lost_frames, u64::from(open_header), "{cuts:?}");
    // And they are the first ones written, byte for byte.
    let mut positions: Vec<usize> = samples
        .iter()
        .map(|s| {
            expected
                .iter()
                .position(|(t, time, b)| *t == s.topic && *time == s.log_time_ns && *b == s.bytes)
                .unwrap()
        })
        .collect();
    positions.sort();
    assert!(positions.iter().copied().eq(0..whole), "{positions:?}");
    // A file that ends exactly after a chunk (a writer killed between chunks) is read whole
    // up to there, with nothing unreadable.
    std::fs::write(path, &full[..chunks[3].0]).unwrap();
    let (again, cuts) = read_all(&dir);
    assert_eq!((cuts.len(), cuts[0].unreadable_bytes), (1, 0), "{cuts:?}");
    assert!(again.len() <= samples.len());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_damaged_chunk_is_skipped_and_the_rest_still_reads() {
    let dir = scratch("crc");
    let options = FullLogOptions { chunk_bytes: 16 << 10, ..Default::default() };
    let mut w = FullLogWriter::create(&dir, options).unwrap();
    let expected = write_frames(&mut w, 10);
    let path = w.finish().unwrap().files[0].clone();
    let mut bytes = std::fs::read(&path).unwrap();
    // Flip a byte in the middle of the third chunk's compressed data (bit rot).
    let chunks = chunk_spans(&bytes);
    assert!(chunks.len() > 4, "{} chunks", chunks.len());
    let (start, end) = chunks[2];
    bytes[(start + end) / 2] ^= 0xff;
    std::fs::write(&path, &bytes).unwrap();
    let (samples, cuts) = read_all(&dir);
    assert_eq!(cuts.len(), 1, "{cuts:?}");
    assert_eq!(cuts[0].unreadable_bytes, (end - start) as u64, "{cuts:?}");
    assert!(cuts[0].why.contains(&format!("chunk at byte {start}")), "{cuts:?}");
    assert!(samples.len() < expected.len() && samples.len() > expected.len() / 3);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_folder_is_read_across_files_in_order() {
    let dir = scratch("rotate");
    let options = FullLogOptions { chunk_bytes: 8 << 10, file_bytes: 40 << 10 };
    let mut w = FullLogWriter::create(&dir, options).unwrap();
    let expected = sorted(write_frames(&mut w, 20));
    let summary = w.finish().unwrap();
    assert!(summary.files.len() > 2, "{:?}", summary.files);
    let (samples, cuts) = read_all(&dir);
    assert!(cuts.is_empty(), "{cuts:?}");
    let got: Expected = samples.into_iter().map(|s| (s.topic, s.log_time_ns, s.bytes)).collect();
    assert!(got == expected, "{} of {} samples", got.len(), expected.len());
    // A second writer in the same folder continues the numbering.
    let w = FullLogWriter::create(&dir, options).unwrap();
    let next = w.path().unwrap().to_path_buf();
    assert!(next > *summary.files.last().unwrap(), "{}", next.display());
    drop(w);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn another_format_or_another_mcap_is_refused_naming_the_file() {
    let dir = scratch("version");
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, profile: &str, format: &str| {
        let path = dir.join(name);
        let mut mcap = mcap::WriteOptions::new()
            .profile(profile)
            .create(std::io::BufWriter::new(File::create(&path).unwrap()))
            .unwrap();
        mcap.write_metadata(&records::Metadata {
            name: RECORDING_METADATA.into(),
            metadata: BTreeMap::from([(
                "json".to_string(),
                format!(r#"{{"format": {format}, "topics": []}}"#),
            )]),
        })
        .unwrap();
        mcap.finish().unwrap();
        path
    };
    let v2 = write("full-000000.mcap", PROFILE, "2");
    let err = FullLogReader::open(&v2).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, FullLogError::Version { .. }), "{text}");
    assert!(text.contains("full-000000.mcap") && text.contains("format 2"), "{text}");
    // In a folder, the bad file is found before anything is read.
    let err = FullLogReader::open(&dir).unwrap_err().to_string();
    assert!(err.contains("full-000000.mcap"), "{err}");
    let other = write("episode.mcap", "", "1");
    let err = FullLogReader::open(&other).unwrap_err().to_string();
    assert!(err.contains("episode.mcap") && err.contains("not an ms3l full log"), "{err}");
    std::fs::write(dir.join("junk.mcap"), b"hello world").unwrap();
    let err = FullLogReader::open(&dir.join("junk.mcap")).unwrap_err().to_string();
    assert!(err.contains("junk.mcap") && err.contains("not an MCAP file"), "{err}");
    let err = FullLogReader::open(&scratch("empty-missing")).unwrap_err().to_string();
    assert!(err.contains("empty-missing"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_frame_whose_header_does_not_fit_its_pixels_is_refused() {
    let dir = scratch("badframe");
    let mut w = FullLogWriter::create(&dir, FullLogOptions::default()).unwrap();
    let h = ImageHeader::packed(frame_header(3), W, H, ImageEncoding::Rgb8);
    let err = w.image("camera/left", &h, &[0u8; 10]).unwrap_err().to_string();
    assert!(err.contains("camera/left") && err.contains("frame 3"), "{err}");
    drop(w);
    std::fs::remove_dir_all(&dir).unwrap();
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// A full log with a byte flipped anywhere and its end cut anywhere yields only samples
        /// that were written (byte for byte) and says where it stopped, or is refused naming the
        /// file: never a panic, never an abort.
        #[test]
        fn a_damaged_full_log_yields_only_what_was_written_or_is_refused(
            at in any::<usize>(),
            flip in 1u8..=255,
            keep in 0.0f64..=1.0,
        ) {
            let dir = scratch(&format!("prop-{at}-{flip}"));
            let options = FullLogOptions { chunk_bytes: 8 << 10, ..Default::default() };
            let mut w = FullLogWriter::create(&dir, options).unwrap();
            let expected = write_frames(&mut w, 6);
            let path = w.finish().unwrap().files[0].clone();
            let mut bytes = std::fs::read(&path).unwrap();
            let at = at % bytes.len();
            bytes[at] ^= flip;
            bytes.truncate((bytes.len() as f64 * keep) as usize);
            std::fs::write(&path, &bytes).unwrap();
            match FullLogReader::open(&dir) {
                Ok(reader) => {
                    for sample in reader {
                        match sample {
                            Ok(s) => prop_assert!(
                                expected.iter().any(|(t, time, b)| *t == s.topic
                                    && *time == s.log_time_ns
                                    && *b == s.bytes),
                                "a {} sample at {} was never written",
                                s.topic,
                                s.log_time_ns
                            ),
                            Err(e) => {
                                let e = e.to_string();
                                prop_assert!(e.contains(&dir.display().to_string()), "{}", e);
                                break;
                            }
                        }
                    }
                }
                Err(e) => {
                    let e = e.to_string();
                    prop_assert!(e.contains(&dir.display().to_string()), "{}", e);
                }
            }
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }
}
