//! The fault suite: a running process set, one fault at a time. Each process kind is killed
//! (SIGKILL) and hung (SIGSTOP) in turn while the set drives; the test watches the topics as any
//! subscriber would and measures, for each fault, when the launcher had a new process running,
//! when it beat, when everything the set publishes flowed again, and, where the control path
//! broke, how long the base took to receive zero wheel speeds and that it stayed still until
//! commands came back.
//!
//! The simulator set runs in `make test`; `make faults` runs it and the robot set on the device
//! emulators (and `devices.rs`'s device faults) with `MS3L_FAULTS_OUT` set, and each test writes
//! its rows there for the reliability table (`scripts/faults.sh` writes docs/faults.md).

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use ms3l_ipc::topics::{CAMERA_LEFT, Delivery};
use ms3l_ipc::{ImageSubscriber, Ipc, Subscriber};
use ms3l_schemas::*;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

use crate::common::Set;

/// What a process of a set publishes, so the test can tell it is back at work.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum Product {
    /// `camera/left`.
    Frames,
    /// `base/state`.
    State,
    /// `base/cmd`.
    Command,
    /// `policy/decision`.
    Decision,
    /// `recorder/status` (an event: once at start and per episode).
    Recorder,
    /// `trainer/status` (an event: at start and while training).
    Trainer,
}

impl Product {
    /// Published continuously (not only on events), so a healthy set shows it within a second.
    fn continuous(self) -> bool {
        !matches!(self, Product::Recorder | Product::Trainer)
    }
}

/// Everything the test sees of the running set, drained every few milliseconds.
pub struct Watch {
    beats: Subscriber<Heartbeat>,
    frames: ImageSubscriber,
    state: Subscriber<BaseState>,
    cmd: Subscriber<BaseCmd>,
    decision: Subscriber<PolicyDecision>,
    recorder: Subscriber<RecorderStatus>,
    trainer: Subscriber<TrainerStatus>,
    /// The last beat of each pid.
    beat: HashMap<u32, Instant>,
    /// The last arrival of each product.
    pub seen: HashMap<Product, Instant>,
    /// Every `base/state`'s requested wheel speeds (left, right; mm/s) with its arrival.
    pub wheels: Vec<(Instant, (i16, i16))>,
    /// The arrival of every `base/cmd`.
    pub commands: Vec<Instant>,
    /// The emulated Create 2's report of each command it executed: where there is one, the
    /// wheels come from it instead of `base/state`.
    robot: Option<Receiver<(Instant, String)>>,
}

/// What the faulted process is to the base.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Role {
    /// The simulator: the base itself, gone with it and back at rest.
    Simulator,
    /// `ms3l-base`: the wheels keep their last command until a new driver says zero.
    Driver,
    /// Anything else: the control path may break (no `base/cmd`), and the driver's watchdog stops.
    Other,
}

impl Watch {
    pub fn new(ipc: &Ipc) -> Self {
        Self {
            beats: ipc.subscriber(Delivery::Buffered(8)).unwrap(),
            frames: ipc.image_subscriber(CAMERA_LEFT, Delivery::LatestWins).unwrap(),
            state: ipc.subscriber(Delivery::Buffered(4)).unwrap(),
            cmd: ipc.subscriber(Delivery::Buffered(4)).unwrap(),
            decision: ipc.subscriber(Delivery::Buffered(16)).unwrap(),
            recorder: ipc.subscriber(Delivery::Buffered(16)).unwrap(),
            trainer: ipc.subscriber(Delivery::Buffered(4)).unwrap(),
            beat: HashMap::new(),
            seen: HashMap::new(),
            wheels: Vec::new(),
            commands: Vec::new(),
            robot: None,
        }
    }

    /// Takes the wheel speeds from the emulated Create 2's own report (its stdout lines, which
    /// are this watch's from now on).
    pub fn with_robot(mut self, robot: &mut crate::robot::Emulator) -> Self {
        let (_, none) = std::sync::mpsc::channel();
        self.robot = Some(std::mem::replace(&mut robot.lines, none));
        self
    }

    /// Takes in everything published since the last call.
    fn drain(&mut self) {
        let now = Instant::now();
        while let Some((_, b)) = self.beats.receive().unwrap() {
            self.beat.insert(b.pid, now);
        }
        while self.frames.receive().unwrap().is_some() {
            self.seen.insert(Product::Frames, now);
        }
        while let Some((_, s)) = self.state.receive().unwrap() {
            self.seen.insert(Product::State, now);
            if self.robot.is_none() {
                self.wheels.push((now, (s.requested_left_mmps, s.requested_right_mmps)));
            }
        }
        if let Some(lines) = &self.robot {
            while let Ok((at, line)) = lines.try_recv() {
                if let Some((right, left)) = crate::robot::drive_direct(&line) {
                    self.wheels.push((at, (left, right)));
                }
            }
        }
        while self.cmd.receive().unwrap().is_some() {
            self.seen.insert(Product::Command, now);
            self.commands.push(now);
        }
        while self.decision.receive().unwrap().is_some() {
            self.seen.insert(Product::Decision, now);
        }
        while self.recorder.receive().unwrap().is_some() {
            self.seen.insert(Product::Recorder, now);
        }
        while self.trainer.receive().unwrap().is_some() {
            self.seen.insert(Product::Trainer, now);
        }
    }

    /// Drains for `d`, every 2 ms.
    pub fn follow(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.drain();
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn seen_since(&self, p: Product, t: Instant) -> bool {
        self.seen.get(&p).is_some_and(|s| *s >= t)
    }

    fn beating_since(&self, pid: i32, t: Instant) -> bool {
        self.beat.get(&(pid as u32)).is_some_and(|b| *b >= t)
    }

    /// Waits until every process of `names` beats from its newest pid and every continuous
    /// product of `products` flows (both within the last second).
    pub fn healthy(&mut self, set: &Set, names: &[&str], products: &[Product]) {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            self.follow(Duration::from_millis(50));
            let recent = Instant::now() - Duration::from_secs(1);
            let silent: Vec<&str> = names
                .iter()
                .copied()
                .filter(|n| set.pids(n).last().is_none_or(|p| !self.beating_since(*p, recent)))
                .collect();
            let idle: Vec<Product> = products
                .iter()
                .copied()
                .filter(|p| p.continuous() && !self.seen_since(*p, recent))
                .collect();
            if silent.is_empty() && idle.is_empty() {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "the set is not healthy: silent {silent:?}, not flowing {idle:?}:\n{}",
                set.log()
            );
        }
    }
}

/// One fault and what the set did about it (durations from the moment of the fault).
#[derive(Debug)]
pub struct Outcome {
    pub process: String,
    pub fault: &'static str,
    /// A new process of the same name was started.
    pub restarted: Duration,
    /// The new process beat on `health/heartbeat`.
    pub beating: Duration,
    /// Every product of the set was published again after the restart.
    pub flowing: Duration,
    /// Where `base/cmd` stopped for more than 100 ms: from its last command to the first
    /// `base/state` asking for zero wheel speeds.
    pub stop: Option<Duration>,
    /// Where the base stopped: no `base/state` asked for motion until commands came again.
    pub stayed_still: Option<bool>,
    /// What the process is to the base.
    pub role: Role,
    /// The control path broke while the base stood still (nothing to stop).
    pub at_rest: bool,
    /// Commands came back this soon after the last one (< 300 ms), before any stop.
    pub quick_back: Option<Duration>,
}

impl Outcome {
    /// The table row: process, fault, restarted, beating, flowing, wheels at zero.
    pub fn row(&self) -> String {
        let ms = |d: Duration| format!("{:.0} ms", d.as_secs_f64() * 1e3);
        let stop = match (self.stop, self.stayed_still) {
            (Some(d), Some(true)) if self.role == Role::Driver => {
                format!("{} after the fault (the new driver's start sequence)", ms(d))
            }
            (Some(d), Some(true)) => {
                format!("{} after the last command; still until commands resumed", ms(d))
            }
            (Some(d), _) => format!("{}; **moved before the control path was back**", ms(d)),
            (None, _) if self.at_rest => "commands stopped while the base stood still".into(),
            (None, _) if self.quick_back.is_some() => format!(
                "commands back {} after the last one, before the watchdog's stop: none needed",
                ms(self.quick_back.unwrap_or_default())
            ),
            (None, _) if self.role == Role::Simulator => {
                "the simulated base restarts at rest".into()
            }
            (None, _) => "commands never stopped".into(),
        };
        format!(
            "| `{}` | {} | {} | {} | {} | {} |",
            self.process,
            self.fault,
            ms(self.restarted),
            ms(self.beating),
            ms(self.flowing),
            stop
        )
    }
}

pub const TABLE_HEAD: &str = "| process | fault | new process started | beating | everything flowing | base/cmd gap → zero wheels |\n|---|---|---|---|---|---|";

/// Stops or kills `process`'s current pid and follows the set until it has recovered:
/// a new pid of that name beats and every product of `products` was published after it started.
pub fn inject(
    set: &Set,
    watch: &mut Watch,
    process: &str,
    signal: Signal,
    products: &[Product],
    role: Role,
) -> Outcome {
    let before = set.pids(process);
    let pid = *before.last().expect("the process runs");
    let at = Instant::now();
    kill(Pid::from_raw(pid), signal).unwrap();
    let fault = if signal == Signal::SIGKILL { "killed (SIGKILL)" } else { "hung (SIGSTOP)" };
    let o = recover(set, watch, process, before.len(), at, products, role, fault);
    assert!(!crate::common::alive(pid), "{process} {pid} is still there after {signal:?}");
    o
}

/// Follows the set from a fault of `process` at `at` (it had been started `starts` times)
/// until a new pid of that name beats and every product of `products` was published after it
/// started; measures what the base did meanwhile.
#[allow(clippy::too_many_arguments)]
pub fn recover(
    set: &Set,
    watch: &mut Watch,
    process: &str,
    starts: usize,
    at: Instant,
    products: &[Product],
    role: Role,
    fault: &'static str,
) -> Outcome {
    // The trainer's heartbeat on the robot is 120 s.
    let deadline = at + Duration::from_secs(180);
    let (mut restarted, mut beating, mut flowing) = (None, None, None);
    while flowing.is_none() {
        assert!(
            Instant::now() < deadline,
            "{process} {fault}: not recovered in 180 s (restarted {restarted:?}, beating \
             {beating:?}):\n{}",
            set.log()
        );
        watch.follow(Duration::from_millis(5));
        let now = Instant::now();
        let pids = set.pids(process);
        if restarted.is_none() && pids.len() > starts {
            restarted = Some(now);
        }
        if let (Some(r), None) = (restarted, beating)
            && watch.beating_since(*pids.last().unwrap(), r)
        {
            beating = Some(now);
        }
        // Continuous products after the new process beat; events (published once at start,
        // perhaps before the first beat) after the fault.
        if let Some(b) = beating
            && products.iter().all(|p| watch.seen_since(*p, if p.continuous() { b } else { at }))
        {
            flowing = Some(now);
        }
    }
    let (restarted, beating, flowing) = (restarted.unwrap(), beating.unwrap(), flowing.unwrap());
    // When the control path broke: the fault itself for the driver (its commands stop reaching
    // the robot), else the last command before the first gap of more than 100 ms in base/cmd.
    let cmds: Vec<Instant> =
        watch.commands.iter().copied().filter(|t| *t >= at - Duration::from_millis(200)).collect();
    let gap = cmds.windows(2).find(|w| w[1] - w[0] > Duration::from_millis(100) && w[1] > at);
    let broke = match role {
        Role::Simulator => None,
        Role::Driver => Some(at),
        Role::Other => gap.map(|w| w[0]).or_else(|| {
            // Commands had not come back when everything else flowed again.
            cmds.last().copied().filter(|t| Instant::now() - *t > Duration::from_millis(100))
        }),
    };
    // Commands back within 300 ms (the watchdog's 250 ms, one wake-up, and this loop's view of
    // both commands), with no zero executed meanwhile: the path came back before, or just as,
    // the driver would have stopped; nothing had to stop.
    let quick_back = broke.and_then(|b| {
        let r = cmds.iter().copied().find(|t| *t > b)?;
        let zero = watch.wheels.iter().any(|(t, w)| *t > b && *t < r && *w == (0, 0));
        (role == Role::Other && r - b < Duration::from_millis(300) && !zero).then(|| r - b)
    });
    // Only a base that was moving can show a stop.
    let moving = broke.is_some_and(|b| {
        watch.wheels.iter().rfind(|(t, _)| *t <= b).is_some_and(|(_, w)| *w != (0, 0))
    });
    let (stop, stayed_still) = match (broke, role) {
        (None, _) => (None, None),
        (Some(_), Role::Other) if !moving => (None, None),
        // Commands came back before the driver's watchdog ran out: nothing had to stop.
        (Some(_), Role::Other) if quick_back.is_some() => (None, None),
        // Only a driver talks to the robot: the first zero after the fault is the new driver's
        // start sequence, and from then on the new driver is the control path.
        (Some(broke), Role::Driver) => {
            let zero = watch.wheels.iter().find(|(t, w)| *t > broke && *w == (0, 0));
            (Some(zero.map_or(Instant::now(), |(t, _)| *t) - broke), Some(zero.is_some()))
        }
        (Some(broke), _) => {
            // The stop is the first zero before commands came back. Still from it until then;
            // the robot may execute the first command back before this process has drained it
            // from base/cmd (the emulator's report is stamped by a thread of its own, this loop
            // drains every few ms and may be descheduled on a loaded machine): motion in the
            // last 50 ms before it does not count.
            let resumed = cmds.iter().copied().find(|t| *t > broke).unwrap_or(Instant::now());
            let settled = resumed - Duration::from_millis(50);
            let after: Vec<&(Instant, (i16, i16))> =
                watch.wheels.iter().filter(|(t, _)| *t > broke && *t < resumed).collect();
            match after.iter().position(|(_, w)| *w == (0, 0)) {
                None => (Some(resumed - broke), Some(false)),
                Some(i) => {
                    let still =
                        after[i..].iter().filter(|(t, _)| *t < settled).all(|(_, w)| *w == (0, 0));
                    (Some(after[i].0 - broke), Some(still))
                }
            }
        }
    };
    watch.commands.retain(|t| *t > at);
    watch.wheels.retain(|(t, _)| *t > at);
    Outcome {
        process: process.into(),
        fault,
        restarted: restarted - at,
        beating: beating - at,
        flowing: flowing - at,
        stop,
        stayed_still,
        role,
        at_rest: broke.is_some() && !moving && role == Role::Other,
        quick_back,
    }
}

/// Writes the rows of one suite to `$MS3L_FAULTS_OUT/<name>.md` when `make faults` asks for it.
pub fn report(name: &str, title: &str, outcomes: &[Outcome]) {
    let mut text = format!("### {title}\n\n{TABLE_HEAD}\n");
    for o in outcomes {
        println!("{}", o.row());
        let _ = writeln!(text, "{}", o.row());
    }
    if let Some(dir) = std::env::var_os("MS3L_FAULTS_OUT") {
        let dir = PathBuf::from(dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(format!("{name}.md")), text).unwrap();
    }
}

/// The shipped launch file's processes (without its `[launch]` table), each restarted on failure
/// (after `backoff_ms` where the file gives no backoff) and then changed by `adapt` (given its name and table), plus `extra`
/// process tables.
pub fn shipped_set(
    file: &str,
    backoff_ms: i64,
    adapt: impl Fn(&str, &mut toml::Table),
    extra: &str,
) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(file);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut table: toml::Table = toml::from_str(&text).unwrap();
    table.remove("launch");
    for p in table["process"].as_array_mut().unwrap() {
        let p = p.as_table_mut().unwrap();
        p.entry("restart").or_insert_with(|| "on-failure".into());
        p.entry("backoff_ms").or_insert_with(|| backoff_ms.into());
        let name = p["name"].as_str().unwrap().to_string();
        adapt(&name, p);
    }
    format!("{}\n{extra}", toml::to_string(&table).unwrap())
}

/// Appends `more` to the `args` array of a process table.
pub fn add_args(p: &mut toml::Table, more: &[&str]) {
    let args = p.entry("args").or_insert_with(|| toml::Value::Array(Vec::new()));
    args.as_array_mut().unwrap().extend(more.iter().map(|a| toml::Value::from(*a)));
}

/// Every episode file in `dir` reads with the official MCAP reader (Python `mcap`): the closed
/// ones (in the index) to their end, the ones a killed recorder left up to their last complete
/// chunk; ms3l's own reader loads exactly the samples Python found. Returns (closed, cut) files.
pub fn episodes_read(dir: &Path) -> (usize, usize) {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    let script = r#"
import sys
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message
for path in sys.argv[1:]:
    topics, samples = {}, 0
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message) and topics[record.channel_id] == "/ms3l/sample":
                    samples += 1
        how = "complete"
    except Exception as e:
        how = type(e).__name__
    print(path.rsplit("/", 1)[-1], samples, how)
"#;
    let out =
        std::process::Command::new(python).arg("-c").arg(script).args(&files).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let index = ms3l_formats::dataset::DatasetIndex::read(dir).unwrap();
    let (mut closed, mut cut, mut samples) = (0, 0, 0usize);
    for line in text.lines() {
        let f: Vec<&str> = line.split(' ').collect();
        samples += f[1].parse::<usize>().unwrap();
        if let Some(e) = index.episodes.iter().find(|e| e.file == f[0]) {
            assert_eq!(f[2], "complete", "a closed episode reads to its end: {text}");
            assert_eq!(f[1], e.frames.to_string(), "{text}");
            closed += 1;
        } else {
            cut += 1;
        }
    }
    // (A set driven by π_s alone records no frame: then both say there is nothing.)
    match ms3l_formats::dataset::SampleSet::load(&[dir.to_path_buf()], 32) {
        Ok(set) => assert_eq!(set.len(), samples, "ms3l's reader and Python's agree: {text}"),
        Err(ms3l_formats::dataset::DatasetError::Empty(_)) => assert_eq!(samples, 0, "{text}"),
        Err(e) => panic!("{e}\n{text}"),
    }
    (closed, cut)
}

/// The heartbeat timeouts of `launch/sim.toml` (and the test's trainer), in ms.
fn heartbeat_ms(name: &str) -> u64 {
    match name {
        "sim" => 1000,
        "inference" | "recorder" => 3000,
        _ => 2000,
    }
}

/// The simulator set of `launch/sim.toml` (restarted on failure, as the robot's) with an idle
/// trainer, driving the hallway: each process killed, then hung, one at a time.
#[test]
fn every_process_of_the_simulator_set_killed_or_hung_is_replaced_and_the_set_goes_on() {
    // At normal priority: at SCHED_IDLE beside a lasting load (CI's other tests, `make stress`)
    // its restart waits for idle CPU time, and the test would measure the machine, not the
    // launcher's restart.
    let trainer = "[[process]]\nname = \"trainer\"\ncommand = \"ms3l-trainer\"\n\
                   args = [\"--preset\", \"quick\", \"--priority\", \"normal\"]\n\
                   after = [\"sim\"]\nready = { topic = \"trainer/status\" }\n\
                   restart = \"on-failure\"\nbackoff_ms = 100\nheartbeat_ms = 2000\n";
    // The visualizer on a port of its own, so parallel tests do not collide; inference may be
    // killed up to six times (below), more restarts in a row than the shipped three.
    let adapt = |name: &str, p: &mut toml::Table| {
        if name == "visualizer" {
            add_args(p, &["--port", "0"]);
        }
        if name == "inference" {
            p.insert("max_restarts".into(), 8.into());
        }
    };
    let processes = shipped_set("launch/sim.toml", 100, adapt, trainer);
    let mut set = Set::launch("faults-sim", &processes);
    let ipc = set.ipc("test-faults");
    set.wait_for::<RecorderStatus>(&ipc);
    let mut watch = Watch::new(&ipc);
    let names = ["sim", "inference", "recorder", "visualizer", "trainer"];
    let products = [Product::Frames, Product::State, Product::Command, Product::Decision];
    let mut outcomes = Vec::new();
    let mut dead_man_seen = false;
    for name in names {
        for signal in [Signal::SIGKILL, Signal::SIGSTOP] {
            watch.healthy(&set, &names, &products);
            // The process's own product must come back too (events at start for these two).
            let mut wanted = products.to_vec();
            match name {
                "recorder" => wanted.push(Product::Recorder),
                "trainer" => wanted.push(Product::Trainer),
                _ => {}
            }
            let role = if name == "sim" { Role::Simulator } else { Role::Other };
            let o = inject(&set, &mut watch, name, signal, &wanted, role);
            println!("{o:?}");
            // Found at once when it exits, after its heartbeat timeout when it hangs; restarted
            // after its backoff (doubled for the second fault). The slack is for a loaded machine.
            let found = if signal == Signal::SIGKILL { 0 } else { heartbeat_ms(name) };
            let bound = Duration::from_millis(found + 200 + 1500);
            assert!(o.restarted < bound, "{o:?}\n{}", set.log());
            if name == "inference"
                && let Some(stop) = o.stop
            {
                // The simulated base has the driver's 250 ms dead-man, checked once a frame.
                let (lo, hi) = (Duration::from_millis(240), Duration::from_millis(400));
                assert!(stop >= lo && stop < hi, "{o:?}");
                assert_eq!(o.stayed_still, Some(true), "{o:?}\n{}", set.log());
                dead_man_seen = true;
            }
            outcomes.push(o);
        }
        // The operator may have stood still at both inference faults (an episode's end, a turn
        // on the spot): kill it again until once the base was moving, so the dead-man is measured.
        let mut tries = 0;
        while name == "inference" && !dead_man_seen && tries < 4 {
            tries += 1;
            watch.healthy(&set, &names, &products);
            let o = inject(&set, &mut watch, name, Signal::SIGKILL, &products, Role::Other);
            println!("{o:?} (again, for a moving base)");
            if let Some(stop) = o.stop {
                let (lo, hi) = (Duration::from_millis(240), Duration::from_millis(400));
                assert!(stop >= lo && stop < hi, "{o:?}");
                assert_eq!(o.stayed_still, Some(true), "{o:?}\n{}", set.log());
                dead_man_seen = true;
            }
            outcomes.push(o);
        }
    }
    assert!(dead_man_seen, "inference never left while the simulated base moved");
    let log = set.log();
    assert!(log.contains("hung; SIGKILL"), "{log}");
    // Every shared-memory segment, event socket and service file of the set (after ten restarts)
    // is its owner's alone: nobody else on the machine can read frames or send commands.
    let files = crate::common::ipc_files(&set.prefix);
    assert!(files.len() > 20, "{files:?}");
    for f in &files {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::symlink_metadata(f).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "{} is mode {:o}", f.display(), mode & 0o777);
    }
    // The launcher removes the prefix's files when it ends: leave before it does.
    drop(watch);
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
    let (closed, cut) = episodes_read(&set.run_dir().join("datasets/teleop"));
    // One episode per recorder process: two cut short by the faults, the last closed at the end.
    assert!(closed + cut >= 3 && closed >= 1, "{closed} closed, {cut} cut episode files");
    report(
        "simulator",
        "The simulator set (`launch/sim.toml`, restarted on failure, with an idle trainer)",
        &outcomes,
    );
}

/// The robot set of `launch/robot.toml` on the device emulators (the camera playing an image
/// folder, the sonar pair and the Create 2 behind real pseudo-terminals, no gamepad), with π_s
/// driving: each process killed, then hung, one at a time. The wheel speeds are the emulated
/// Create 2's own report of each Drive Direct it executed.
#[test]
#[ignore = "part of `make faults` (about 4 min: the trainer's heartbeat is 120 s)"]
fn every_process_of_the_robot_set_killed_or_hung_is_replaced_and_the_create2_stops() {
    let (mut set, mut robot, _sonar, ipc) =
        crate::devices::robot_set_on_emulators("faults-robot", &[]);
    let mut watch = Watch::new(&ipc).with_robot(&mut robot);
    let names = crate::devices::ROBOT_NAMES;
    let products = [Product::Frames, Product::State, Product::Command, Product::Decision];
    watch.healthy(&set, &names, &products);
    watch.follow(Duration::from_secs(1));
    let moving = watch.wheels.iter().filter(|(_, w)| *w != (0, 0)).count();
    assert!(moving > 10, "π_s does not drive the emulated robot ({moving} moving commands)");
    let mut outcomes = Vec::new();
    for name in names {
        for signal in [Signal::SIGKILL, Signal::SIGSTOP] {
            watch.healthy(&set, &names, &products);
            let mut wanted = products.to_vec();
            match name {
                "recorder" => wanted.push(Product::Recorder),
                "trainer" => wanted.push(Product::Trainer),
                _ => {}
            }
            let role = if name == "base" { Role::Driver } else { Role::Other };
            let o = inject(&set, &mut watch, name, signal, &wanted, role);
            println!("{}", o.row());
            if let Some(stop) = o.stop {
                // The driver's watchdog: 250 ms after the last command, plus one wake-up. A dead
                // or hung driver: the launcher's detection, the 50 ms backoff, the new driver.
                let (lo, hi) = if name == "base" { (0, 1000) } else { (240, 300) };
                let ok = stop >= Duration::from_millis(lo) && stop <= Duration::from_millis(hi);
                assert!(ok, "{o:?}\n{}", set.log());
                assert_eq!(o.stayed_still, Some(true), "{o:?}\n{}", set.log());
            }
            if matches!(name, "camera" | "inference" | "base") {
                let seen = o.stop.is_some() || o.quick_back.is_some();
                assert!(seen, "the control path did not break: {o:?}");
            }
            outcomes.push(o);
        }
    }
    drop(watch);
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
    let (closed, cut) = episodes_read(&set.run_dir().join("datasets/teleop"));
    assert!(closed + cut >= 3 && closed >= 1, "{closed} closed, {cut} cut episode files");
    report(
        "robot",
        "The robot set (`launch/robot.toml` on the device emulators, π_s driving)",
        &outcomes,
    );
}

/// The recording disk fills mid-run: a 2 MiB tmpfs mounted on the dataset folder in a private
/// mount namespace (no root needed; the set's shared memory is the test's), the simulator set
/// recording 1 s episodes. The episode that meets the full disk stops where it is and
/// `recorder/status` says `DiskFull`; the recorder keeps running (not restarted, still beating),
/// the robot keeps being driven, and every file written before reads whole.
#[test]
fn faults_a_disk_that_fills_while_recording_stops_the_episode_and_the_set_goes_on() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    if !crate::common::user_namespaces() {
        return;
    }
    let dir = crate::common::scratch("faults", "disk-full");
    let (run, copy) = (dir.join("run"), dir.join("copy"));
    let dataset = run.join("datasets/teleop");
    std::fs::create_dir_all(&copy).unwrap();
    let prefix = format!("ms3l_test_diskfull_{}_", std::process::id());
    let file = dir.join("set.toml");
    std::fs::write(
        &file,
        r#"[launch]
name = "test-disk-full"

[[process]]
name = "sim"
command = "ms3l-sim"
args = ["--realtime", "--scene", "hallway", "--width", "96", "--height", "72", "--mode", "teleop"]
ready = { topic = "camera/left" }
heartbeat_ms = 1000

[[process]]
name = "inference"
command = "ms3l-inference"
args = ["--preset", "quick", "--mode", "teleop"]
after = ["sim"]
ready = { topic = "policy/decision" }
heartbeat_ms = 3000

[[process]]
name = "recorder"
command = "ms3l-recorder"
args = ["--preset", "quick", "--scene", "hallway", "--dataset", "datasets/teleop", "--chunk-kib", "16", "--rotate-s", "1"]
after = ["inference"]
ready = { topic = "recorder/status" }
heartbeat_ms = 3000
restart = "on-failure"
"#,
    )
    .unwrap();
    // The launch inside the namespace; what the dataset folder holds is copied out at the end
    // (the tmpfs goes with the namespace).
    let script = r#"set -e
mkdir -p "$3"
mount -t tmpfs -o size=2m tmpfs "$3"
"$0" launch "$1" --run-dir "$2" --prefix "$4" &
echo "launcher pid=$!"
rc=0
wait $! || rc=$?
cp -a "$3"/. "$5"/
exit $rc"#;
    let mut child = Command::new("unshare")
        .args(crate::common::UNSHARE)
        .args(["sh", "-c", script, env!("CARGO_BIN_EXE_ms3l")])
        .args([&file, &run, &dataset])
        .arg(&prefix)
        .arg(&copy)
        .env_clear()
        .env("PATH", "/usr/bin:/bin")
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    for stream in [
        Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
        Box::new(child.stderr.take().unwrap()),
    ] {
        let log = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stream).lines().map_while(Result::ok) {
                let mut l = log.lock().unwrap();
                l.push_str(&line);
                l.push('\n');
            }
        });
    }
    let text = || log.lock().unwrap().clone();
    let pid_of = |what: &str| -> Option<i32> {
        let t = text();
        let line = t.lines().find(|l| l.contains(what))?;
        let at = line.find("pid=")?;
        line[at + 4..].split_whitespace().next()?.parse().ok()
    };
    let ipc =
        Ipc::with_config("test-disk", ms3l_ipc::IpcConfig::with_prefix(&prefix).unwrap()).unwrap();
    let status = ipc.subscriber::<RecorderStatus>(Delivery::Buffered(16)).unwrap();
    let beats = ipc.subscriber::<Heartbeat>(Delivery::Buffered(8)).unwrap();
    let cmds = ipc.subscriber::<BaseCmd>(Delivery::Buffered(4)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(90);
    let (mut closed, mut full) = (0, false);
    while !full {
        assert!(Instant::now() < deadline, "the disk never filled:\n{}", text());
        if let Some((_, s)) = status.wait(Duration::from_millis(100)).unwrap() {
            match s.state().unwrap() {
                RecorderState::Closed => closed += 1,
                RecorderState::DiskFull => full = true,
                RecorderState::Failed => panic!("a failure other than the disk:\n{}", text()),
                _ => {}
            }
        }
    }
    // Two more seconds: the recorder beats on and is not restarted, commands keep flowing, and
    // each new episode meets the full disk again.
    let recorder = pid_of("started process=recorder").expect("the recorder's pid") as u32;
    let (mut recorder_beats, mut commands) = (0, 0);
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        while let Some((_, b)) = beats.receive().unwrap() {
            recorder_beats += usize::from(b.pid == recorder);
        }
        while cmds.receive().unwrap().is_some() {
            commands += 1;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(recorder_beats >= 10, "{recorder_beats} beats from the recorder after the disk filled");
    assert!(commands >= 40, "{commands} commands in 2 s after the disk filled");
    let log_now = text();
    let starts = log_now.lines().filter(|l| l.contains("started process=recorder")).count();
    assert_eq!(starts, 1, "the recorder was restarted:\n{log_now}");
    assert!(log_now.contains("disk full: the episode stops here"), "{log_now}");
    drop((status, beats, cmds));
    drop(ipc);
    let launcher = pid_of("launcher pid=").expect("the launcher's pid");
    kill(Pid::from_raw(launcher), Signal::SIGTERM).unwrap();
    let exit = child.wait().unwrap();
    assert!(exit.success(), "{exit:?}\n{}", text());
    let index = ms3l_formats::dataset::DatasetIndex::read(&copy).unwrap();
    assert!(!index.episodes.is_empty() && closed >= 1, "{index:?}");
    assert!(index.episodes.iter().all(|e| e.sha256.is_some()));
    let (read_closed, cut) = episodes_read(&copy);
    assert_eq!(read_closed, index.episodes.len());
    println!(
        "disk full after {closed} closed episodes; {cut} cut short; the set drove on ({commands} \
         commands in the next 2 s)"
    );
    let _ = ms3l_ipc::IpcConfig::with_prefix(&prefix).map(|c| c.remove_leftover_files());
}

/// What `/proc` says of one process: resident memory (KiB) and open descriptors.
fn usage(pid: i32) -> Option<(u64, usize)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    Some((rss, fds))
}

/// `make soak`: the simulator set of `launch/sim.toml` (recording, a new file every 5 min) for
/// `MS3L_SOAK_S` seconds (1800 unless set). After a 2-minute warm-up, no process may grow its
/// resident memory by more than 64 MiB or its open descriptors by more than 16, none may be
/// restarted, and the set must publish throughout. Prints one line of samples a minute.
#[test]
#[ignore = "`make soak` (30 min)"]
fn soak_the_simulator_set_runs_for_half_an_hour_without_growing() {
    let seconds: u64 =
        std::env::var("MS3L_SOAK_S").ok().and_then(|s| s.parse().ok()).unwrap_or(1800);
    let adapt = |name: &str, p: &mut toml::Table| {
        if name == "visualizer" {
            add_args(p, &["--port", "0"]);
        }
    };
    let processes = shipped_set("launch/sim.toml", 500, adapt, "");
    let mut set = Set::launch("soak", &processes);
    let ipc = set.ipc("test-soak");
    set.wait_for::<RecorderStatus>(&ipc);
    let mut watch = Watch::new(&ipc);
    let names = ["sim", "inference", "recorder", "visualizer"];
    let products = [Product::Frames, Product::State, Product::Command, Product::Decision];
    watch.healthy(&set, &names, &products);
    let start = Instant::now();
    let warm = Duration::from_secs(120.min(seconds / 4));
    let mut baseline: HashMap<&str, (u64, usize)> = HashMap::new();
    let mut worst: HashMap<&str, (u64, usize)> = HashMap::new();
    let mut last_print = Instant::now();
    while start.elapsed() < Duration::from_secs(seconds) {
        // Everything flows: a second without a frame or a command is a stall.
        watch.follow(Duration::from_secs(1));
        let recent = Instant::now() - Duration::from_secs(1);
        for p in products {
            assert!(
                watch.seen_since(p, recent),
                "{p:?} stalled at {:?}:\n{}",
                start.elapsed(),
                set.log()
            );
        }
        watch.wheels.clear();
        watch.commands.clear();
        let mut line = format!("{:>5.0} s", start.elapsed().as_secs_f64());
        for name in names {
            let pids = set.pids(name);
            assert_eq!(pids.len(), 1, "{name} was restarted:\n{}", set.log());
            let (rss, fds) = usage(pids[0]).unwrap_or_else(|| panic!("{name} is gone"));
            if start.elapsed() >= warm {
                let base = *baseline.entry(name).or_insert((rss, fds));
                let w = worst.entry(name).or_insert((rss, fds));
                *w = (w.0.max(rss), w.1.max(fds));
                assert!(rss <= base.0 + 64 * 1024, "{name}: RSS {rss} KiB from {} KiB", base.0);
                assert!(fds <= base.1 + 16, "{name}: {fds} descriptors from {}", base.1);
            }
            let _ = write!(line, "  {name} {:.0} MiB {fds} fd", rss as f64 / 1024.0);
        }
        if last_print.elapsed() >= Duration::from_secs(60) {
            println!("{line}");
            last_print = Instant::now();
        }
    }
    let mut summary = String::from(
        "| process | RSS after warm-up | highest RSS | descriptors after warm-up | most descriptors |\n|---|---|---|---|---|\n",
    );
    for name in names {
        let (b, w) = (baseline[name], worst[name]);
        let _ = writeln!(
            summary,
            "| `{name}` | {:.1} MiB | {:.1} MiB | {} | {} |",
            b.0 as f64 / 1024.0,
            w.0 as f64 / 1024.0,
            b.1,
            w.1
        );
    }
    println!("{summary}");
    drop(watch);
    drop(ipc);
    assert!(set.stop().success(), "{}", set.log());
    if let Some(dir) = std::env::var_os("MS3L_FAULTS_OUT") {
        let text = format!("### Soak: the simulator set for {} min\n\n{summary}", seconds / 60);
        std::fs::write(PathBuf::from(dir).join("soak.md"), text).unwrap();
    }
}
