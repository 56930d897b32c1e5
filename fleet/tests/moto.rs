//! The store client and the uplink's journal against a real S3 server on 127.0.0.1 (`moto` in
//! server mode, from `.venv-fleet`) with its IAM policy enforcement on: each robot's credentials
//! may write only its own prefix, refused by the server, not the client; uploads go through a TCP
//! relay the test cuts and restores, and through a restart, with nothing lost or sent twice.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use ms3l_fleet::config::{Secret, StoreConfig};
use ms3l_fleet::journal::{self, Journal};
use ms3l_fleet::store::{Store, StoreError};
use ms3l_formats::dataset::{DatasetWriter, EpisodeMeta};
use ms3l_tests::fleet::{Moto, Relay};

fn config(moto: &Moto, robot: &str, port: u16) -> StoreConfig {
    let (access_key, secret) = moto.keys(robot);
    StoreConfig {
        endpoint: format!("http://127.0.0.1:{port}"),
        bucket: "fleet".into(),
        region: "us-east-1".into(),
        access_key,
        secret_key: Secret::new(secret),
    }
}

#[test]
fn each_robot_may_write_only_its_own_prefix_by_the_stores_own_policy() {
    let moto = Moto::start(&["a", "b"]);
    let a = Store::new(&config(&moto, "a", moto.port)).unwrap();
    let b = Store::new(&config(&moto, "b", moto.port)).unwrap();
    let bytes = b"an episode".to_vec();
    let sha = ms3l_formats::digest::sha256_hex(&bytes);
    a.put("robots/a/x.mcap", &bytes, &sha).unwrap();
    let info = a.head("robots/a/x.mcap").unwrap().unwrap();
    assert_eq!((info.size, info.sha256.as_deref()), (10, Some(sha.as_str())));
    assert_eq!(a.get("robots/a/x.mcap").unwrap().unwrap(), bytes);
    assert!(a.head("robots/a/none").unwrap().is_none());
    // The server refuses: a's key on b's prefix, b's key reading a's data.
    let e = a.put("robots/b/x.mcap", &bytes, &sha).unwrap_err();
    assert!(matches!(e, StoreError::Denied { .. }), "{e}");
    let e = b.get("robots/a/x.mcap").unwrap_err();
    assert!(matches!(e, StoreError::Denied { .. }), "{e}");
    b.put("robots/b/x.mcap", &bytes, &sha).unwrap();
    // An object whose bytes are not what its digest says is refused when read. (AWS S3 also
    // refuses such a body at the `PUT`, by `x-amz-content-sha256`; moto does not check it.)
    let wrong = ms3l_formats::digest::sha256_hex(b"something else");
    a.put("robots/a/y.mcap", &bytes, &wrong).unwrap();
    let e = a.get("robots/a/y.mcap").unwrap_err();
    assert!(matches!(e, StoreError::Digest { .. }), "{e}");
    // A secret in the wrong hands is not enough: a wrong secret is refused.
    let mut forged = config(&moto, "a", moto.port);
    forged.secret_key = Secret::new("not-the-secret");
    let e = Store::new(&forged).unwrap().put("robots/a/z", &bytes, &sha).unwrap_err();
    assert!(matches!(e, StoreError::Denied { .. }), "{e}");
}

/// Three closed (empty) episodes in `run/datasets/dn-0000`, each with its digest in the index.
fn datasets(dir: &Path) -> PathBuf {
    let datasets = dir.join("datasets");
    let mut w = DatasetWriter::open(&datasets.join("dn-0000")).unwrap();
    for _ in 0..3 {
        let ep = w.begin(EpisodeMeta { mode: "teleop".into(), ..Default::default() }).unwrap();
        w.finish(ep).unwrap();
    }
    datasets
}

#[test]
fn uploads_survive_a_cut_link_and_a_restart_and_nothing_goes_up_twice() {
    let moto = Moto::start(&["a"]);
    let relay = Relay::start(moto.port);
    let dir = std::env::temp_dir().join(format!("ms3l-uplink-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = datasets(&dir);
    let store = Store::new(&config(&moto, "a", relay.port)).unwrap();
    let direct = Store::new(&config(&moto, "a", moto.port)).unwrap();

    // The link is down: nothing goes up, nothing is journaled, everything is left for later.
    relay.set(false);
    let mut j = Journal::open(&dir.join("uplink")).unwrap();
    let r = journal::sync(&store, &mut j, &data, "a").unwrap();
    assert_eq!((r.sent, r.left), (0, 3), "{r:?}");
    assert!(j.is_empty());

    // Back up; one episode had gone up before a crash that came before its journal line.
    relay.set(true);
    let first = &journal::pending(&data, "a", &j).unwrap()[0];
    let bytes = std::fs::read(&first.path).unwrap();
    let entry = serde_json::to_vec_pretty(&first.entry).unwrap();
    direct
        .put(&journal::entry_key(&first.key), &entry, &ms3l_formats::digest::sha256_hex(&entry))
        .unwrap();
    direct.put(&first.key, &bytes, first.sha256()).unwrap();
    // The uplink restarts: a fresh journal from the same file.
    drop(j);
    let mut j = Journal::open(&dir.join("uplink")).unwrap();
    let r = journal::sync(&store, &mut j, &data, "a").unwrap();
    assert_eq!((r.sent, r.already_there, r.left), (2, 1, 0), "{r:?}");
    // Everything is up once, verified, and a new pass has nothing to do.
    for up in journal::pending(&data, "a", &Journal::open(&dir.join("nothing")).unwrap()).unwrap() {
        let info = direct.head(&up.key).unwrap().unwrap();
        assert_eq!(info.sha256.as_deref(), Some(up.sha256()));
        let e: serde_json::Value =
            serde_json::from_slice(&direct.get(&journal::entry_key(&up.key)).unwrap().unwrap())
                .unwrap();
        assert_eq!(e["sha256"].as_str(), Some(up.sha256()));
    }
    let mut j = Journal::open(&dir.join("uplink")).unwrap();
    assert_eq!(j.len(), 3);
    let r = journal::sync(&store, &mut j, &data, "a").unwrap();
    assert_eq!((r.sent, r.already_there, r.left), (0, 0, 0), "{r:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_trainer_mirrors_a_robots_data_only_under_its_own_name_and_folder() {
    use ms3l_fleet::models::{ClosedIteration, ObjectRef};
    let moto = Moto::start(&["a"]);
    let dir = std::env::temp_dir().join(format!("ms3l-mirror-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let robot = dir.join("robot");
    let data = datasets(&robot);
    let a = Store::new(&config(&moto, "a", moto.port)).unwrap();
    let trainer = Store::new(&config(&moto, "trainer", moto.port)).unwrap();
    let mut journal = Journal::open(&robot.join("uplink")).unwrap();
    journal::sync(&a, &mut journal, &data, "a").unwrap();
    let closed = ms3l_fleet::models::closed_from_journal(&journal, "a", 0);
    assert_eq!(closed.episodes.len(), 3);
    let root = dir.join("trainer/robots/a");
    let refused = |c: &ClosedIteration| {
        let e = ms3l_fleet::mirror::mirror(&trainer, "a", c, &root).unwrap_err().to_string();
        assert!(!dir.join("trainer/models").exists() && !dir.join("escaped.mcap").exists());
        e
    };
    // A name that climbs out of the copy, a manifest naming another robot, a key under another
    // prefix: each refused, nothing written outside.
    let mut climbing = closed.clone();
    climbing.episodes[0].name = "dn-0000/../../../../escaped.mcap".into();
    assert!(refused(&climbing).contains("not a plain"), "{}", refused(&climbing));
    let mut other = closed.clone();
    other.robot = "b".into();
    assert!(refused(&other).contains("names robot"));
    let mut moved = closed.clone();
    moved.episodes[0] = ObjectRef { name: "dn-0000/x.mcap".into(), ..closed.episodes[0].clone() };
    assert!(refused(&moved).contains("has key"));
    // The robot's own manifest: every episode lands in its folder with its index entry.
    let r = ms3l_fleet::mirror::mirror(&trainer, "a", &closed, &root).unwrap();
    assert_eq!((r.fetched, r.present), (3, 0));
    let index = ms3l_formats::dataset::DatasetIndex::read(&root.join("datasets/dn-0000")).unwrap();
    let mine = ms3l_formats::dataset::DatasetIndex::read(&data.join("dn-0000")).unwrap();
    assert_eq!(index, mine);
    let again = ms3l_fleet::mirror::mirror(&trainer, "a", &closed, &root).unwrap();
    assert_eq!((again.fetched, again.present), (0, 3));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// One 32×32 frame's record (label varying with `i`).
fn record(i: u64) -> ms3l_formats::sample::SampleRecord {
    use ms3l_formats::sample::{LabelSource, SampleRecord};
    let v = (i as f32 * 0.1).sin();
    SampleRecord {
        frame_seq: i,
        stamp_ns: 1_000_000_000 + i * 33_333_333,
        mode: "teleop".into(),
        label: [v, -v],
        label_source: LabelSource::Human,
        human: Some([v, -v]),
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

#[test]
fn a_file_a_crash_cut_short_goes_up_marked_and_the_trainer_reads_its_frames() {
    use ms3l_formats::dataset::{Frame, SampleSet};
    let moto = Moto::start(&["a"]);
    let dir = std::env::temp_dir().join(format!("ms3l-cut-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let folder = dir.join("robot/datasets/dn-0000");
    let write = |frames: u64, finish: bool| {
        let mut w = DatasetWriter::open(&folder).unwrap();
        w.set_chunk_bytes(16 << 10);
        let mut ep = w.begin(EpisodeMeta { mode: "teleop".into(), ..Default::default() }).unwrap();
        let depth = vec![2.5f32; 16];
        for i in 0..frames {
            let img: Vec<u8> =
                (0..32 * 32 * 3).map(|k| ((k as u64 * 7 + i * 13) % 251) as u8).collect();
            let r = record(i);
            let f = Frame {
                image: &img,
                image_size: (32, 32),
                depth: Some((&depth, (4, 4))),
                record: &r,
            };
            ep.write(&f).unwrap();
        }
        if finish {
            w.finish(ep).unwrap();
        } else {
            // The recorder died: no index entry, and the file ends mid-chunk.
            let path = ep.path().to_path_buf();
            drop(ep);
            let bytes = std::fs::read(&path).unwrap();
            std::fs::write(&path, &bytes[..bytes.len() * 3 / 4]).unwrap();
        }
    };
    write(60, false);
    write(10, true);
    let data = dir.join("robot/datasets");
    let a = Store::new(&config(&moto, "a", moto.port)).unwrap();
    let trainer = Store::new(&config(&moto, "trainer", moto.port)).unwrap();
    let mut journal = Journal::open(&dir.join("robot/uplink")).unwrap();
    let mut report = journal::sync(&a, &mut journal, &data, "a").unwrap();
    assert_eq!(report.sent, 1, "the closed episode");
    journal::sync_cut(&a, &mut journal, &data, "a", false, &mut report).unwrap();
    assert_eq!((report.sent, report.failed), (2, 0), "the cut one too: the recorder moved on");
    let key = "robots/a/datasets/dn-0000/episode-0000.mcap";
    let marker: journal::CutMarker =
        serde_json::from_slice(&trainer.get(&journal::cut_key(key)).unwrap().unwrap()).unwrap();
    let on_robot = SampleSet::load(std::slice::from_ref(&folder), 32).unwrap();
    assert!(marker.frames > 0 && marker.frames < 60, "{marker:?}");
    assert_eq!(
        on_robot.len() as u64,
        marker.frames + 10,
        "the marker counts what the reader reads"
    );
    // Journaled once, marked: a further pass, even closing, sends nothing.
    let mut again = journal::SyncReport::default();
    journal::sync_cut(&a, &mut journal, &data, "a", true, &mut again).unwrap();
    assert_eq!(again.sent + again.already_there, 0);
    let closed = ms3l_fleet::models::closed_from_journal(&journal, "a", 0);
    assert_eq!(closed.episodes.iter().filter(|e| e.cut).count(), 1);
    // The trainer's copy reads the same frames.
    let root = dir.join("trainer/robots/a");
    let r = ms3l_fleet::mirror::mirror(&trainer, "a", &closed, &root).unwrap();
    assert_eq!(r.fetched, 2);
    let mirrored = SampleSet::load(&[root.join("datasets/dn-0000")], 32).unwrap();
    assert_eq!(
        (mirrored.len(), mirrored.labels.clone()),
        (on_robot.len(), on_robot.labels.clone())
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
