use super::*;
use crate::protobuf::decode_raw_image;
use crate::sample::{LabelSource, SampleRecord, clip};

pub(crate) fn record(i: u64, source: LabelSource) -> SampleRecord {
    let v = (i as f32 * 0.1).sin();
    SampleRecord {
        frame_seq: i,
        stamp_ns: 1_000_000_000 + i * 33_333_333,
        mode: "teleop".into(),
        label: [v, -v * 1.5],
        label_source: source,
        human: (source == LabelSource::Human).then_some([v, -v]),
        human_from: None,
        sensor: [1.0, 0.0],
        sensor_state: "DepthForward".into(),
        sensor_reason: "Clear".into(),
        nav: None,
        executed: [v, -v],
        executed_source: "human".into(),
        p_record: None,
        deviation: None,
        sonar_m: [Some(1.5), None],
    }
}

fn image(i: u64, w: u32, h: u32) -> Vec<u8> {
    (0..w * h * 3).map(|k| ((k as u64 * 7 + i * 13) % 251) as u8).collect()
}

pub(crate) fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ms3l-ds-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn write_episode(dir: &Path, frames: u64, source: LabelSource, side: u32) -> EpisodeEntry {
    let mut ds = DatasetWriter::open(dir).unwrap();
    ds.set_chunk_bytes(64 << 10);
    let mut ep = ds.begin(EpisodeMeta { mode: "teleop".into(), ..Default::default() }).unwrap();
    let depth = vec![2.5f32; 16];
    for i in 0..frames {
        let img = image(i, side, side);
        let r = record(i, source);
        let f = Frame {
            image: &img,
            image_size: (side, side),
            depth: Some((&depth, (4, 4))),
            record: &r,
        };
        ep.write(&f).unwrap();
    }
    ds.finish(ep).unwrap()
}

#[test]
fn round_trip_keeps_images_and_labels() {
    let d = dir("rt");
    let entry = write_episode(&d, 5, LabelSource::Human, 8);
    assert_eq!(entry.frames, 5);
    assert_eq!(entry.labels[&LabelSource::Human], 5);
    assert_eq!(entry.depth_size, Some([4, 4]));
    let set = SampleSet::load(std::slice::from_ref(&d), 8).unwrap();
    assert_eq!(set.len(), 5);
    for i in 0..5u64 {
        let r = record(i, LabelSource::Human);
        assert_eq!(set.labels[i as usize], r.label.map(clip));
        assert_eq!(set.human[i as usize], r.human);
        // CHW of the HWC image written.
        let hwc = image(i, 8, 8);
        let chw = set.image(i as usize);
        for p in 0..64 {
            for c in 0..3 {
                assert_eq!(chw[c * 64 + p], hwc[p * 3 + c]);
            }
        }
    }
    assert!(set.labels.iter().all(|l| l.iter().all(|x| (-1.0..=1.0).contains(x))));
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn non_finite_optional_values_are_stored_as_absent_and_bad_labels_refused() {
    let d = dir("nan");
    let mut ds = DatasetWriter::open(&d).unwrap();
    let mut ep = ds.begin(EpisodeMeta::default()).unwrap();
    let img = image(0, 4, 4);
    let mut r = record(0, LabelSource::Sensor);
    r.nav = Some([f32::NAN, 0.0]);
    r.p_record = Some(f32::NAN);
    ep.write(&Frame { image: &img, image_size: (4, 4), depth: None, record: &r }).unwrap();
    r.label = [f32::INFINITY, 0.0];
    let e = ep.write(&Frame { image: &img, image_size: (4, 4), depth: None, record: &r });
    assert!(e.unwrap_err().to_string().contains("frame 1: a label is not finite"));
    ds.finish(ep).unwrap();
    let set = SampleSet::load(std::slice::from_ref(&d), 4).unwrap();
    assert_eq!(set.len(), 1);
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn datasets_aggregate_and_resize() {
    let (a, b) = (dir("agg-a"), dir("agg-b"));
    write_episode(&a, 4, LabelSource::Human, 16);
    write_episode(&a, 3, LabelSource::Human, 16);
    write_episode(&b, 6, LabelSource::Sensor, 16);
    let index = DatasetIndex::read(&a).unwrap();
    assert_eq!(index.episodes.len(), 2);
    assert_eq!(index.episodes[1].file, "episode-0001.mcap");
    let set = SampleSet::load(&[a.clone(), b.clone()], 8).unwrap();
    assert_eq!(set.len(), 13);
    assert_eq!(set.episodes.len(), 3);
    assert_eq!(set.sources.iter().filter(|s| **s == LabelSource::Sensor).count(), 6);
    assert_eq!(set.images.len(), 13 * 3 * 8 * 8);
    assert_eq!(set.image(12).len(), 3 * 8 * 8);
    std::fs::remove_dir_all(a).unwrap();
    std::fs::remove_dir_all(b).unwrap();
}

#[test]
fn idle_operator_frames_are_dropped_with_their_images() {
    let (a, b) = (dir("idle-a"), dir("idle-b"));
    // Frame 0's label is (0, 0): idle for the operator, a real label for π_s.
    write_episode(&a, 5, LabelSource::Human, 8);
    write_episode(&b, 4, LabelSource::Sensor, 8);
    let full = SampleSet::load(&[a.clone(), b.clone()], 8).unwrap();
    let mut set = full.clone();
    assert_eq!(set.drop_idle(), 1);
    assert_eq!(set.len(), 8);
    assert_eq!(set.images.len(), 8 * 3 * 8 * 8);
    // Everything after the dropped frame moved up by one, each field with its image.
    for i in 0..8 {
        assert_eq!(set.image(i), full.image(i + 1), "image {i}");
        assert_eq!(set.labels[i], full.labels[i + 1]);
        assert_eq!(set.sources[i], full.sources[i + 1]);
        assert_eq!(set.episode[i], full.episode[i + 1]);
        assert_eq!(set.human[i], full.human[i + 1]);
    }
    assert_eq!(set.sources[4], LabelSource::Sensor);
    assert_eq!(set.labels[4], [0.0, 0.0], "π_s's stop stays");
    assert_eq!(set.drop_idle(), 0);
    let mut odd = full.clone();
    assert_eq!(odd.retain(|i| i % 2 == 1), 5);
    assert_eq!(odd.image(3), full.image(7));
    std::fs::remove_dir_all(a).unwrap();
    std::fs::remove_dir_all(b).unwrap();
}

#[test]
fn a_cut_file_keeps_its_frames_and_an_unindexed_file_is_found() {
    let d = dir("cut");
    write_episode(&d, 40, LabelSource::Human, 64);
    // Simulate a recorder that died: the file is cut and the index never mentions it.
    std::fs::remove_file(d.join(INDEX_FILE)).unwrap();
    let path = d.join("episode-0000.mcap");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let set = SampleSet::load(std::slice::from_ref(&d), 64).unwrap();
    // 40 frames of ~12.5 kB in 64 kB chunks: the complete chunks before the cut survive.
    assert!((20..40).contains(&set.len()), "{} frames kept", set.len());
    assert_eq!(set.labels[19], record(19, LabelSource::Human).label.map(clip));
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn depth_is_stored_in_millimetres_with_zero_for_invalid() {
    assert_eq!(depth_to_mm(2.5), 2500);
    assert_eq!(depth_to_mm(0.0004), 0);
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1.0, 70.0] {
        assert_eq!(depth_to_mm(bad), 0, "{bad}");
    }
    // And the depth channel decodes as 16UC1 with those values.
    let d = dir("depth");
    write_episode(&d, 1, LabelSource::Human, 8);
    let bytes = std::fs::read(d.join("episode-0000.mcap")).unwrap();
    let stream = mcap::MessageStream::new(&bytes).unwrap();
    let depth: Vec<_> =
        stream.map(|m| m.unwrap()).filter(|m| m.channel.topic == DEPTH_TOPIC).collect();
    assert_eq!(depth.len(), 1);
    let img = decode_raw_image(&depth[0].data).unwrap();
    assert_eq!((img.encoding, img.width, img.step), ("16UC1", 4, 8));
    assert_eq!(u16::from_le_bytes([img.data[0], img.data[1]]), 2500);
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn bad_index_names_file_and_line() {
    let d = dir("badidx");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join(INDEX_FILE), "{\n  \"format\": 1,\n  \"episodes\": [ oops ]\n}").unwrap();
    let e = SampleSet::load(std::slice::from_ref(&d), 8).unwrap_err().to_string();
    assert!(e.contains("index.json") && e.contains("line 3"), "{e}");
    std::fs::remove_dir_all(d).unwrap();
}

#[test]
fn a_refused_frame_writes_nothing() {
    let d = dir("refused");
    let mut ds = DatasetWriter::open(&d).unwrap();
    let mut ep = ds.begin(EpisodeMeta::default()).unwrap();
    let img = image(0, 4, 4);
    let depth = vec![1.0f32; 4];
    let r = record(0, LabelSource::Human);
    let good = Frame { image: &img, image_size: (4, 4), depth: Some((&depth, (2, 2))), record: &r };
    ep.write(&good).unwrap();
    // A depth map that lies about its size, then one of another size: both refused.
    let short = Frame { depth: Some((&depth[..3], (2, 2))), ..good };
    assert!(ep.write(&short).unwrap_err().to_string().contains("depth size does not match"));
    let big = vec![1.0f32; 9];
    let other = Frame { depth: Some((&big, (3, 3))), ..good };
    assert!(ep.write(&other).unwrap_err().to_string().contains("depth size changed"));
    ep.write(&good).unwrap();
    ds.finish(ep).unwrap();
    // Exactly two frames of each channel, with contiguous sequences.
    let bytes = std::fs::read(d.join("episode-0000.mcap")).unwrap();
    let messages: Vec<_> = mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).collect();
    for topic in [IMAGE_TOPIC, DEPTH_TOPIC, SAMPLE_TOPIC] {
        let seqs: Vec<u32> =
            messages.iter().filter(|m| m.channel.topic == topic).map(|m| m.sequence).collect();
        assert_eq!(seqs, [0, 1], "{topic}");
    }
    let set = SampleSet::load(std::slice::from_ref(&d), 4).unwrap();
    assert_eq!((set.len(), set.lost_frames), (2, 0));
    std::fs::remove_dir_all(d).unwrap();
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// An episode file with a byte flipped and its end cut off anywhere, with or without
        /// its index entry, loads what is intact (never a frame that was not written, never
        /// more than were) or is refused naming the file or its folder: never a panic.
        #[test]
        fn a_damaged_episode_loads_what_is_intact_or_is_refused_naming_the_file(
            at in any::<usize>(),
            flip in 1u8..=255,
            keep in 0.0f64..=1.0,
            indexed in any::<bool>(),
        ) {
            let d = dir(&format!("prop-{at}-{flip}"));
            write_episode(&d, 12, LabelSource::Human, 16);
            let path = d.join("episode-0000.mcap");
            let mut bytes = std::fs::read(&path).unwrap();
            let at = at % bytes.len();
            bytes[at] ^= flip;
            bytes.truncate((bytes.len() as f64 * keep) as usize);
            std::fs::write(&path, &bytes).unwrap();
            if !indexed {
                std::fs::remove_file(d.join(INDEX_FILE)).unwrap();
            }
            let written: Vec<_> = (0..12).map(|i| record(i, LabelSource::Human).label.map(clip)).collect();
            match SampleSet::load(std::slice::from_ref(&d), 16) {
                Ok(set) => {
                    prop_assert!(set.len() <= 12);
                    for label in &set.labels {
                        prop_assert!(written.contains(label), "{:?} was never written", label);
                    }
                }
                Err(e) => {
                    let e = e.to_string();
                    // The file, its index, or the folder when nothing in it was readable.
                    prop_assert!(e.contains(&d.display().to_string()), "{}", e);
                }
            }
            std::fs::remove_dir_all(&d).unwrap();
        }
    }
}

#[test]
fn an_episode_changed_after_it_was_closed_is_refused_by_its_digest_naming_the_file() {
    let d = dir("digest");
    let entry = write_episode(&d, 6, LabelSource::Human, 8);
    let path = d.join(&entry.file);
    let sha = entry.sha256.clone().expect("the index keeps a digest");
    assert_eq!(sha, crate::digest::sha256_file(&path).unwrap());
    assert_eq!(DatasetIndex::read(&d).unwrap().episodes[0].sha256, Some(sha.clone()));
    // One byte of the summary at the end (past every chunk, so the chunk CRCs do not see it).
    let mut bytes = std::fs::read(&path).unwrap();
    let at = bytes.len() - 20;
    bytes[at] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    let e = SampleSet::load(std::slice::from_ref(&d), 8).unwrap_err();
    assert!(matches!(e, DatasetError::Digest { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains(&entry.file) && msg.contains(&sha), "{msg}");
    // Without the digest (as the message says), what is intact loads.
    let text = std::fs::read_to_string(d.join(INDEX_FILE)).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["episodes"][0].as_object_mut().unwrap().remove("sha256");
    std::fs::write(d.join(INDEX_FILE), v.to_string()).unwrap();
    assert_eq!(SampleSet::load(std::slice::from_ref(&d), 8).unwrap().len(), 6);
    std::fs::remove_dir_all(d).unwrap();
}
