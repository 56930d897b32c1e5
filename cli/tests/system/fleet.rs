//! Off the robot, end to end on one machine: two simulated robots (two process sets, each with
//! its own iceoryx2 domain, run folder and `ms3l-uplink --follow-models`, no on-board trainer)
//! run the MS3L schedule in lockstep on the tiny preset, while one `ms3l-trainer --remote`
//! follows both through a real S3 server (moto, with its IAM policies enforced) and Zenoh on
//! 127.0.0.1 (the trainer listens, everyone else connects; no multicast).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ms3l_fleet::bus::{Bus, BusFlags};
use ms3l_fleet::config::{Secret, StoreConfig};
use ms3l_fleet::models::{self, ModelManifest, RobotModelMsg};
use ms3l_fleet::store::Store;
use ms3l_formats::dataset::DatasetIndex;
use ms3l_ipc::topics::Delivery;
use ms3l_policy::protocol::{RunLayout, Schedule};
use ms3l_protocol::Limits;
use ms3l_schemas::*;
use ms3l_tests::fleet::{Moto, Relay, free_port};

use crate::common::Set;

fn store_toml(dir: &Path, moto: &Moto, user: &str, port: u16) -> PathBuf {
    let (access, secret) = moto.keys(user);
    let path = dir.join(format!("store-{user}.toml"));
    std::fs::write(
        &path,
        format!(
            "[store]\nendpoint = \"http://127.0.0.1:{port}\"\nbucket = \"fleet\"\naccess_key = \"{access}\"\nsecret_key = \"{secret}\"\n"
        ),
    )
    .unwrap();
    path
}

fn store(moto: &Moto, user: &str) -> Store {
    let (access_key, secret) = moto.keys(user);
    Store::new(&StoreConfig {
        endpoint: format!("http://127.0.0.1:{}", moto.port),
        bucket: "fleet".into(),
        region: "us-east-1".into(),
        access_key,
        secret_key: Secret::new(secret),
    })
    .unwrap()
}

/// One robot's process set: the lockstep simulator, inference, the recorder, the uplink.
fn robot_set(robot: &str, store_config: &Path, zenoh: u16) -> Set {
    let processes = format!(
        r#"[[process]]
name = "sim"
command = "ms3l-sim"
args = ["--scene", "hallway", "--width", "96", "--height", "72", "--lockstep", "--mode", "teleop"]
ready = {{ topic = "camera/left" }}

[[process]]
name = "inference"
command = "ms3l-inference"
args = ["--preset", "tiny", "--mode", "teleop"]
after = ["sim"]
ready = {{ topic = "policy/decision" }}

[[process]]
name = "recorder"
command = "ms3l-recorder"
args = ["--preset", "tiny", "--scene", "hallway", "--chunk-kib", "64"]
after = ["inference"]
ready = {{ topic = "recorder/status" }}

[[process]]
name = "uplink"
command = "ms3l-uplink"
args = ["--robot", "{robot}", "--store-config", "{store}", "--zenoh-connect", "tcp/127.0.0.1:{zenoh}", "--follow-models", "--every-s", "0.5"]
after = ["recorder"]
"#,
        store = store_config.display()
    );
    Set::launch(&format!("fleet-{robot}"), &processes)
}

/// Every `model_version` inference decided with, collected in the background.
struct Versions {
    seen: Arc<Mutex<BTreeSet<u32>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
}

impl Versions {
    fn collect(set: &Set) -> Self {
        let ipc = set.ipc("test-versions");
        let seen = Arc::new(Mutex::new(BTreeSet::new()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (s, st) = (seen.clone(), stop.clone());
        let (ready, up) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let sub = match ipc.subscriber::<PolicyDecision>(Delivery::Buffered(16)) {
                Ok(sub) => {
                    ready.send(Ok(())).unwrap();
                    sub
                }
                Err(e) => return ready.send(Err(e.to_string())).unwrap(),
            };
            while !st.load(std::sync::atomic::Ordering::Relaxed) {
                if let Some((_, d)) = sub.wait(Duration::from_millis(100)).unwrap() {
                    s.lock().unwrap().insert(d.model_version);
                }
            }
        });
        up.recv().unwrap().unwrap();
        Self { seen, stop }
    }
    fn get(&self) -> BTreeSet<u32> {
        self.seen.lock().unwrap().clone()
    }
}

impl Drop for Versions {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

fn bin(name: &str) -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_ms3l")).parent().unwrap().join(name)
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits up to `limit` until both robots reported `event` on `ms3l/<robot>/model`; their reports.
fn wait_both(
    sub: &ms3l_fleet::bus::Announcements,
    event: &str,
    limit: Duration,
) -> [RobotModelMsg; 2] {
    let deadline = Instant::now() + limit;
    let (mut a, mut b) = (None, None);
    while Instant::now() < deadline && (a.is_none() || b.is_none()) {
        if let Some((_, m)) = sub.recv::<RobotModelMsg>(Duration::from_millis(200))
            && m.event == event
        {
            match m.robot.as_str() {
                "a" => a = Some(m),
                "b" => b = Some(m),
                _ => {}
            }
        }
    }
    match (a, b) {
        (Some(a), Some(b)) => [a, b],
        (a, b) => panic!("no {event} from both robots within {limit:?}: {a:?} {b:?}"),
    }
}

#[test]
fn two_robots_and_a_remote_trainer_learn_one_model_through_s3_and_zenoh() {
    let started = Instant::now();
    let moto = Moto::start(&["a", "b"]);
    // Robot a reaches the store through a relay the test cuts while it uploads.
    let relay = Relay::start(moto.port);
    let zenoh = free_port();
    let dir = crate::common::scratch("fleet", "two-robots");
    let work = dir.join("trainer");
    let trainer_toml = store_toml(&dir, &moto, "trainer", moto.port);
    // The tiny preset's training with a split seed whose outcome was checked: its numbers are
    // tiny's, but seed 0's validation split holds a block the 32 px net cannot predict, so on
    // this data its validation MSE sat on the mean label's (0.0124-0.0130 against 0.0126) and
    // the test passed or failed by the luck of one training. Seed 2's: 0.0009 against 0.0012
    // after iteration 0, 0.0006 against 0.0012 after iteration 1. Since the operator holds its
    // sticks in 1/32 steps its labels spread less and 2 epochs learned nothing on split seeds 2,
    // 3 and 4 (0.0011 / 0.0010 / 0.0013 against 0.0010 / 0.0009 / 0.0011); 8 epochs learn on
    // seeds 2 and 3 (0.00076 and 0.00087 after iteration 0). Only the trainer's numbers change;
    // the robots run `tiny`.
    let profile = dir.join("fleet-test.toml");
    let tiny = include_str!("../../../profiles/tiny.toml");
    assert!(
        tiny.contains("\nseed = 0\n") && tiny.contains("\nepochs = 2\n"),
        "profiles/tiny.toml changed: check the seed and the epochs"
    );
    // MS3L_FLEET_SPLIT_SEED measures another seed (how the one above was chosen).
    let split_seed = std::env::var("MS3L_FLEET_SPLIT_SEED").unwrap_or_else(|_| "2".into());
    let seeded = tiny
        .replace("\nseed = 0\n", &format!("\nseed = {split_seed}\n"))
        .replace("\nepochs = 2\n", "\nepochs = 8\n");
    std::fs::write(&profile, seeded).unwrap();
    let trainer_log = std::fs::File::create(dir.join("trainer.log")).unwrap();
    let _trainer = Kill(
        Command::new(bin("ms3l-trainer"))
            .env_clear()
            .env("PATH", "/usr/bin:/bin")
            .env("RUST_LOG", "info")
            .args(["--remote", "--device", "cpu", "--threads", "1", "--priority", "normal"])
            .arg("--preset")
            .arg(&profile)
            .args(["--robots", "a,b", "--every-s", "1"])
            .arg("--work")
            .arg(&work)
            .arg("--store-config")
            .arg(&trainer_toml)
            .args(["--zenoh-listen", &format!("tcp/127.0.0.1:{zenoh}")])
            .stdout(Stdio::null())
            .stderr(trainer_log)
            .spawn()
            .unwrap(),
    );
    let trainer_log = || std::fs::read_to_string(dir.join("trainer.log")).unwrap_or_default();
    let set_a = robot_set("a", &store_toml(&dir, &moto, "a", relay.port), zenoh);
    let set_b = robot_set("b", &store_toml(&dir, &moto, "b", moto.port), zenoh);
    let bus = Bus::open(&BusFlags {
        connect: vec![format!("tcp/127.0.0.1:{zenoh}")],
        ..Default::default()
    })
    .unwrap();
    let reports = bus.subscribe("ms3l/*/model").unwrap();
    let fleet_models = bus.subscribe(ms3l_fleet::bus::FLEET_MODEL).unwrap();
    // Both uplinks are present on Zenoh.
    let deadline = Instant::now() + Duration::from_secs(30);
    while bus.present_robots(Duration::from_millis(300)).unwrap().len() < 2 {
        assert!(Instant::now() < deadline, "robots not present:\n{}\n{}", set_a.log(), set_b.log());
    }
    let versions = [Versions::collect(&set_a), Versions::collect(&set_b)];
    let schedule = Schedule {
        demo_s: 90.0,
        reverse_s: 10.0,
        heldout_s: 8.0,
        iterations: 1,
        iteration_s: 8.0,
        eval_s: 0.0,
        seed: 1,
    };
    let cut_at = Mutex::new(None::<Instant>);
    let summaries: Vec<_> = std::thread::scope(|s| {
        let runs: Vec<_> = [(&set_a, "a"), (&set_b, "b")]
            .into_iter()
            .map(|(set, robot)| {
                let (relay, cut_at, schedule) = (&relay, &cut_at, &schedule);
                s.spawn(move || {
                    let ipc = set.ipc("test-executor");
                    set.wait_for::<RecorderStatus>(&ipc);
                    let layout = RunLayout::new(set.run_dir());
                    ms3l_protocol::run(&ipc, &layout, schedule, Limits::default(), |l| {
                        // Robot a's demonstration just closed and goes up now: cut its link.
                        if robot == "a" && l.starts_with("reverse drive") {
                            relay.set(false);
                            *cut_at.lock().unwrap() = Some(Instant::now());
                        }
                        if robot == "a"
                            && cut_at
                                .lock()
                                .unwrap()
                                .is_some_and(|t| t.elapsed() > Duration::from_secs(3))
                        {
                            relay.set(true);
                        }
                        eprintln!("[{robot}] {l}");
                    })
                    .unwrap_or_else(|e| {
                        panic!("robot {robot}: {e:#}\n{}\n{}", set.log(), trainer_log())
                    })
                })
            })
            .collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    });
    relay.set(true);
    let trainer_store = store(&moto, "trainer");
    let decision = |i: u32| {
        models::get_json::<ModelManifest>(&trainer_store, &models::iteration_decision_key(i))
            .unwrap()
            .unwrap_or_else(|| panic!("no decision for iteration {i}:\n{}", trainer_log()))
    };
    let (d0, d1) = (decision(0), decision(1));
    eprintln!("decisions: {d0:?}\n{d1:?}");
    // A training that learned nothing is the trainer doing its job, but this test's data and
    // profile are chosen to learn: said as such, apart from a fault of the fleet.
    assert!(
        !d0.reason.contains("learned nothing"),
        "the test's first training learned nothing (its data or profile no longer learns, not \
         a fleet fault): {d0:?}\n{}",
        trainer_log()
    );
    // One model for the fleet, trained on both robots' data.
    assert_eq!((d0.version, d0.iteration, d0.rolled_out), (1, 0, true), "{d0:?}");
    assert_eq!(d0.robots, ["a", "b"]);
    for (robot, set) in [("a", &set_a), ("b", &set_b)] {
        // The trainer's copy of each robot's data is the robot's, digest for digest.
        for folder in ["dn-0000", "dr", "heldout-seen", "dn-0001"] {
            let mine = DatasetIndex::read(&set.run_dir().join("datasets").join(folder));
            let Ok(mine) = mine else { continue };
            let theirs =
                DatasetIndex::read(&work.join("robots").join(robot).join("datasets").join(folder))
                    .unwrap_or_else(|e| panic!("{robot}/{folder} not mirrored: {e}"));
            let digests = |i: &DatasetIndex| -> BTreeSet<_> {
                i.episodes.iter().map(|e| e.sha256.clone().unwrap()).collect()
            };
            assert_eq!(digests(&mine), digests(&theirs), "{robot}/{folder}");
        }
    }
    // Both robots ran model 1 after iteration 0 and, whatever the held-out rule decided,
    // agree with it after iteration 1.
    for (k, summary) in summaries.iter().enumerate() {
        let t = &summary.trainings;
        assert_eq!(t.len(), 2, "{t:?}");
        assert!(!t[0].failed && t[0].version == 1, "{t:?}");
        if d1.rolled_out {
            assert!(!t[1].failed && t[1].version == 2, "{t:?} vs {d1:?}");
        } else {
            // Not rolled out, each case with its own reason: judged worse on the held-out
            // episodes, or refused by the trainer as having learned nothing (no model made).
            // Either way both robots go on with model 1.
            assert!(t[1].failed && t[1].version == 1, "{t:?} vs {d1:?}");
            if d1.reason.contains("learned nothing") {
                assert_eq!((d1.version, d1.files.len()), (0, 0), "{d1:?}");
            } else {
                assert!(d1.reason.contains("worse"), "{d1:?}");
                assert!(d1.version > 1 && !d1.files.is_empty(), "{d1:?}");
            }
        }
        let seen = versions[k].get();
        assert!(seen.contains(&1), "robot {k} never decided with model 1: {seen:?}");
        // The closed dataset → model running on the robot, as the executor timed it.
        eprintln!("robot {k}: closed data → model: {:.1} s, {:.1} s", t[0].seconds, t[1].seconds);
    }
    if let (Some(c), Some(r)) = (d1.heldout_skill, d1.running_skill) {
        assert_eq!(d1.rolled_out, c <= r, "{d1:?}");
    }
    // Robot a's link was cut while it uploaded and came back: every episode up once.
    let log_a = set_a.log();
    assert!(log_a.contains("retrying later"), "the cut never met an upload:\n{log_a}");
    for set in [&set_a, &set_b] {
        let journal = std::fs::read_to_string(set.run_dir().join("uplink/uplink.jsonl")).unwrap();
        let keys: Vec<String> = journal
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["key"]
                    .as_str()
                    .unwrap()
                    .into()
            })
            .collect();
        let unique: BTreeSet<_> = keys.iter().collect();
        assert_eq!(unique.len(), keys.len(), "an episode journaled twice: {keys:?}");
        let mut episodes = 0;
        for entry in std::fs::read_dir(set.run_dir().join("datasets")).unwrap() {
            let dir = entry.unwrap().path();
            for e in DatasetIndex::read(&dir).unwrap().episodes {
                let key = format!(
                    "robots/{}/datasets/{}/{}",
                    if std::ptr::eq(set, &set_a) { "a" } else { "b" },
                    dir.file_name().unwrap().to_string_lossy(),
                    e.file
                );
                let info =
                    trainer_store.head(&key).unwrap().unwrap_or_else(|| panic!("{key} not up"));
                assert_eq!(info.sha256, e.sha256, "{key}");
                episodes += 1;
            }
        }
        assert_eq!(episodes, keys.len());
        let bytes: u64 = journal
            .lines()
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).unwrap()["bytes"].as_u64().unwrap()
            })
            .sum();
        let recorded_s: f64 =
            schedule.demo_s + schedule.reverse_s + 2.0 * schedule.heldout_s + schedule.iteration_s;
        eprintln!(
            "uplink: {episodes} episodes, {bytes} bytes, {:.2} MB per recorded minute (96x72)",
            bytes as f64 / 1e6 / (recorded_s / 60.0)
        );
    }
    while fleet_models.recv::<ModelManifest>(Duration::ZERO).is_some() {}
    let running =
        |set: &Set| models::installed(&set.run_dir()).last().map(|(l, _, m)| (*l, m.version));
    let before = [running(&set_a), running(&set_b)];

    // A model no better than chance (untrained weights) is judged on the robots' held-out
    // episodes against the running one and not rolled out.
    let current =
        models::get_json::<ModelManifest>(&trainer_store, models::CURRENT_KEY).unwrap().unwrap();
    let worse_dir = dir.join("untrained");
    tch::manual_seed(7);
    let policy =
        ms3l_learn::policy::Policy::new(ms3l_learn::nets::Arch::Code, 32, tch::Device::Cpu);
    let (_, meta) = ms3l_learn::policy::Policy::load(
        &ms3l_trainer::remote::local_model(&work, current.version),
        tch::Device::Cpu,
    )
    .unwrap();
    policy.save(&worse_dir, &meta).unwrap();
    let mean = {
        let dirs = [work.join("robots/a/datasets/dn-0000"), work.join("robots/b/datasets/dn-0000")];
        let set = ms3l_formats::dataset::SampleSet::load(&dirs, 32).unwrap();
        ms3l_learn::heldout::mean_label(&set)
    };
    let worse = ms3l_trainer::remote::judge_and_store(
        &trainer_store,
        &work,
        &["a".into(), "b".into()],
        &ms3l_trainer::remote::Candidate {
            dir: &worse_dir,
            version: 50,
            iteration: 1,
            samples: 0,
            val_loss: None,
            mean_label: mean,
        },
        Some(&current),
        ms3l_learn::device::DeviceChoice::Cpu,
    )
    .unwrap();
    eprintln!("untrained: {worse:?}");
    assert!(!worse.rolled_out, "{worse:?}");
    assert!(worse.heldout_skill.unwrap() > worse.running_skill.unwrap(), "{worse:?}");
    let now =
        models::get_json::<ModelManifest>(&trainer_store, models::CURRENT_KEY).unwrap().unwrap();
    assert_eq!(now.version, current.version, "a worse model went into current.json");
    bus.announce(ms3l_fleet::bus::FLEET_MODEL, &worse).unwrap();

    // A model whose bytes do not match its manifest is refused by both robots.
    let mut corrupt = current.clone();
    corrupt.version = 60;
    corrupt.files.clear();
    for f in &current.files {
        let mut bytes = trainer_store.get(&f.key).unwrap().unwrap();
        let key = models::model_file_key(60, &f.name);
        if f.name == "nav.safetensors" {
            let n = bytes.len() - 5;
            bytes[n] ^= 0x40;
        }
        // Stored with its own digest (the store's check passes), listed with the original one.
        trainer_store.put(&key, &bytes, &ms3l_fleet::sigv4::sha256_hex(&bytes)).unwrap();
        corrupt.files.push(models::ObjectRef { key, ..f.clone() });
    }
    models::put_json(&trainer_store, models::CURRENT_KEY, &corrupt).unwrap();
    bus.announce(ms3l_fleet::bus::FLEET_MODEL, &corrupt).unwrap();
    for m in wait_both(&reports, "refused", Duration::from_secs(20)) {
        assert!(m.reason.contains("nav.safetensors") && m.version == 60, "{m:?}");
    }
    assert_eq!([running(&set_a), running(&set_b)], before, "a corrupt model was installed");

    // A sound new model reaches both; robot a then rolls back to the one before.
    let mut good = current.clone();
    good.version = 61;
    good.files.clear();
    for f in &current.files {
        let bytes = trainer_store.get(&f.key).unwrap().unwrap();
        let key = models::model_file_key(61, &f.name);
        trainer_store.put(&key, &bytes, &f.sha256).unwrap();
        good.files.push(models::ObjectRef { key, ..f.clone() });
    }
    models::put_json(&trainer_store, models::CURRENT_KEY, &good).unwrap();
    bus.announce(ms3l_fleet::bus::FLEET_MODEL, &good).unwrap();
    let installed = wait_both(&reports, "installed", Duration::from_secs(20));
    for (m, set) in installed.iter().zip([&set_a, &set_b]) {
        assert_eq!(m.version, 61);
        let (local, version) = running(set).unwrap();
        assert_eq!((local, version), (m.local, 61));
        let dir = set.run_dir().join(format!("models/model-{local:04}"));
        assert!(dir.join("nav.safetensors").is_file() && dir.join("fleet.json").is_file());
    }
    let out = Command::new(bin("ms3l-uplink"))
        .env_clear()
        .env("PATH", "/usr/bin:/bin")
        .env(ms3l_ipc::config::PREFIX_ENV, &set_a.prefix)
        .args(["--robot", "a", "--rollback", "--no-zenoh", "--run-dir"])
        .arg(set_a.run_dir())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let back: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (local, version) = running(&set_a).unwrap();
    assert_eq!((back["local"].as_u64(), version), (Some(local), before[0].unwrap().1), "{back}");
    // The hold keeps it there: version 61, still current, is not installed again.
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(running(&set_a).unwrap(), (local, version));
    eprintln!("whole test: {:.0} s", started.elapsed().as_secs_f64());
    drop(versions);
    drop(set_a);
    drop(set_b);
}
