//! The process set through the launcher: `ms3l-sim`, `ms3l-inference`, `ms3l-recorder` (and the
//! test acting as the executor over `run/control`, with the same `Executor` that `ms3l protocol`
//! uses). Each test has its own iceoryx2 prefix and run folder.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ms3l_formats::dataset::{DatasetIndex, SampleSet};
use ms3l_formats::sample::LabelSource;
use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig};
use ms3l_learn::checkpoint::{CheckpointMeta, FORMAT_VERSION};
use ms3l_learn::nets::Arch;
use ms3l_learn::policy::Policy;
use ms3l_protocol::{EpisodeSpec, Executor, Limits};
use ms3l_schemas::*;

const SIDE: usize = 64; // the quick preset's input

use crate::common::{Set, alive, ipc_files};

fn scratch(tag: &str) -> PathBuf {
    crate::common::scratch("pipeline", tag)
}

/// Every `policy/decision` of the domain, collected on a thread of its own (so none is lost
/// while the test waits on something else).
struct Decisions {
    all: Arc<Mutex<Vec<(Header, PolicyDecision)>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Decisions {
    fn collect(prefix: &str) -> Self {
        let all = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let (a, s, prefix) = (all.clone(), stop.clone(), prefix.to_string());
        let thread = std::thread::spawn(move || {
            let config = IpcConfig::with_prefix(&prefix).unwrap();
            let ipc = Ipc::with_config("test-decisions", config).unwrap();
            let sub = ipc.subscriber::<PolicyDecision>(Delivery::Buffered(16)).unwrap();
            ready_tx.send(()).unwrap();
            while !s.load(Ordering::Relaxed) {
                if let Some(d) = sub.wait(Duration::from_millis(50)).unwrap() {
                    a.lock().unwrap().push(d);
                }
            }
            assert_eq!(sub.dropped(), 0, "the collector lost decisions");
        });
        ready.recv().unwrap();
        Self { all, stop, thread: Some(thread) }
    }

    fn len(&self) -> usize {
        self.all.lock().unwrap().len()
    }

    fn finish(mut self) -> Vec<(Header, PolicyDecision)> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap();
        std::mem::take(&mut *self.all.lock().unwrap())
    }
}

fn sim(extra: &str) -> String {
    format!(
        r#"[[process]]
name = "sim"
command = "ms3l-sim"
args = ["--scene", "hallway", "--width", "96", "--height", "72", {extra}]
ready = {{ topic = "camera/left" }}
"#
    )
}

fn inference(extra: &str) -> String {
    format!(
        r#"[[process]]
name = "inference"
command = "ms3l-inference"
args = ["--preset", "quick", {extra}]
after = ["sim"]
ready = {{ topic = "policy/decision" }}
"#
    )
}

const RECORDER: &str = r#"[[process]]
name = "recorder"
command = "ms3l-recorder"
args = ["--preset", "quick", "--scene", "hallway", "--chunk-kib", "16"]
after = ["inference"]
ready = { topic = "recorder/status" }
"#;

/// Random networks of the quick preset's shape, saved as a checkpoint.
fn random_model(dir: &Path, seed: i64) -> PathBuf {
    tch::manual_seed(seed);
    let policy = Policy::new(Arch::Code, SIDE as i64, tch::Device::Cpu);
    let meta = CheckpointMeta {
        format: FORMAT_VERSION,
        network: String::new(),
        architecture: Arch::Code,
        preset: "quick".into(),
        input_size: SIDE as i64,
        iteration: 0,
        datasets: Vec::new(),
        validation_losses: Default::default(),
        record_ranks: vec![],
    };
    let out = dir.join(format!("model-seed{seed}"));
    policy.save(&out, &meta).unwrap();
    out
}

/// The lockstep simulator and inference in teleop, then `rest` (the recorder and whatever else
/// the test runs); the set and the test's executor node, once the recorder has reported.
fn teleop_set(tag: &str, rest: &str) -> (Set, Ipc) {
    let processes = format!(
        "{}\n{}\n{rest}",
        sim(r#""--lockstep", "--mode", "teleop""#),
        inference(r#""--mode", "teleop""#)
    );
    let set = Set::launch(tag, &processes);
    let ipc = set.ipc("test-executor");
    set.wait_for::<RecorderStatus>(&ipc);
    (set, ipc)
}

fn spec(mode: ControlMode, frames: u64, dataset: Option<PathBuf>) -> EpisodeSpec {
    EpisodeSpec {
        name: mode.as_str().into(),
        mode,
        frames,
        seed: 3,
        reverse: false,
        dataset,
        iteration: 0,
    }
}

#[test]
fn a_teleop_episode_through_the_set_lands_in_a_dataset_and_sigint_leaves_nothing() {
    // The recorder also keeps the full log of every topic.
    let recorder = RECORDER.replace(r#""16"]"#, r#""16", "--full", "full"]"#);
    let (mut set, ipc) = teleop_set("teleop", &recorder);
    let dataset = set.run_dir().join("datasets/demo");
    let mut executor = Executor::new(&ipc, Limits::default()).unwrap();
    let frames = 120;
    let outcome =
        executor.episode(&spec(ControlMode::Teleop, frames, Some(dataset.clone()))).unwrap();
    assert_eq!(outcome.frames, frames, "{outcome:?}");
    // The operator drove forward along the corridor.
    assert!(outcome.travelled_m > 0.5, "{outcome:?}");
    let recorded = outcome.recorded.unwrap();
    let index = DatasetIndex::read(&dataset).unwrap();
    assert_eq!(index.episodes.len(), 1);
    let entry = &index.episodes[0];
    let missed = entry.dropped.get("recorder/frames_missed").copied().unwrap_or(0);
    // Every frame of the episode was either written or is counted as missed (the recorder fell
    // more than its queue behind); on an idle machine it is all of them.
    assert_eq!(recorded + missed, frames, "{entry:?}");
    assert!(recorded >= frames / 2, "{entry:?}");
    let set_read = SampleSet::load(std::slice::from_ref(&dataset), SIDE).unwrap();
    assert_eq!(set_read.len() as u64, recorded);
    // The simulated operator held the dead-man in teleop: every label is its command.
    assert!(set_read.sources.iter().all(|s| *s == LabelSource::Human));
    let mean_v = set_read.labels.iter().map(|l| l[0]).sum::<f32>() / set_read.len() as f32;
    assert!(mean_v > 0.2, "the operator drives forward: mean v {mean_v}");
    assert_eq!(entry.image_size, [SIDE as u32, SIDE as u32]);

    let pids: Vec<(String, i32)> = set.pids.lock().unwrap().clone();
    assert_eq!(pids.len(), 3, "{pids:?}");
    drop(executor);
    drop(ipc);
    let status = set.stop();
    assert!(status.success(), "{status:?}\n{}", set.log());
    for (name, pid) in pids {
        assert!(!alive(pid), "{name} ({pid}) still runs");
    }
    assert_eq!(ipc_files(&set.prefix), Vec::<PathBuf>::new(), "iceoryx2 files left behind");
    // The full log holds every topic of the set, the episode's frames among them.
    let mut per_topic = std::collections::BTreeMap::<String, u64>::new();
    for sample in ms3l_formats::full::FullLogReader::open(&set.run_dir().join("full")).unwrap() {
        *per_topic.entry(sample.unwrap().topic).or_default() += 1;
    }
    for topic in [
        "camera/left",
        "camera/depth",
        "base/state",
        "teleop/cmd",
        "policy/decision",
        "base/cmd",
        "sim/truth",
        "run/control",
    ] {
        assert!(per_topic.get(topic).copied().unwrap_or(0) > 0, "{topic} missing: {per_topic:?}");
    }
    assert!(per_topic["camera/left"] >= frames, "{per_topic:?}");
}

#[test]
fn self_supervised_gating_records_exactly_the_frames_above_beta() {
    let dir = scratch("gating-model");
    let model = random_model(&dir, 7);
    // β in the middle of what this network says on the corridor, so both sides are populated:
    // probe the distribution first with a short unrecorded episode at β = 0.5.
    let beta = {
        let processes = format!(
            "{}\n{}",
            sim(r#""--lockstep", "--mode", "self_supervised""#),
            inference(&format!(r#""--mode", "self_supervised", "--model", "{}""#, model.display()))
        );
        let set = Set::launch("gating-probe", &processes);
        let ipc = set.ipc("test-executor");
        set.wait_for::<PolicyDecision>(&ipc);
        let decisions = Decisions::collect(&set.prefix);
        Executor::new(&ipc, Limits::default())
            .unwrap()
            .episode(&spec(ControlMode::SelfSupervised, 60, None))
            .unwrap();
        let mut p: Vec<f32> = decisions.finish().iter().map(|(_, d)| d.p_record).collect();
        p.sort_by(f32::total_cmp);
        assert!(p.len() >= 60 && p[0] < p[p.len() - 1], "p_record does not vary: {p:?}");
        p[p.len() / 2]
    };
    let processes = format!(
        "{}\n{}\n{RECORDER}",
        sim(r#""--lockstep", "--mode", "self_supervised""#),
        inference(&format!(
            r#""--mode", "self_supervised", "--model", "{}", "--beta", "{beta}""#,
            model.display()
        ))
    );
    let set = Set::launch("gating", &processes);
    let ipc = set.ipc("test-executor");
    set.wait_for::<RecorderStatus>(&ipc);
    let decisions = Decisions::collect(&set.prefix);
    let dataset = set.run_dir().join("datasets/dn-0001");
    let mut executor = Executor::new(&ipc, Limits::default()).unwrap();
    let outcome =
        executor.episode(&spec(ControlMode::SelfSupervised, 150, Some(dataset.clone()))).unwrap();
    let decisions = decisions.finish();
    // The decisions of this episode: simulated time restarts at 0 with it.
    let first = decisions
        .iter()
        .rposition(|(h, _)| h.sim_time_ns() == Some(0))
        .expect("the episode's first frame");
    let episode = &decisions[first..];
    assert_eq!(episode.len() as u64, outcome.frames, "one decision per frame in lockstep");
    let mut above = Vec::new();
    for (h, d) in episode {
        let nav_drove = d.executed_source().unwrap() == CommandSource::Nav;
        let recorded = d.flags & PolicyDecision::RECORDED != 0;
        assert_eq!(recorded, nav_drove && d.p_record > beta, "{d:?}");
        assert_eq!(
            d.label_source().unwrap(),
            if recorded { LabelOrigin::Sensor } else { LabelOrigin::None }
        );
        assert_eq!(
            d.flags & PolicyDecision::HAS_HUMAN,
            0,
            "no human command outside teleop/DAgger"
        );
        if recorded {
            assert_eq!(d.label(), Some([d.sensor_v, d.sensor_omega]), "labelled by π_s");
            above.push(h.source_frame().unwrap().0);
        }
    }
    assert!(
        !above.is_empty() && above.len() < episode.len(),
        "{} of {}",
        above.len(),
        episode.len()
    );
    // The dataset holds exactly those frames (or counts the ones the recorder missed).
    let index = DatasetIndex::read(&dataset).unwrap();
    let missed = index.episodes[0].dropped.get("recorder/frames_missed").copied().unwrap_or(0);
    let samples = SampleSet::load(std::slice::from_ref(&dataset), SIDE).unwrap();
    assert_eq!(samples.len() as u64 + missed, above.len() as u64);
    assert!(samples.sources.iter().all(|s| *s == LabelSource::Sensor));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn hot_reload_switches_networks_at_one_frame_and_misses_none_in_real_time() {
    let dir = scratch("reload-models");
    let first = random_model(&dir, 1);
    let second = random_model(&dir, 2);
    let processes = format!(
        "{}\n{}",
        sim(r#""--realtime", "--mode", "autonomous""#),
        inference(&format!(r#""--mode", "autonomous", "--model", "{}""#, first.display()))
    );
    let set = Set::launch("reload", &processes);
    let ipc = set.ipc("test-trainer");
    set.wait_for::<PolicyDecision>(&ipc);
    let decisions = Decisions::collect(&set.prefix);
    let model = ipc.publisher::<ModelAnnounce>().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while decisions.len() < 45 {
        assert!(Instant::now() < deadline, "no decisions:\n{}", set.log());
        std::thread::sleep(Duration::from_millis(10));
    }
    let path = |f: &str| FixedPath::new(&second.join(f).display().to_string()).unwrap();
    model
        .publish_now(&ModelAnnounce {
            version: 2,
            iteration: 1,
            _pad: 0,
            nav_path: path("nav.safetensors"),
            record_path: path("record.safetensors"),
        })
        .unwrap();
    while decisions.len() < 120 {
        assert!(Instant::now() < deadline, "decisions stopped:\n{}", set.log());
        std::thread::sleep(Duration::from_millis(10));
    }
    let all = decisions.finish();
    // Contiguous: every published decision arrived, and every camera frame was decided on.
    for pair in all.windows(2) {
        let (a, b) = (&pair[0].0, &pair[1].0);
        assert_eq!(b.seq, a.seq + 1, "decision lost");
        assert_eq!(b.frame_seq, a.frame_seq + 1, "frame skipped at {}", a.frame_seq);
    }
    let versions: Vec<u32> = all.iter().map(|(_, d)| d.model_version).collect();
    let switch = versions.iter().position(|v| *v == 2).expect("the new model never ran");
    assert!(versions[..switch].iter().all(|v| *v == 0), "{versions:?}");
    assert!(versions[switch..].iter().all(|v| *v == 2), "switched back: {versions:?}");
    assert!(switch >= 40, "switched before the announcement: {switch}");
    // The second network's outputs differ from the first's.
    let nav = |range: &[(Header, PolicyDecision)]| {
        range.iter().map(|(_, d)| d.nav_v).sum::<f32>() / range.len() as f32
    };
    assert_ne!(nav(&all[..switch]), nav(&all[switch..]));
    assert!(set.log().contains("networks swapped in"), "{}", set.log());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_recorder_killed_mid_episode_leaves_files_python_mcap_reads_and_a_consistent_index() {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    assert!(python.is_file(), "{} missing: `make test` creates the .venv", python.display());
    let (set, ipc) = teleop_set("kill", RECORDER);
    let dataset = set.run_dir().join("datasets/demo");
    let mut executor = Executor::new(&ipc, Limits::default()).unwrap();
    let closed = executor.episode(&spec(ControlMode::Teleop, 60, Some(dataset.clone()))).unwrap();
    // The second episode runs until the recorder has written well past a few 16 KiB chunks.
    let control = ipc.publisher::<RunControl>().unwrap();
    let status = ipc.subscriber::<RecorderStatus>(Delivery::Buffered(16)).unwrap();
    control
        .publish_now(&RunControl {
            episode: 2,
            command: RunCommand::EpisodeStart.raw(),
            mode: ControlMode::Teleop.raw(),
            dataset: FixedPath::new(&dataset.display().to_string()).unwrap(),
            ..Default::default()
        })
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "the recorder did not get going:\n{}", set.log());
        if let Some((_, s)) = status.wait(Duration::from_millis(200)).unwrap()
            && s.episode == 2
            && s.frames_written >= 150
        {
            break;
        }
    }
    let pid = set.pid("recorder");
    let _ = kill(Pid::from_raw(pid), Signal::SIGKILL);
    let deadline = Instant::now() + Duration::from_secs(10);
    while alive(pid) {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(20));
    }
    // The index lists only the closed episode, and its frames are all readable.
    let index = DatasetIndex::read(&dataset).unwrap();
    assert_eq!(index.episodes.len(), 1);
    assert_eq!(index.episodes[0].frames, closed.recorded.unwrap());
    let cut = dataset.join("episode-0001.mcap");
    assert!(cut.is_file());
    // The Python reader, as a user would: every message before the cut, then the cut itself.
    let script = r#"
import sys
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message
def count(path):
    topics, n = {}, {}
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    t = topics[record.channel_id]
                    n[t] = n.get(t, 0) + 1
        how = "complete"
    except Exception as e:
        how = type(e).__name__
    return sum(n.values()), n.get("/ms3l/sample", 0), how
for path in sys.argv[1:]:
    print(*count(path))
with open(sys.argv[1], "rb") as f:
    print(sum(1 for _ in make_reader(f).iter_messages()))
"#;
    let out = Command::new(&python)
        .arg("-c")
        .arg(script)
        .arg(dataset.join("episode-0000.mcap"))
        .arg(&cut)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<Vec<&str>> = text.lines().map(|l| l.split(' ').collect()).collect();
    // The closed episode, read to its end: a sample and an image per frame, and a depth map unless
    // inference decided without one (its depth wait ran out on a loaded machine).
    let kept = closed.recorded.unwrap();
    let messages: u64 = lines[0][0].parse().unwrap();
    assert!((2 * kept..=3 * kept).contains(&messages), "{text}");
    assert_eq!(lines[0][1..], [kept.to_string().as_str(), "complete"], "{text}");
    assert_eq!(lines[2], [messages.to_string()], "the indexed reader agrees: {text}");
    // The cut one: everything up to the last complete chunk (most of the 150 frames written),
    // then the reader stops at the cut.
    let cut_samples: u64 = lines[1][1].parse().unwrap();
    assert!(cut_samples >= 100, "{text}");
    assert_ne!(lines[1][2], "complete", "the cut file has no footer: {text}");
    let samples = SampleSet::load(std::slice::from_ref(&dataset), SIDE).unwrap();
    assert_eq!(samples.len() as u64, kept + cut_samples);
}

#[test]
fn the_shipped_launch_files_parse_and_name_built_programs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch");
    let bin = Path::new(env!("CARGO_BIN_EXE_ms3l")).parent().unwrap();
    for name in ["sim.toml", "train.toml", "robot.toml"] {
        let path = root.join(name);
        let file = ms3l_runtime::launchfile::LaunchFile::load(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for p in &file.processes {
            assert!(bin.join(&p.command).is_file(), "{name}: {} is not a built program", p.command);
        }
        // train.toml ends with its executor; sim.toml runs until Ctrl-C.
        let ends = file.processes.iter().filter(|p| p.ends_launch).count();
        assert_eq!(ends, usize::from(name == "train.toml"), "{name}");
    }
}

#[test]
fn sigterm_stops_the_trainer_between_two_batches_and_announces_nothing() {
    // A dataset to train on: a short teleop episode through the set.
    let (set, ipc) = teleop_set("trainer-stop", RECORDER);
    let layout = ms3l_policy::protocol::RunLayout::new(set.run_dir());
    let mut executor = Executor::new(&ipc, Limits::default()).unwrap();
    executor.episode(&spec(ControlMode::Teleop, 200, Some(layout.nav_dataset(0)))).unwrap();
    // The trainer alone, told that iteration 0's data is closed.
    let trainer_bin = Path::new(env!("CARGO_BIN_EXE_ms3l")).parent().unwrap().join("ms3l-trainer");
    let mut trainer = Command::new(trainer_bin)
        .env("MS3L_IPC_PREFIX", &set.prefix)
        .env("RUST_LOG", "warn,ms3l_trainer=info")
        .args(["--preset", "quick", "--device", "cpu", "--threads", "1", "--priority", "normal"])
        .arg("--run-dir")
        .arg(set.run_dir())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = ipc.subscriber::<TrainerStatus>(Delivery::Buffered(4)).unwrap();
    let models = ipc.subscriber::<ModelAnnounce>(Delivery::Buffered(4)).unwrap();
    let control = ipc.publisher::<RunControl>().unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    // Repeat the command until the trainer is training (it may not have subscribed yet).
    loop {
        assert!(Instant::now() < deadline, "the trainer never trained");
        control
            .publish_now(&RunControl {
                command: RunCommand::DatasetClosed.raw(),
                dataset: FixedPath::new(&set.run_dir().display().to_string()).unwrap(),
                ..Default::default()
            })
            .unwrap();
        if let Some((_, s)) = status.wait(Duration::from_millis(500)).unwrap()
            && s.phase().unwrap() == TrainerPhase::TrainingNav
            && s.progress > 0.0
        {
            break;
        }
    }
    let asked = Instant::now();
    let _ = kill(Pid::from_raw(trainer.id() as i32), Signal::SIGTERM);
    let exit = loop {
        if let Some(exit) = trainer.try_wait().unwrap() {
            break exit;
        }
        assert!(asked.elapsed() < Duration::from_secs(10), "the trainer did not stop");
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = asked.elapsed();
    assert!(exit.success(), "{exit:?}");
    let mut log = String::new();
    trainer.stderr.take().unwrap().read_to_string(&mut log).unwrap();
    // The trainer's own clock says how long the stop took and how long its slowest step was: on
    // a machine busy with the other tests a step can take longer than a second, and the promise
    // is to stop between two batches: max(1 s, one step).
    let field = |name: &str| -> f64 {
        let line = log
            .lines()
            .find(|l| l.contains("stopped between two batches"))
            .unwrap_or_else(|| panic!("no stop line in the trainer's log:\n{log}"));
        let at = line.find(&format!("{name}=")).unwrap_or_else(|| panic!("no {name}: {line}"));
        let rest = &line[at + name.len() + 1..];
        rest.split(|c: char| c != '.' && !c.is_ascii_digit()).next().unwrap().parse().unwrap()
    };
    let (stop_ms, step_ms) = (field("stop_ms"), field("longest_step_ms"));
    assert!(stop_ms <= step_ms.max(1000.0) + 100.0, "stop {stop_ms} ms, longest step {step_ms} ms");
    assert!(took < Duration::from_secs(10), "stopping and exiting took {took:?}");
    assert!(models.receive().unwrap().is_none(), "a model was announced");
    assert_eq!(layout.latest_model(), None, "a model folder was left");
}

/// Copies model folder `from` to `dir/name`, then lets `damage` change it.
fn damaged_copy(from: &Path, dir: &Path, name: &str, damage: impl Fn(&Path)) -> PathBuf {
    let out = dir.join(name);
    std::fs::create_dir_all(&out).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), out.join(e.file_name())).unwrap();
    }
    damage(&out);
    out
}

/// Inference on the running set is announced a model with a flipped byte inside a weight, one
/// cut short, one whose tensors are not the shapes its sidecar names and one whose sidecar is
/// missing: it refuses each, keeps
/// deciding with the model it has on every frame, then takes a sound one.
#[test]
fn inference_refuses_corrupt_cut_or_misshapen_models_and_keeps_driving_with_its_own() {
    let dir = scratch("refuse-models");
    let first = random_model(&dir, 1);
    let good = random_model(&dir, 2);
    let flipped = damaged_copy(&good, &dir, "flipped", |d| {
        let f = d.join("nav.safetensors");
        let mut b = std::fs::read(&f).unwrap();
        let at = b.len() - 100;
        b[at] ^= 0x10;
        std::fs::write(&f, b).unwrap();
    });
    let cut = damaged_copy(&good, &dir, "cut", |d| {
        let f = d.join("record.safetensors");
        let b = std::fs::read(&f).unwrap();
        std::fs::write(&f, &b[..b.len() / 3]).unwrap();
    });
    let no_sidecar = damaged_copy(&good, &dir, "no-sidecar", |d| {
        std::fs::remove_file(d.join("nav.json")).unwrap();
    });
    // The paper's architecture under sidecars that say it is the code's (digests intact): a
    // consistent file that lies about its shapes.
    tch::manual_seed(3);
    let paper = Policy::new(Arch::Paper, SIDE as i64, tch::Device::Cpu);
    let meta = ms3l_learn::checkpoint::read_meta(&good.join("nav.safetensors")).unwrap();
    let misshapen = dir.join("misshapen");
    paper.save(&misshapen, &CheckpointMeta { architecture: Arch::Paper, ..meta }).unwrap();
    let code = serde_json::to_value(Arch::Code).unwrap();
    for f in ["nav.json", "record.json"] {
        let path = misshapen.join(f);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        v["architecture"] = code.clone();
        std::fs::write(&path, v.to_string()).unwrap();
    }
    let processes = format!(
        "{}\n{}",
        sim(r#""--realtime", "--mode", "autonomous""#),
        inference(&format!(r#""--mode", "autonomous", "--model", "{}""#, first.display()))
    );
    let set = Set::launch("refuse", &processes);
    let ipc = set.ipc("test-trainer");
    set.wait_for::<PolicyDecision>(&ipc);
    let decisions = Decisions::collect(&set.prefix);
    let model = ipc.publisher::<ModelAnnounce>().unwrap();
    let announce = |version: u64, dir: &Path| {
        let path = |f: &str| FixedPath::new(&dir.join(f).display().to_string()).unwrap();
        model
            .publish_now(&ModelAnnounce {
                version,
                iteration: 1,
                _pad: 0,
                nav_path: path("nav.safetensors"),
                record_path: path("record.safetensors"),
            })
            .unwrap();
    };
    let wait_for = |n: usize| {
        let deadline = Instant::now() + Duration::from_secs(30);
        while decisions.len() < n {
            assert!(Instant::now() < deadline, "decisions stopped:\n{}", set.log());
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    wait_for(30);
    for (version, bad) in [(2, &flipped), (3, &cut), (4, &misshapen), (5, &no_sidecar)] {
        announce(version, bad);
        let n = decisions.len();
        wait_for(n + 30);
    }
    announce(6, &good);
    let refused_until = decisions.len();
    wait_for(refused_until + 60);
    let all = decisions.finish();
    // Refusing a model never stalls the loop: at most two frames in a row go undecided (a
    // realtime simulator on a loaded 2-core machine may outrun a latest-wins loop by a frame;
    // a loop that waited on a load would miss many).
    let gaps: Vec<u64> = all
        .windows(2)
        .map(|p| p[1].0.frame_seq - p[0].0.frame_seq - 1)
        .filter(|g| *g > 0)
        .collect();
    assert!(gaps.iter().all(|g| *g <= 2), "frames undecided in a row: {gaps:?}");
    assert!(
        gaps.len() * 50 <= all.len(),
        "{} gaps in {} decisions: {gaps:?}",
        gaps.len(),
        all.len()
    );
    let versions: Vec<u32> = all.iter().map(|(_, d)| d.model_version).collect();
    assert!(versions[..refused_until].iter().all(|v| *v == 0), "a bad model ran: {versions:?}");
    assert_eq!(*versions.last().unwrap(), 6, "the sound model never ran: {versions:?}");
    let log = set.log();
    let refusals = log.lines().filter(|l| l.contains("announced model not loaded")).count();
    assert_eq!(refusals, 4, "{log}");
    // The flipped byte and the cut file by their digests, the wrong shapes by the tensors, the
    // missing sidecar by name.
    let said = |why: &str| log.lines().filter(|l| l.contains(why)).count();
    assert_eq!(said("weights changed since they were saved"), 2, "{log}");
    assert_eq!(said("does not fit this model"), 1, "{log}");
    assert_eq!(said("nav.json"), 1, "{log}");
    let _ = std::fs::remove_dir_all(dir);
}

/// The trainer killed (SIGKILL) in the middle of a training under the launcher, while the
/// protocol executor waits for the model: inference keeps deciding with the model it has, the
/// restarted trainer is handed the request again (the executor's last `run/control` command) and
/// trains it to the end, only then does inference switch, and nothing half-written is left.
#[test]
#[ignore = "part of `make faults` (a whole training on 2 cores)"]
fn faults_a_trainer_killed_mid_training_leaves_the_model_running_and_the_restart_trains_again() {
    let dir = scratch("trainer-kill-models");
    let first = random_model(&dir, 1);
    let trainer = r#"[[process]]
name = "trainer"
command = "ms3l-trainer"
args = ["--preset", "quick", "--device", "cpu", "--threads", "1"]
priority = "background"
after = ["sim"]
ready = { topic = "trainer/status" }
restart = "on-failure"
backoff_ms = 100
"#;
    // In real time, so inference decides on every frame while the trainer works.
    let processes = format!(
        "{}\n{}\n{RECORDER}\n{trainer}",
        sim(r#""--realtime", "--mode", "teleop""#),
        inference(&format!(r#""--mode", "teleop", "--model", "{}""#, first.display()))
    );
    let set = Set::launch("trainer-kill", &processes);
    let ipc = set.ipc("test-executor");
    set.wait_for::<RecorderStatus>(&ipc);
    let layout = ms3l_policy::protocol::RunLayout::new(set.run_dir());
    let mut executor = Executor::new(&ipc, Limits::default()).unwrap();
    // 30 s of driving: the first seconds alone are straight, and a net trained on a constant
    // label is refused as having learned nothing.
    executor.episode(&spec(ControlMode::Teleop, 900, Some(layout.nav_dataset(0)))).unwrap();
    let decisions = Decisions::collect(&set.prefix);
    // The executor's training request from a node of its own (as `ms3l protocol` would wait),
    // while this one kills the trainer once it is 5 % into the navigation net, then drives an
    // autonomous episode (the simulator moves only in episodes) while the restart trains.
    let (prefix, root) = (set.prefix.clone(), set.run_dir());
    let training = std::thread::spawn(move || {
        let ipc = Ipc::with_config("test-trainer-wait", IpcConfig::with_prefix(&prefix).unwrap())
            .unwrap();
        let mut waiting = Executor::new(&ipc, Limits::default()).unwrap();
        let layout = ms3l_policy::protocol::RunLayout::new(root);
        waiting.train(&layout, 0, &mut |_| {}).unwrap()
    });
    let status = ipc.subscriber::<TrainerStatus>(Delivery::Buffered(4)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        assert!(Instant::now() < deadline, "the trainer never trained:\n{}", set.log());
        if let Some((_, s)) = status.wait(Duration::from_millis(200)).unwrap()
            && s.phase().unwrap() == TrainerPhase::TrainingNav
            && s.progress > 0.05
        {
            break;
        }
    }
    let killed = set.pid("trainer");
    kill(Pid::from_raw(killed), Signal::SIGKILL).unwrap();
    let killed_ns = ms3l_ipc::monotonic_ns();
    executor.episode(&spec(ControlMode::Autonomous, 90, None)).unwrap();
    let outcome = training.join().unwrap();
    executor.episode(&spec(ControlMode::Autonomous, 60, None)).unwrap();
    let all = decisions.finish();
    assert!(!outcome.failed && outcome.version == 1, "{outcome:?}\n{}", set.log());
    let restarted = set.pids("trainer");
    assert_eq!(restarted.len(), 2, "one restart: {restarted:?}\n{}", set.log());
    assert!(!alive(killed));
    let versions: Vec<u32> = all.iter().map(|(_, d)| d.model_version).collect();
    let switch = versions.iter().position(|v| *v == 1).expect("the new model never ran");
    assert!(versions[..switch].iter().all(|v| *v == 0), "{versions:?}");
    assert!(versions[switch..].iter().all(|v| *v == 1), "{versions:?}");
    // The episode during the outage (90 frames, from after the kill) was decided on the old
    // model, every frame of it.
    let after_kill = all.iter().filter(|(h, d)| h.stamp_ns >= killed_ns && d.model_version == 0);
    let during = after_kill.count();
    assert!(during >= 88, "{during} decisions on the old model after the kill");
    // Every folder in models/ is a complete model: the killed training left no partial one.
    let models_dir = layout.model(1).parent().unwrap().to_path_buf();
    let names: Vec<String> = std::fs::read_dir(&models_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
    Policy::load(&layout.model(1), tch::Device::Cpu).unwrap();
    println!(
        "trainer killed mid-training: the model came {:.1} s after the request (the killed \
         training and the whole retraining); {during} decisions on the old model after the kill, \
         then version 1",
        outcome.seconds
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_live_loop_scores_every_new_model_on_its_held_out_set_and_warm_starts_retraining() {
    // At normal priority, as every trainer of a test that measures training: at SCHED_IDLE beside
    // a lasting load it trains only when a core is idle. `quick` with the warm start (the lever
    // `warm`: `quick` retrains from fresh weights, as the paper does).
    let warm = concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/levers/warm.toml");
    let trainer = format!(
        r#"[[process]]
name = "trainer"
command = "ms3l-trainer"
args = ["--preset", "{warm}", "--device", "cpu", "--threads", "1", "--priority", "normal"]
after = ["sim"]
ready = {{ topic = "trainer/status" }}
"#
    );
    let (mut set, ipc) = teleop_set("heldout", &format!("{RECORDER}\n{trainer}"));
    set.wait_for::<TrainerStatus>(&ipc);
    let layout = ms3l_policy::protocol::RunLayout::new(set.run_dir());
    // The demonstration of `make demo`: shorter ones can teach the net nothing the mean label
    // does not, and the trainer then rightly refuses to announce it.
    let schedule = ms3l_policy::protocol::Schedule {
        demo_s: 90.0,
        reverse_s: 10.0,
        heldout_s: 8.0,
        iterations: 1,
        iteration_s: 6.0,
        eval_s: 0.0,
        seed: 1,
    };
    let mut lines: Vec<String> = vec![];
    let summary =
        ms3l_protocol::run(&ipc, &layout, &schedule, Limits::default(), |l| lines.push(l.into()))
            .unwrap_or_else(|e| panic!("{e:#}\n{}", set.log()));
    // The held-out parts were recorded before any training, each into its own folder.
    let phases: Vec<&str> = summary.episodes.iter().map(|e| e.phase.as_str()).collect();
    assert_eq!(phases[2..4], ["held-out set, seen", "held-out set, reversed"], "{phases:?}");
    for (part, dir) in layout.heldout_parts() {
        let index = DatasetIndex::read(&dir).unwrap();
        assert_eq!(index.episodes.len(), 1, "{part}");
    }
    assert_eq!(summary.trainings.len(), 2, "{summary:?}");
    for (k, t) in summary.trainings.iter().enumerate() {
        assert!(!t.failed, "training {k} failed:\n{}", set.log());
        let skill = t.heldout_skill.expect("a held-out score");
        assert!(skill.is_finite() && skill > 0.0, "{t:?}");
        assert!(t.heldout_omega_skill.is_some_and(f32::is_finite), "{t:?}");
        // The model folder keeps the scores per part, and the one the status carried.
        let text = std::fs::read_to_string(layout.model(t.version).join("heldout.json")).unwrap();
        let parts: Vec<ms3l_learn::heldout::PartScore> = serde_json::from_str(&text).unwrap();
        let names: Vec<&str> = parts.iter().map(|p| p.part.as_str()).collect();
        assert_eq!(names, ["seen", "reversed", "all"]);
        assert_eq!(parts[2].score.skill as f32, skill);
    }
    // Printed after each training, for whoever watches.
    let printed = lines
        .iter()
        .filter(|l| l.contains("held-out skill ratio") && !l.contains("no held-out set"))
        .count();
    assert_eq!(printed, 2, "{lines:#?}");
    // The retraining after the self-supervised iteration started from model 1, as the
    // experiment's do with the warm lever's retrain_epochs.
    let log = set.log();
    assert!(
        log.lines().any(|l| l.contains("warm start") && l.contains("model-0001")),
        "no warm start in the trainer's log:\n{log}"
    );
    drop(ipc);
    let status = set.stop();
    assert!(status.success(), "{status:?}");
}
