//! The supervisor behind `ms3l launch`: starts a launch file's processes in dependency order, each
//! only once those it starts `after` are ready, prefixes their output with their names (and keeps a
//! log per process in the run folder), restarts them per their policy, and stops the set in reverse
//! order on SIGINT/SIGTERM or when a process fails for good. One iceoryx2 prefix per launch, given to
//! every child as `MS3L_IPC_PREFIX`; when the set is down, nodes of dead children are cleaned and the
//! prefix's files removed.
//!
//! Liveness: a process with `heartbeat_ms` is watched on `health/heartbeat` (each beat carries its
//! pid). Its first beat comes from its main loop, so until then it is starting and gets the
//! start-up limit (`startup_ms`, default the ready timeout); from its first beat, one silent past
//! its timeout is hung (stopped, deadlocked, stuck in a call): it gets SIGKILL and its restart
//! policy, and the log says how long it was silent and how long it took to beat again. A process that ran `stable_s` counts as recovered and its restart count starts
//! over.
//!
//! Priority classes: `background` is applied by the supervisor to the whole child (SCHED_IDLE, else
//! nice 19): a watched process from its first beat, every thread it has then and every one it
//! starts later, so that its start-up is not starved by a lasting load; an unwatched one before
//! `exec`. `realtime` is passed as `MS3L_PRIORITY_CLASS=realtime`, for the process to apply to its
//! control thread only (its libtorch or worker threads must stay at normal priority).

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use std::collections::VecDeque;

use ms3l_ipc::{Delivery, Ipc, IpcConfig, IpcError, Message, Subscriber, topics};
use ms3l_schemas::Heartbeat;

use crate::launchfile::{LaunchFile, ProcessSpec, Ready, Restart};
use crate::priority::PriorityClass;

/// How long a stopping child gets between SIGTERM and SIGKILL.
pub const STOP_GRACE: Duration = Duration::from_secs(5);

/// How often the supervisor looks at heartbeats and due restarts: a hung process is killed at
/// most this long after its timeout.
pub const TICK: Duration = Duration::from_millis(20);

/// Where and how a launch runs.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The run folder (created): `launch.toml`, `prefix`, `logs/<name>.log`.
    pub run_dir: PathBuf,
    /// Folder searched first for bare command names (the `ms3l` binary's own folder).
    pub bin_dir: Option<PathBuf>,
    /// The iceoryx2 prefix of the launch.
    pub ipc: IpcConfig,
    /// How long a process may take to become ready.
    pub ready_timeout: Duration,
}

/// Why a launch ended other than by request.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// The run folder or a log could not be written.
    #[error("{path}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A command could not be started.
    #[error("process {name:?}: cannot start {command:?}")]
    Spawn {
        /// The process.
        name: String,
        /// The command as resolved.
        command: String,
        /// Why.
        source: std::io::Error,
    },
    /// A process did not become ready in time.
    #[error("process {name:?} was not ready after {seconds:.1} s ({what})")]
    NotReady {
        /// The process.
        name: String,
        /// The timeout (s).
        seconds: f64,
        /// What was awaited.
        what: String,
    },
    /// A process ended before it was ready.
    #[error("process {name:?} exited before it was ready ({status})")]
    DiedStarting {
        /// The process.
        name: String,
        /// How it ended.
        status: String,
    },
    /// A process failed and its restart policy gave up.
    #[error("process {name:?} failed ({status}) after {restarts} restart(s)")]
    Failed {
        /// The process.
        name: String,
        /// How it last ended.
        status: String,
        /// Restarts made.
        restarts: u32,
    },
    /// The readiness probe could not be set up.
    #[error("process {name:?}: readiness on {topic:?}")]
    Probe {
        /// The process.
        name: String,
        /// The topic.
        topic: String,
        /// Why.
        source: IpcError,
    },
}

/// How an exit reads in messages: `exit 3`, `signal 9`.
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit {code}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown".into(),
    }
}

/// Resolves a bare command name: `bin_dir/<name>` when it exists, else the name (for `PATH`).
pub fn resolve_command(command: &str, bin_dir: Option<&Path>) -> PathBuf {
    if !command.contains('/')
        && let Some(candidate) = bin_dir.map(|d| d.join(command)).filter(|p| p.is_file())
    {
        return candidate;
    }
    PathBuf::from(command)
}

/// Something that receives a topic's first sample.
trait FirstSample {
    fn arrived(&self, timeout: Duration) -> Result<bool, IpcError>;
}

impl<M: ms3l_ipc::Message> FirstSample for ms3l_ipc::Subscriber<M> {
    fn arrived(&self, timeout: Duration) -> Result<bool, IpcError> {
        Ok(self.wait(timeout)?.is_some())
    }
}

impl FirstSample for ms3l_ipc::ImageSubscriber {
    fn arrived(&self, timeout: Duration) -> Result<bool, IpcError> {
        Ok(self.wait(timeout)?.is_some())
    }
}

/// A subscriber on `topic`, created before the process starts so its first sample is not missed.
fn probe(ipc: &Ipc, topic: &str) -> Result<Box<dyn FirstSample>, IpcError> {
    use ms3l_schemas::*;
    let d = Delivery::LatestWins;
    for spec in topics::IMAGE_TOPICS {
        if topic == spec.name {
            return Ok(Box::new(ipc.image_subscriber(spec, d)?));
        }
    }
    macro_rules! probes {
        ($($ty:ident),+ $(,)?) => {
            $(if topic == <$ty as Message>::TOPIC.name {
                return Ok(Box::new(ipc.subscriber::<$ty>(d)?));
            })+
        };
    }
    ms3l_ipc::for_each_message_type!(probes);
    Err(IpcError::Refused {
        topic: topic.to_string(),
        op: "readiness probe",
        reason: "not a topic of this stack".into(),
    })
}

/// An event from a child's waiter thread.
struct Exited {
    index: usize,
    generation: u32,
    status: std::io::Result<ExitStatus>,
}

struct Running {
    pid: u32,
    generation: u32,
    restarts: u32,
    /// Still running (no `Exited` received for this generation).
    alive: bool,
    started: Instant,
    /// Its last beat on `health/heartbeat`.
    last_beat: Option<Instant>,
    /// When the supervisor killed this generation for silence, and how long it had been silent.
    killed_hung: Option<(Instant, Duration)>,
    /// When an earlier generation was killed for silence and this one has not beaten yet.
    recovering_since: Option<Instant>,
}

/// A started process whose ready topic has not had its first sample yet.
struct Starting {
    index: usize,
    topic: String,
    probe: Box<dyn FirstSample>,
    deadline: Instant,
}

/// What the supervisor does after a child's exit.
enum AfterExit {
    /// Nothing (an old generation, or an end the policy accepts).
    Nothing,
    /// Start it again at this instant, as restart number `restarts`.
    Restart { index: usize, at: Instant, restarts: u32 },
    /// The launch is over (a process with `ends_launch` succeeded).
    EndLaunch,
}

/// Copies a child's output line by line to our stream and its log, prefixed with its name.
fn pump(
    name: String,
    source: impl std::io::Read + Send + 'static,
    log: Option<std::fs::File>,
    to_stderr: bool,
) {
    std::thread::spawn(move || {
        let mut log = log;
        for line in BufReader::new(source).lines() {
            let Ok(line) = line else { break };
            let text = format!("[{name}] {line}\n");
            if to_stderr {
                let _ = std::io::stderr().write_all(text.as_bytes());
            } else {
                let _ = std::io::stdout().write_all(text.as_bytes());
            }
            if let Some(f) = log.as_mut() {
                let _ = f.write_all(line.as_bytes()).and_then(|()| f.write_all(b"\n"));
            }
        }
    });
}

/// A running launch.
pub struct Supervisor<'a> {
    file: &'a LaunchFile,
    options: LaunchOptions,
    running: Vec<Option<Running>>,
    events_tx: mpsc::Sender<Exited>,
    events: mpsc::Receiver<Exited>,
    /// Exits seen while waiting for another process to become ready, handled by `watch`.
    deferred: VecDeque<Exited>,
    /// `health/heartbeat`, subscribed before the first process starts.
    beats: Option<Subscriber<Heartbeat>>,
}

impl<'a> Supervisor<'a> {
    /// Prepares the run folder (the launch file as given, the prefix, `logs/`).
    pub fn new(
        file: &'a LaunchFile,
        text: &str,
        options: LaunchOptions,
    ) -> Result<Self, SupervisorError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| SupervisorError::Io { path, source }
        };
        let logs = options.run_dir.join("logs");
        std::fs::create_dir_all(&logs).map_err(io(&logs))?;
        let launch = options.run_dir.join("launch.toml");
        std::fs::write(&launch, text).map_err(io(&launch))?;
        let prefix = options.run_dir.join("prefix");
        std::fs::write(&prefix, format!("{}\n", options.ipc.prefix())).map_err(io(&prefix))?;
        let (events_tx, events) = mpsc::channel();
        let running = file.processes.iter().map(|_| None).collect();
        Ok(Self {
            file,
            options,
            running,
            events_tx,
            events,
            deferred: VecDeque::new(),
            beats: None,
        })
    }

    fn spawn(&mut self, index: usize, restarts: u32) -> Result<(), SupervisorError> {
        let spec: &ProcessSpec = &self.file.processes[index];
        let program = resolve_command(&spec.command, self.options.bin_dir.as_deref());
        let mut cmd = Command::new(&program);
        cmd.args(&spec.args)
            .envs(&spec.env)
            .env("MS3L_IPC_PREFIX", self.options.ipc.prefix())
            .env("MS3L_RUN_DIR", &self.options.run_dir)
            .env("MS3L_PRIORITY_CLASS", spec.priority.name())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // A watched background process starts at normal priority and goes idle at its first
        // beat (`check_heartbeats`): its start-up is not starved by a lasting load, its work is.
        if spec.priority == PriorityClass::Background && spec.heartbeat_ms.is_none() {
            // SAFETY: `enter_background` makes only system calls (no allocation, no locks), which
            // is what may run between fork and exec.
            unsafe {
                cmd.pre_exec(|| {
                    crate::priority::enter_background();
                    Ok(())
                });
            }
        }
        let mut child: Child = cmd.spawn().map_err(|source| SupervisorError::Spawn {
            name: spec.name.clone(),
            command: program.display().to_string(),
            source,
        })?;
        let log_path = self.options.run_dir.join("logs").join(format!("{}.log", spec.name));
        let log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).ok();
        if let Some(out) = child.stdout.take() {
            pump(spec.name.clone(), out, log.as_ref().and_then(|f| f.try_clone().ok()), false);
        }
        if let Some(err) = child.stderr.take() {
            pump(spec.name.clone(), err, log, true);
        }
        let previous = self.running[index].as_ref();
        let generation = previous.map_or(0, |r| r.generation + 1);
        let recovering_since =
            previous.and_then(|r| r.killed_hung.map(|(at, _)| at).or(r.recovering_since));
        let pid = child.id();
        let tx = self.events_tx.clone();
        std::thread::spawn(move || {
            let status = child.wait();
            let _ = tx.send(Exited { index, generation, status });
        });
        tracing::info!(process = %spec.name, pid, restarts, heartbeat_ms = spec.heartbeat_ms, "started");
        self.running[index] = Some(Running {
            pid,
            generation,
            restarts,
            alive: true,
            started: Instant::now(),
            last_beat: None,
            killed_hung: None,
            recovering_since,
        });
        Ok(())
    }

    /// Starts process `index`; when it has a ready topic, returns what waits for its first
    /// sample (subscribed before the process starts, so the sample cannot be missed).
    fn begin(&mut self, index: usize, ipc: &Ipc) -> Result<Option<Starting>, SupervisorError> {
        let spec = &self.file.processes[index];
        let name = spec.name.clone();
        let first_sample = match &spec.ready {
            Some(Ready::Topic(topic)) => Some((
                topic.clone(),
                probe(ipc, topic).map_err(|source| SupervisorError::Probe {
                    name: name.clone(),
                    topic: topic.clone(),
                    source,
                })?,
            )),
            None => None,
        };
        self.spawn(index, 0)?;
        Ok(first_sample.map(|(topic, probe)| Starting {
            index,
            topic,
            probe,
            deadline: Instant::now() + self.options.ready_timeout,
        }))
    }

    /// Waits until `done(ready)` holds, `ready[i]` turning true at process `i`'s first sample;
    /// the processes of `starting` that are not ready yet are watched meanwhile (one that dies or
    /// stays silent past the ready timeout fails the launch).
    fn await_ready(
        &mut self,
        starting: &mut Vec<Starting>,
        ready: &mut [bool],
        done: impl Fn(&[bool]) -> bool,
    ) -> Result<(), SupervisorError> {
        while !done(ready) {
            // Wake at least every 100 ms to see a child that died or a stop request.
            let slice = Duration::from_millis(100 / starting.len().max(1) as u64);
            let mut k = 0;
            while k < starting.len() {
                let s = &starting[k];
                let arrived = s.probe.arrived(slice).map_err(|source| SupervisorError::Probe {
                    name: self.file.processes[s.index].name.clone(),
                    topic: s.topic.clone(),
                    source,
                })?;
                if arrived {
                    let s = starting.swap_remove(k);
                    tracing::info!(process = %self.file.processes[s.index].name, topic = s.topic, "ready");
                    ready[s.index] = true;
                } else {
                    k += 1;
                }
            }
            while let Ok(ev) = self.events.try_recv() {
                if let Some(s) = starting.iter().find(|s| s.index == ev.index) {
                    let name = self.file.processes[s.index].name.clone();
                    self.mark_exited(&ev);
                    let status = ev.status.map_or_else(|e| e.to_string(), describe);
                    return Err(SupervisorError::DiedStarting { name, status });
                }
                // Another process ended meanwhile: `watch` applies its policy.
                self.deferred.push_back(ev);
            }
            self.check_heartbeats();
            if ms3l_ipc::shutdown::requested() {
                return Ok(());
            }
            if let Some(s) = starting.iter().find(|s| Instant::now() > s.deadline) {
                return Err(SupervisorError::NotReady {
                    name: self.file.processes[s.index].name.clone(),
                    seconds: self.options.ready_timeout.as_secs_f64(),
                    what: format!("no sample on {}", s.topic),
                });
            }
            if starting.is_empty() {
                // Nothing left to become ready: `done` cannot change any more.
                return Ok(());
            }
        }
        Ok(())
    }

    /// Starts every process in start order, each once the processes it starts `after` are ready
    /// (and no later: the others may still be starting), then waits until all are ready.
    fn start_all(&mut self, ipc: &Ipc) -> Result<(), SupervisorError> {
        let file = self.file;
        let names: std::collections::HashMap<&str, usize> =
            file.processes.iter().enumerate().map(|(i, p)| (p.name.as_str(), i)).collect();
        let mut ready = vec![false; file.processes.len()];
        let mut starting: Vec<Starting> = Vec::new();
        for &index in &file.start_order {
            let after: Vec<usize> = file.processes[index]
                .after
                .iter()
                .filter_map(|n| names.get(n.as_str()).copied())
                .collect();
            self.await_ready(&mut starting, &mut ready, |r| after.iter().all(|&a| r[a]))?;
            if ms3l_ipc::shutdown::requested() {
                return Ok(());
            }
            match self.begin(index, ipc)? {
                Some(s) => starting.push(s),
                None => ready[index] = true,
            }
        }
        self.await_ready(&mut starting, &mut ready, |_| false)
    }

    fn mark_exited(&mut self, ev: &Exited) {
        if let Some(r) = self.running[ev.index].as_mut()
            && r.generation == ev.generation
        {
            r.alive = false;
        }
    }

    /// Runs the launch until SIGINT/SIGTERM (`Ok`) or a failure (`Err`); the set is stopped either
    /// way and the prefix's iceoryx2 files are removed.
    pub fn run(mut self) -> Result<(), SupervisorError> {
        let ipc = Ipc::with_config("ms3l-launch", self.options.ipc.clone()).map_err(|source| {
            SupervisorError::Probe { name: "launch".into(), topic: String::new(), source }
        })?;
        // The launcher's node is the prefix's first: the files it made are closed to other users
        // before any child runs (the rest iceoryx2 creates owner-only).
        match self.options.ipc.restrict_to_owner() {
            Ok(n) => tracing::debug!(files = n, "iceoryx2 files made owner-only"),
            Err(e) => tracing::warn!(error = %e, "iceoryx2 files could not be made owner-only"),
        }
        let beats = ipc.subscriber::<Heartbeat>(Delivery::Buffered(8)).map_err(|source| {
            SupervisorError::Probe {
                name: "launch".into(),
                topic: topics::HEARTBEAT.name.into(),
                source,
            }
        })?;
        self.beats = Some(beats);
        let mut result = self.start_all(&ipc);
        if result.is_ok() {
            result = self.watch(&ipc);
        }
        self.stop_all();
        self.beats = None;
        drop(ipc);
        self.clean_ipc();
        result
    }

    /// Waits for exits and hangs and restarts per policy until a stop request or a final failure.
    fn watch(&mut self, ipc: &Ipc) -> Result<(), SupervisorError> {
        // Restarts waiting out their backoff, so the others stay watched meanwhile.
        let mut due: Vec<(usize, Instant, u32)> = Vec::new();
        while !ms3l_ipc::shutdown::requested() {
            let ev = self.deferred.pop_front().or_else(|| self.events.recv_timeout(TICK).ok());
            if let Some(ev) = ev {
                match self.after_exit(&ev, ipc)? {
                    AfterExit::Nothing => {}
                    AfterExit::EndLaunch => return Ok(()),
                    AfterExit::Restart { index, at, restarts } => due.push((index, at, restarts)),
                }
            }
            self.check_heartbeats();
            let now = Instant::now();
            while let Some(k) = due.iter().position(|&(_, at, _)| at <= now) {
                let (index, _, restarts) = due.swap_remove(k);
                if ms3l_ipc::shutdown::requested() {
                    break;
                }
                self.spawn(index, restarts)?;
            }
        }
        Ok(())
    }

    /// Applies the restart policy to an exit.
    fn after_exit(&mut self, ev: &Exited, ipc: &Ipc) -> Result<AfterExit, SupervisorError> {
        let Some(r) = self.running[ev.index].as_ref() else { return Ok(AfterExit::Nothing) };
        if r.generation != ev.generation {
            return Ok(AfterExit::Nothing);
        }
        let spec = &self.file.processes[ev.index];
        // A run of `stable_s` or more was a recovery: the count and backoff start over.
        let ran = r.started.elapsed();
        let restarts = if ran.as_secs_f64() >= spec.stable_s { 0 } else { r.restarts };
        let hung = r.killed_hung;
        self.mark_exited(ev);
        let name = spec.name.clone();
        let (ok, mut status) = match &ev.status {
            Ok(s) => (s.success(), describe(*s)),
            Err(e) => (false, e.to_string()),
        };
        if let Some((_, silent)) = hung {
            status = format!("killed as hung: no heartbeat for {} ms", silent.as_millis());
        }
        let ok = ok && hung.is_none();
        // What the dead child held in shared memory is reclaimed now, so a restarted one (or a
        // tool) can take its place in the services' publisher and subscriber slots.
        match ipc.cleanup_dead_nodes() {
            Ok(report) if report.cleaned > 0 => {
                tracing::debug!(process = %name, nodes = report.cleaned, "dead nodes cleaned")
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(process = %name, "cleaning dead nodes: {e}"),
        }
        if spec.ends_launch {
            if ok {
                tracing::info!(process = %name, "exited ({status}): the launch ends");
                return Ok(AfterExit::EndLaunch);
            }
            return Err(SupervisorError::Failed { name, status, restarts });
        }
        let again = match spec.restart {
            Restart::Never => false,
            Restart::OnFailure => !ok,
            Restart::Always => true,
        };
        if !again {
            if ok {
                tracing::info!(process = %name, "exited ({status})");
                return Ok(AfterExit::Nothing);
            }
            return Err(SupervisorError::Failed { name, status, restarts });
        }
        if restarts >= spec.max_restarts {
            return Err(SupervisorError::Failed { name, status, restarts });
        }
        let delay = Duration::from_millis(spec.backoff_ms.saturating_mul(1 << restarts.min(16)));
        tracing::warn!(process = %name, "{status}; restart {} in {delay:?}", restarts + 1);
        Ok(AfterExit::Restart {
            index: ev.index,
            at: Instant::now() + delay,
            restarts: restarts + 1,
        })
    }

    /// Takes the beats that arrived and kills each watched process silent past its timeout.
    fn check_heartbeats(&mut self) {
        let Some(beats) = self.beats.as_ref() else { return };
        let now = Instant::now();
        if let Err(e) = beats.drain_events() {
            tracing::warn!("health/heartbeat: {e}");
        }
        loop {
            match beats.receive() {
                Ok(Some((_, beat))) => {
                    let found = self.running.iter_mut().enumerate().find_map(|(i, r)| {
                        r.as_mut().filter(|r| r.alive && r.pid == beat.pid).map(|r| (i, r))
                    });
                    let Some((index, r)) = found else { continue };
                    let spec = &self.file.processes[index];
                    if r.last_beat.is_none() && spec.priority == PriorityClass::Background {
                        match crate::priority::move_to_background(r.pid) {
                            Ok(threads) => {
                                tracing::debug!(process = %spec.name, threads, "background from its first beat")
                            }
                            Err(e) => {
                                tracing::warn!(process = %spec.name, "cannot move it to the background: {e}")
                            }
                        }
                    }
                    r.last_beat = Some(now);
                    if let Some(since) = r.recovering_since.take() {
                        tracing::info!(
                            process = %self.file.processes[index].name,
                            "beating again {} ms after it was killed as hung",
                            now.duration_since(since).as_millis()
                        );
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("health/heartbeat: {e}");
                    break;
                }
            }
        }
        for (index, slot) in self.running.iter_mut().enumerate() {
            let spec = &self.file.processes[index];
            let (Some(r), Some(ms)) = (slot.as_mut(), spec.heartbeat_ms) else { continue };
            if !r.alive || r.killed_hung.is_some() {
                continue;
            }
            // Before its first beat a process is starting (its loop not reached yet): a slow
            // start is not a hang, it gets the start-up limit; from its first beat, the timeout.
            let silent = now.saturating_duration_since(r.last_beat.unwrap_or(r.started));
            if r.last_beat.is_some() {
                if silent <= Duration::from_millis(ms) {
                    continue;
                }
                tracing::warn!(
                    process = %spec.name,
                    pid = r.pid,
                    "no heartbeat for {} ms (timeout {ms} ms): hung; SIGKILL",
                    silent.as_millis()
                );
            } else {
                let startup =
                    spec.startup_ms.map_or(self.options.ready_timeout, Duration::from_millis);
                if silent <= startup {
                    continue;
                }
                tracing::warn!(
                    process = %spec.name,
                    pid = r.pid,
                    "no first heartbeat {} ms after its start (start-up limit {} ms): hung; SIGKILL",
                    silent.as_millis(),
                    startup.as_millis()
                );
            }
            let _ = kill(Pid::from_raw(r.pid as i32), Signal::SIGKILL);
            r.killed_hung = Some((now, silent));
        }
    }

    /// SIGTERM to every live child in reverse start order, each given `STOP_GRACE` before SIGKILL.
    fn stop_all(&mut self) {
        for ev in std::mem::take(&mut self.deferred) {
            self.mark_exited(&ev);
        }
        for &index in self.file.start_order.clone().iter().rev() {
            let Some(r) = self.running[index].as_ref() else { continue };
            if !r.alive {
                continue;
            }
            let (pid, generation) = (r.pid as i32, r.generation);
            let name = self.file.processes[index].name.clone();
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
            // A stopped (SIGSTOP) child handles its SIGTERM only once it runs again.
            let _ = kill(Pid::from_raw(pid), Signal::SIGCONT);
            let deadline = Instant::now() + STOP_GRACE;
            let mut stopped = false;
            while let Ok(ev) =
                self.events.recv_timeout(deadline.saturating_duration_since(Instant::now()))
            {
                self.mark_exited(&ev);
                if ev.index == index && ev.generation == generation {
                    stopped = true;
                    break;
                }
            }
            if !stopped {
                tracing::warn!(process = %name, "did not stop within {STOP_GRACE:?}: SIGKILL");
                let _ = kill(Pid::from_raw(pid), Signal::SIGKILL);
                let _ = self.events.recv_timeout(Duration::from_secs(2));
            }
            tracing::info!(process = %name, "stopped");
        }
    }

    /// Returns what dead children held and removes the prefix's files.
    fn clean_ipc(&self) {
        if let Ok(ipc) = Ipc::with_config("ms3l-launch-cleanup", self.options.ipc.clone()) {
            let _ = ipc.cleanup_dead_nodes();
        }
        match self.options.ipc.remove_leftover_files() {
            Ok(n) if n > 0 => tracing::debug!(files = n, "removed the launch's iceoryx2 files"),
            Ok(_) => {}
            Err(e) => tracing::warn!("removing the launch's iceoryx2 files: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CHILD_TEST: &str = "supervisor::tests::beating_child";
    const PLAN_ENV: &str = "MS3L_TEST_BEATER";

    /// Not a test of its own: the child the tests below launch (this test binary run again with
    /// `MS3L_TEST_BEATER=<start ms>,<beat ms>,<then>[,status]`). It joins the launch's domain as every ms3l
    /// process does, spends `start ms` before its loop, beats from its loop for `beat ms`, then
    /// exits 0 (`exit`) or stops beating while it stays alive (`hang`).
    #[test]
    fn beating_child() {
        let Ok(plan) = std::env::var(PLAN_ENV) else { return };
        let plan: Vec<&str> = plan.split(',').collect();
        let ms = |i: usize| Duration::from_millis(plan[i].parse().unwrap());
        let ipc = Ipc::new("beater").unwrap();
        let mut pulse = crate::heartbeat::Pulse::start(&ipc).unwrap();
        // A fourth field `status`: one `trainer/status` sample on reaching the loop, to be ready by.
        let status = (plan.get(3) == Some(&"status"))
            .then(|| ipc.publisher::<ms3l_schemas::TrainerStatus>().unwrap());
        println!("scheduling at start {:?}", crate::priority::current_thread());
        std::thread::sleep(ms(0));
        if let Some(p) = &status {
            p.publish_now(&bytemuck::Zeroable::zeroed()).unwrap();
        }
        let until = Instant::now() + ms(1);
        while Instant::now() < until {
            pulse.beat().unwrap();
            std::thread::sleep(Duration::from_millis(10));
        }
        println!("scheduling in the loop {:?}", crate::priority::current_thread());
        if plan[2] == "hang" {
            std::thread::sleep(Duration::from_secs(600));
        }
    }

    /// Launches one beater under `keys` (it ends the launch) and returns how the launch ended
    /// and how long it took.
    fn launch_beater(tag: &str, plan: &str, keys: &str) -> (Result<(), SupervisorError>, Duration) {
        let exe = std::env::current_exe().unwrap();
        let text = format!(
            "[launch]\nname = \"beater\"\n\n[[process]]\nname = \"beater\"\ncommand = {exe:?}\n\
             args = [\"--exact\", \"{CHILD_TEST}\", \"--nocapture\"]\nenv = {{ {PLAN_ENV} = \"{plan}\" }}\n\
             ends_launch = true\n{keys}\n",
            exe = exe.display().to_string()
        );
        let file = LaunchFile::parse(&text, "beater.toml").unwrap();
        let run_dir =
            std::env::temp_dir().join(format!("ms3l-supervisor-{tag}-{}", std::process::id()));
        let options = LaunchOptions {
            run_dir: run_dir.clone(),
            bin_dir: None,
            ipc: IpcConfig::unique(&format!("sup_{tag}")).unwrap(),
            ready_timeout: Duration::from_secs(30),
        };
        let started = Instant::now();
        let result = Supervisor::new(&file, &text, options).unwrap().run();
        let took = started.elapsed();
        let _ = std::fs::remove_dir_all(run_dir);
        (result, took)
    }

    #[test]
    fn a_process_waits_for_those_it_is_after_and_for_no_other() {
        // `slow` is ready at its first `trainer/status` sample, 1.5 s after its start. `free`
        // comes after it in the file but names nothing: it starts at once. `follower` starts
        // after `slow`: only once `slow` is ready. `slow` is a background process: at normal
        // priority while it starts up, idle from its first beat.
        let exe = std::env::current_exe().unwrap();
        let run_dir =
            std::env::temp_dir().join(format!("ms3l-supervisor-order-{}", std::process::id()));
        std::fs::create_dir_all(&run_dir).unwrap();
        let stamp = |name: &str| {
            format!(
                "[[process]]\nname = \"{name}\"\ncommand = \"sh\"\n\
                 args = [\"-c\", \"date +%s%N > {}; exec sleep 60\"]\n",
                run_dir.join(name).display()
            )
        };
        let text = format!(
            "[launch]\nname = \"order\"\n\n[[process]]\nname = \"slow\"\ncommand = {exe:?}\n\
             args = [\"--exact\", \"{CHILD_TEST}\", \"--nocapture\"]\n\
             env = {{ {PLAN_ENV} = \"1500,1500,exit,status\" }}\nready = {{ topic = \"trainer/status\" }}\n\
             priority = \"background\"\nheartbeat_ms = 1000\nends_launch = true\n\n{}\n{}after = [\"slow\"]\n",
            stamp("free"),
            stamp("follower"),
            exe = exe.display().to_string()
        );
        let file = LaunchFile::parse(&text, "order.toml").unwrap();
        let options = LaunchOptions {
            run_dir: run_dir.join("run"),
            bin_dir: None,
            ipc: IpcConfig::unique("sup_order").unwrap(),
            ready_timeout: Duration::from_secs(30),
        };
        let epoch_ns = || {
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos()
        };
        let started = epoch_ns();
        let result = Supervisor::new(&file, &text, options).unwrap().run();
        assert!(result.is_ok(), "{:?}", result.map_err(|e| e.to_string()));
        let at = |name: &str| {
            let ns: u128 =
                std::fs::read_to_string(run_dir.join(name)).unwrap().trim().parse().unwrap();
            Duration::from_nanos((ns - started) as u64)
        };
        let (free, follower) = (at("free"), at("follower"));
        let log = std::fs::read_to_string(run_dir.join("run/logs/slow.log")).unwrap();
        let _ = std::fs::remove_dir_all(&run_dir);
        assert!(log.contains("scheduling at start Other(0)"), "{log}");
        assert!(
            log.contains("scheduling in the loop Idle")
                || log.contains("scheduling in the loop Other(19)"),
            "{log}"
        );
        assert!(free < Duration::from_millis(1000), "free started {free:?} in");
        assert!(follower >= Duration::from_millis(1500), "follower started {follower:?} in");
    }

    #[test]
    fn a_slow_start_is_not_a_hang() {
        // 1.5 s from its start to its loop under a 300 ms heartbeat: starting, not hung.
        let (result, took) = launch_beater("slow", "1500,1000,exit", "heartbeat_ms = 300");
        assert!(result.is_ok(), "{:?}", result.map_err(|e| e.to_string()));
        assert!(took >= Duration::from_millis(2500), "{took:?}");
    }

    #[test]
    fn a_process_that_hangs_after_its_first_beat_is_killed_within_its_timeout() {
        let (result, took) = launch_beater("hang", "0,500,hang", "heartbeat_ms = 300");
        let Err(SupervisorError::Failed { status, .. }) = &result else {
            panic!("not killed: {:?} after {took:?}", result.map_err(|e| e.to_string()));
        };
        let silent: u64 = status
            .strip_prefix("killed as hung: no heartbeat for ")
            .and_then(|s| s.strip_suffix(" ms"))
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("{status}"));
        // Past its timeout, and found within a look of the supervisor's after it.
        assert!((300..=300 + 2 * TICK.as_millis() as u64).contains(&silent), "{status}");
        assert!(took < Duration::from_secs(30), "{took:?}");
    }

    #[test]
    fn a_process_that_never_reaches_its_loop_is_killed_after_its_start_up_limit() {
        let (result, took) =
            launch_beater("stuck", "600000,0,exit", "heartbeat_ms = 300\nstartup_ms = 1000");
        let Err(SupervisorError::Failed { status, .. }) = &result else {
            panic!("not killed: {:?} after {took:?}", result.map_err(|e| e.to_string()));
        };
        assert!(status.starts_with("killed as hung"), "{status}");
        assert!(took >= Duration::from_millis(1000) && took < Duration::from_secs(20), "{took:?}");
    }
}
