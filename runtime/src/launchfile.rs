//! The launch-file model: what `ms3l launch FILE` starts, with which arguments, environment and
//! priority class, how it is restarted, and what "ready" means before its dependants start. This
//! module parses and checks a file; it starts nothing.
//!
//! ```toml
//! [launch]
//! name = "sim"                 # the run folder is runs/<name>-<time>/
//! # prefix = "ms3l_sim_"       # iceoryx2 prefix; default: generated per launch
//!
//! [[process]]
//! name = "sim"
//! command = "ms3l-sim"         # next to the ms3l binary, else on PATH
//! args = ["--realtime", "--drive", "expert"]
//! env = { RUST_LOG = "info" }
//! priority = "realtime"        # realtime | normal | background
//! restart = "on-failure"       # never | on-failure | always
//! backoff_ms = 500             # first restart delay, doubled each time
//! max_restarts = 3             # restarts in a row; one that then runs `stable_s` starts over
//! stable_s = 60
//! ready = { topic = "camera/left" }   # its first sample; absent: ready once started
//! heartbeat_ms = 500           # silent this long after its first beat: hung, killed, restarted
//!                              # (default: its kind's, see `default_heartbeat_ms`; 0: not watched)
//! startup_ms = 20000           # longest from a (re)start to its first beat (default: the ready timeout)
//!
//! [[process]]
//! name = "inference"
//! command = "ms3l-inference"
//! after = ["sim"]              # starts once `sim` is ready
//! # ends_launch = true         # its exit ends the launch (with its status)
//! ```

use std::collections::BTreeMap;

use crate::priority::PriorityClass;

/// When a process that ended is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Never: its end is reported (and ends the launch when it failed).
    #[default]
    Never,
    /// After a non-zero exit or a signal.
    OnFailure,
    /// After any exit.
    Always,
}

/// What makes a process ready, so that the processes `after` it may start.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Ready {
    /// The first sample on this topic of the launch's domain. (A process-defined ready event is
    /// still to come, with the processes that need it.)
    Topic(String),
}

/// One process of a launch.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Unique within the file: `[a-z0-9_-]+`; prefixes the process's output.
    pub name: String,
    /// The program: a bare name is looked up next to the `ms3l` binary, then on `PATH`.
    pub command: String,
    /// Its arguments.
    #[serde(default)]
    pub args: Vec<String>,
    /// Variables added to the launcher's environment (`MS3L_IPC_PREFIX` is set by the launcher).
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Scheduling class of the whole process.
    #[serde(default)]
    pub priority: PriorityClass,
    /// Restart policy.
    #[serde(default)]
    pub restart: Restart,
    /// Delay before the first restart (ms), doubled for each further one.
    #[serde(default = "default_backoff_ms")]
    pub backoff_ms: u64,
    /// Restarts in a row allowed before the process counts as failed.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// A process that has run this long since its last (re)start counts as recovered: its
    /// restart count and backoff start over, so a robot that runs for hours is not given up on
    /// for faults hours apart.
    #[serde(default = "default_stable_s")]
    pub stable_s: f64,
    /// Liveness: the process beats on `health/heartbeat` (`ms3l_runtime::heartbeat`) from its
    /// main loop; silent this long (ms) after its first beat it counts as hung: SIGKILL, then its
    /// restart policy. Left out of the file, an ms3l process gets its kind's timeout
    /// ([`default_heartbeat_ms`]); `0` in the file turns liveness off. After parsing, `None`
    /// means not watched.
    #[serde(default)]
    pub heartbeat_ms: Option<u64>,
    /// The longest (ms) a watched process may take from its (re)start to its first beat: start-up
    /// (opening devices, loading networks, joining the domain) is not a hang. `None`: the launch's
    /// ready timeout.
    #[serde(default)]
    pub startup_ms: Option<u64>,
    /// Readiness; `None`: ready once started.
    #[serde(default)]
    pub ready: Option<Ready>,
    /// Processes that must be ready before this one starts.
    #[serde(default)]
    pub after: Vec<String>,
    /// When this process ends, the launch ends: the rest of the set is stopped and the launch
    /// exits with this process's status (an executor that runs a protocol to its end).
    #[serde(default)]
    pub ends_launch: bool,
    /// Left out unless `ms3l launch --with NAME` asks for it (the ROS 2 bridge, say). No process
    /// that always runs may start `after` one.
    #[serde(default)]
    pub optional: bool,
    /// An optional process that stands in for these when asked for: `--with fleet` with
    /// `replaces = ["trainer"]` runs the uplink that installs off-board models instead of the
    /// on-board trainer. Only an optional process may replace, and nothing may start after a
    /// process it replaces.
    #[serde(default)]
    pub replaces: Vec<String>,
}

fn default_backoff_ms() -> u64 {
    500
}

fn default_max_restarts() -> u32 {
    3
}

fn default_stable_s() -> f64 {
    60.0
}

/// The shortest heartbeat timeout a launch file may ask for: two beat periods, so one late wake-up
/// of a loaded machine is not a hang.
pub const MIN_HEARTBEAT_MS: u64 = 2 * ms3l_schemas::Heartbeat::PERIOD_MS;

/// The heartbeat timeout (ms) of a process whose launch entry has no `heartbeat_ms`, by its
/// command's file name: every ms3l process beats from its main loop, so none runs unwatched by
/// default (a hung base driver would leave the Create 2 driving its last speed). `None` for any
/// other command, which does not beat. The numbers: a driver's is a few of its loop's longest
/// waits; the base driver's is its stop promise (the wheels at zero within a second, with the
/// restart); the trainer's and the uplink's cover one long step of their work. The remote
/// trainer (`ms3l-trainer --remote`) joins no shared-memory domain and does not beat.
pub fn default_heartbeat_ms(command: &str, args: &[String]) -> Option<u64> {
    let name = std::path::Path::new(command).file_name()?.to_str()?;
    Some(match name {
        "ms3l-trainer" if args.iter().any(|a| a == "--remote") => return None,
        "ms3l-base" => 300,
        "ms3l-sim" | "ms3l-camera" | "ms3l-ultrasonic" | "ms3l-teleop" => 1000,
        "ms3l-visualizer" => 2000,
        "ms3l-inference" | "ms3l-recorder" | "ms3l-ros2" => 3000,
        "ms3l-trainer" | "ms3l-uplink" => 120_000,
        _ => return None,
    })
}

/// `[launch]`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchSection {
    /// Name of the launch (run folder, logs).
    pub name: String,
    /// iceoryx2 prefix; `None`: one is generated per launch.
    #[serde(default)]
    pub prefix: Option<String>,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LaunchToml {
    launch: LaunchSection,
    process: Vec<ProcessSpec>,
}

/// A parsed, checked launch file.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchFile {
    /// `[launch]`.
    pub launch: LaunchSection,
    /// The processes, in file order.
    pub processes: Vec<ProcessSpec>,
    /// Indices into `processes` in start order: every process after those it names in `after`,
    /// otherwise in file order. Stopping goes the other way.
    pub start_order: Vec<usize>,
}

/// A launch file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum LaunchFileError {
    /// The file could not be read.
    #[error("{path}: cannot read")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML of the launch file's shape, or a value out of range.
    #[error("{path}: line {line}: {why}")]
    Invalid {
        /// The file.
        path: String,
        /// 1-based line (0: the file as a whole).
        line: usize,
        /// What is wrong.
        why: String,
    },
}

/// 1-based line of byte `offset` in `text`.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// 1-based line where `[[process]]` number `index` (0-based) starts, for errors about it.
fn process_line(text: &str, index: usize) -> usize {
    text.match_indices("[[process]]").nth(index).map_or(0, |(at, _)| line_of(text, at))
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

impl LaunchFile {
    /// The largest images the set's image publishers publish: `ms3l-camera` its `--width`/
    /// `--height` (the height following the eye's aspect when only the width is given), else its
    /// `--mode`'s eye (VGA by default; the largest mode for one it does not know); `ms3l-sim` its
    /// `--width`/`--height` (672×376 by default). A publisher started through a wrapper
    /// (`nice ms3l-sim …`) counts too. Where no process publishes images: the smallest limits.
    pub fn image_limits(&self) -> ms3l_ipc::ImageLimits {
        use ms3l_schemas::limits::zed::Mode;
        let mut limits = ms3l_ipc::ImageLimits { width: 1, height: 1 };
        for p in &self.processes {
            let words: Vec<&str> = std::iter::once(p.command.as_str())
                .chain(p.args.iter().map(String::as_str))
                .collect();
            let name = |w: &str| {
                std::path::Path::new(w).file_name().and_then(|n| n.to_str()).map(String::from)
            };
            let Some(at) = words
                .iter()
                .position(|w| matches!(name(w).as_deref(), Some("ms3l-camera" | "ms3l-sim")))
            else {
                continue;
            };
            let camera = name(words[at]).as_deref() == Some("ms3l-camera");
            let args = &words[at + 1..];
            // `--flag value` or `--flag=value`.
            let value = |flag: &str| -> Option<&str> {
                args.iter().enumerate().find_map(|(i, a)| {
                    if *a == flag {
                        args.get(i + 1).copied()
                    } else {
                        a.strip_prefix(flag).and_then(|rest| rest.strip_prefix('='))
                    }
                })
            };
            let number = |flag: &str| value(flag).and_then(|v| v.parse::<u32>().ok());
            let eye = if camera {
                match value("--mode") {
                    None => Mode::Vga.size(),
                    Some(m) => m.parse::<Mode>().map_or(Mode::Hd2k.size(), |m| m.size()),
                }
            } else {
                (672, 376)
            };
            let (width, height) = match (number("--width"), number("--height")) {
                (Some(w), Some(h)) => (w, h),
                (Some(w), None) => {
                    (w, (u64::from(w) * u64::from(eye.1) / u64::from(eye.0).max(1)) as u32)
                }
                (None, Some(h)) => {
                    ((u64::from(h) * u64::from(eye.0) / u64::from(eye.1).max(1)) as u32, h)
                }
                (None, None) => eye,
            };
            limits = ms3l_ipc::ImageLimits {
                width: limits.width.max(width),
                height: limits.height.max(height),
            };
        }
        limits
    }

    /// Reads and checks a launch file.
    pub fn load(path: &std::path::Path) -> Result<Self, LaunchFileError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|source| LaunchFileError::Io { path: origin.clone(), source })?;
        Self::parse(&text, &origin)
    }

    /// Parses and checks `text`; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, LaunchFileError> {
        let invalid = |line: usize, why: String| LaunchFileError::Invalid {
            path: origin.to_string(),
            line,
            why,
        };
        let mut file: LaunchToml = toml::from_str(text).map_err(|e| {
            invalid(e.span().map_or(0, |s| line_of(text, s.start)), e.message().to_string())
        })?;
        if file.process.is_empty() {
            return Err(invalid(0, "no [[process]]".into()));
        }
        if !valid_name(&file.launch.name) {
            return Err(invalid(
                0,
                format!("launch.name {:?} is not [a-z0-9_-]+", file.launch.name),
            ));
        }
        let known_topics: Vec<&str> = ms3l_ipc::topics::IMAGE_TOPICS
            .iter()
            .map(|t| t.name)
            .chain(ms3l_ipc::topics::MESSAGE_TOPICS.iter().map(|(t, _)| t.name))
            .collect();
        let mut index: BTreeMap<&str, usize> = BTreeMap::new();
        for (i, p) in file.process.iter().enumerate() {
            let line = process_line(text, i);
            if !valid_name(&p.name) {
                return Err(invalid(line, format!("process name {:?} is not [a-z0-9_-]+", p.name)));
            }
            if index.insert(&p.name, i).is_some() {
                return Err(invalid(line, format!("a second process named {:?}", p.name)));
            }
            if p.command.trim().is_empty() {
                return Err(invalid(line, format!("process {:?} has no command", p.name)));
            }
            if let Some(Ready::Topic(topic)) = &p.ready
                && !known_topics.contains(&topic.as_str())
            {
                return Err(invalid(
                    line,
                    format!(
                        "process {:?} waits for topic {topic:?}, which is none of {}",
                        p.name,
                        known_topics.join(", ")
                    ),
                ));
            }
            if let Some(ms) = p.heartbeat_ms
                && ms != 0
                && ms < MIN_HEARTBEAT_MS
            {
                return Err(invalid(
                    line,
                    format!(
                        "process {:?}: heartbeat_ms = {ms} is under {MIN_HEARTBEAT_MS} (two beat periods; 0 turns liveness off)",
                        p.name
                    ),
                ));
            }
            if p.startup_ms.is_some() && p.heartbeat_ms == Some(0) {
                return Err(invalid(
                    line,
                    format!(
                        "process {:?}: startup_ms is set but heartbeat_ms = 0 turns liveness off",
                        p.name
                    ),
                ));
            }
            if !(p.stable_s.is_finite() && p.stable_s >= 0.0) {
                return Err(invalid(
                    line,
                    format!("process {:?}: stable_s = {} is not a duration", p.name, p.stable_s),
                ));
            }
            if p.env.contains_key("MS3L_IPC_PREFIX") {
                return Err(invalid(
                    line,
                    format!(
                        "process {:?} sets MS3L_IPC_PREFIX: set [launch] prefix instead",
                        p.name
                    ),
                ));
            }
        }
        for (i, p) in file.process.iter().enumerate() {
            for dep in &p.after {
                if !index.contains_key(dep.as_str()) {
                    return Err(invalid(
                        process_line(text, i),
                        format!(
                            "process {:?} starts after {dep:?}, which is not in the file",
                            p.name
                        ),
                    ));
                }
            }
        }
        for (i, p) in file.process.iter().enumerate() {
            if !p.replaces.is_empty() && !p.optional {
                return Err(invalid(
                    process_line(text, i),
                    format!("process {:?} replaces others but is not optional", p.name),
                ));
            }
            for r in &p.replaces {
                if !index.contains_key(r.as_str()) {
                    return Err(invalid(
                        process_line(text, i),
                        format!("process {:?} replaces {r:?}, which is not in the file", p.name),
                    ));
                }
                if let Some(q) = file.process.iter().find(|q| q.after.contains(r)) {
                    return Err(invalid(
                        process_line(text, i),
                        format!(
                            "process {:?} replaces {r:?}, but {:?} starts after it",
                            p.name, q.name
                        ),
                    ));
                }
            }
            if let Some(dep) = p.after.iter().find(|d| {
                !p.optional && index.get(d.as_str()).is_some_and(|&j| file.process[j].optional)
            }) {
                return Err(invalid(
                    process_line(text, i),
                    format!(
                        "process {:?} starts after {dep:?}, which is optional (it may not run)",
                        p.name
                    ),
                ));
            }
        }
        let start_order = start_order(&file.process, &index).map_err(|cycle| {
            let first = index.get(cycle[0].as_str()).copied().unwrap_or(0);
            invalid(
                process_line(text, first),
                format!("`after` forms a cycle: {}", cycle.join(" → ")),
            )
        })?;
        for p in &mut file.process {
            p.heartbeat_ms = match p.heartbeat_ms {
                Some(0) => None,
                Some(ms) => Some(ms),
                None => default_heartbeat_ms(&p.command, &p.args),
            };
        }
        Ok(LaunchFile { launch: file.launch, processes: file.process, start_order })
    }
}

impl LaunchFile {
    /// The optional processes, by name.
    pub fn optional(&self) -> Vec<&str> {
        self.processes.iter().filter(|p| p.optional).map(|p| p.name.as_str()).collect()
    }

    /// The set that runs: every process that is not optional, and the optional ones named in
    /// `with`. A name that is no optional process of the file is an error that lists them.
    pub fn with_optional(mut self, with: &[String]) -> Result<Self, LaunchFileError> {
        let optional = self.optional().join(", ");
        for name in with {
            if !self.processes.iter().any(|p| p.optional && &p.name == name) {
                return Err(LaunchFileError::Invalid {
                    path: self.launch.name.clone(),
                    line: 0,
                    why: format!(
                        "--with {name}: not an optional process of this launch file (optional: {})",
                        if optional.is_empty() { "none" } else { &optional }
                    ),
                });
            }
        }
        self.processes.retain(|p| !p.optional || with.contains(&p.name));
        let replaced: Vec<String> =
            self.processes.iter().flat_map(|p| p.replaces.iter().cloned()).collect();
        self.processes.retain(|p| !replaced.contains(&p.name));
        let index: BTreeMap<&str, usize> =
            self.processes.iter().enumerate().map(|(i, p)| (p.name.as_str(), i)).collect();
        // The file's order was acyclic and dropping processes cannot make a cycle.
        self.start_order = start_order(&self.processes, &index).unwrap_or_default();
        Ok(self)
    }
}

/// Kahn's algorithm, taking the earliest ready process in file order each time; a cycle comes back
/// as the names on it.
fn start_order(
    processes: &[ProcessSpec],
    index: &BTreeMap<&str, usize>,
) -> Result<Vec<usize>, Vec<String>> {
    let deps: Vec<Vec<usize>> = processes
        .iter()
        .map(|p| p.after.iter().filter_map(|d| index.get(d.as_str()).copied()).collect())
        .collect();
    let mut started = vec![false; processes.len()];
    let mut order = Vec::with_capacity(processes.len());
    while order.len() < processes.len() {
        let next =
            (0..processes.len()).find(|&i| !started[i] && deps[i].iter().all(|&d| started[d]));
        match next {
            Some(i) => {
                started[i] = true;
                order.push(i);
            }
            None => {
                // Walk unmet dependencies from any waiting process until one repeats.
                let mut at = (0..processes.len()).find(|&i| !started[i]).unwrap_or(0);
                let mut path: Vec<usize> = Vec::new();
                while !path.contains(&at) {
                    path.push(at);
                    at = deps[at].iter().copied().find(|&d| !started[d]).unwrap_or(at);
                }
                let from = path.iter().position(|&p| p == at).unwrap_or(0);
                let mut cycle: Vec<String> =
                    path[from..].iter().map(|&i| processes[i].name.clone()).collect();
                cycle.push(processes[at].name.clone());
                return Err(cycle);
            }
        }
    }
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optional_processes_run_only_when_asked_for() {
        let text = r#"
[launch]
name = "opt"
[[process]]
name = "sim"
command = "ms3l-sim"
[[process]]
name = "ros2"
command = "ms3l-ros2"
after = ["sim"]
optional = true
"#;
        let file = LaunchFile::parse(text, "opt.toml").unwrap();
        assert_eq!(file.optional(), ["ros2"]);
        let plain = file.clone().with_optional(&[]).unwrap();
        assert_eq!(plain.processes.len(), 1);
        assert_eq!(plain.start_order, [0]);
        let with = file.clone().with_optional(&["ros2".into()]).unwrap();
        assert_eq!(with.start_order, [0, 1]);
        let err = file.with_optional(&["sim".into()]).unwrap_err().to_string();
        assert!(err.contains("not an optional process") && err.contains("optional: ros2"), "{err}");
        let bad = text.replace("after = [\"sim\"]\noptional = true", "optional = true")
            + "[[process]]\nname = \"v\"\ncommand = \"x\"\nafter = [\"ros2\"]\n";
        let err = LaunchFile::parse(&bad, "bad.toml").unwrap_err().to_string();
        assert!(err.contains("which is optional"), "{err}");
        // An optional process that stands in for another: asked for, the other does not run.
        let fleet = "[launch]\nname = \"f\"\n\n[[process]]\nname = \"sim\"\ncommand = \"s\"\n\n[[process]]\nname = \"trainer\"\ncommand = \"t\"\nafter = [\"sim\"]\n\n[[process]]\nname = \"uplink\"\ncommand = \"u\"\nafter = [\"sim\"]\noptional = true\nreplaces = [\"trainer\"]\n";
        let file = LaunchFile::parse(fleet, "fleet.toml").unwrap();
        let names = |f: &LaunchFile| f.processes.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&file.clone().with_optional(&[]).unwrap()), ["sim", "trainer"]);
        let with = file.with_optional(&["uplink".into()]).unwrap();
        assert_eq!(
            (names(&with), with.start_order.clone()),
            (vec!["sim".into(), "uplink".into()], vec![0, 1])
        );
        let err = LaunchFile::parse(&fleet.replace("[\"trainer\"]", "[\"x\"]"), "f.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("not in the file"), "{err}");
        let err = LaunchFile::parse(&fleet.replace("[\"trainer\"]", "[\"sim\"]"), "f.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("starts after it"), "{err}");
    }

    const SIM: &str = r#"
[launch]
name = "sim"

[[process]]
name = "inference"
command = "ms3l-inference"
priority = "realtime"
after = ["sim"]

[[process]]
name = "sim"
command = "ms3l-sim"
args = ["--realtime", "--drive", "expert"]
env = { RUST_LOG = "info" }
restart = "on-failure"
ready = { topic = "camera/left" }

[[process]]
name = "trainer"
command = "ms3l-trainer"
priority = "background"
restart = "always"
backoff_ms = 100
max_restarts = 10
after = ["inference"]
"#;

    #[test]
    fn a_launch_file_parses_with_defaults_and_a_dependency_order() {
        let f = LaunchFile::parse(SIM, "sim.toml").unwrap();
        assert_eq!(f.launch.name, "sim");
        assert_eq!(f.launch.prefix, None);
        let names: Vec<&str> =
            f.start_order.iter().map(|&i| f.processes[i].name.as_str()).collect();
        assert_eq!(names, ["sim", "inference", "trainer"]);
        let sim = &f.processes[1];
        assert_eq!(sim.ready, Some(Ready::Topic("camera/left".into())));
        assert_eq!((sim.restart, sim.backoff_ms, sim.max_restarts), (Restart::OnFailure, 500, 3));
        assert_eq!(sim.env["RUST_LOG"], "info");
        assert_eq!(sim.priority, PriorityClass::Normal);
        assert_eq!(f.processes[0].priority, PriorityClass::Realtime);
        let trainer = &f.processes[2];
        assert_eq!(
            (trainer.priority, trainer.restart),
            (PriorityClass::Background, Restart::Always)
        );
        assert_eq!((trainer.backoff_ms, trainer.max_restarts), (100, 10));
        assert_eq!(sim.stable_s, 60.0);
        // Watched by default, each kind with its own timeout; start-up from the ready timeout.
        let beats: Vec<_> = f.processes.iter().map(|p| (p.heartbeat_ms, p.startup_ms)).collect();
        assert_eq!(beats, [(Some(3000), None), (Some(1000), None), (Some(120_000), None)]);
        let watched = SIM.replace(
            "max_restarts = 10",
            "max_restarts = 10\nheartbeat_ms = 30000\nstartup_ms = 90000",
        );
        let f = LaunchFile::parse(&watched, "sim.toml").unwrap();
        assert_eq!(
            (f.processes[2].heartbeat_ms, f.processes[2].startup_ms),
            (Some(30_000), Some(90_000))
        );
    }

    #[test]
    fn every_ms3l_process_is_watched_unless_heartbeat_ms_is_zero() {
        let one = |command: &str, extra: &str| {
            let text = format!(
                "[launch]\nname = \"x\"\n[[process]]\nname = \"p\"\ncommand = \"{command}\"\n{extra}"
            );
            LaunchFile::parse(&text, "x.toml").map(|f| f.processes[0].heartbeat_ms)
        };
        // A robot set written without the key: the base driver is still caught when it hangs.
        assert_eq!(one("ms3l-base", "").unwrap(), Some(300));
        assert_eq!(one("/opt/ms3l/bin/ms3l-base", "").unwrap(), Some(300), "by file name");
        for (command, ms) in [
            ("ms3l-camera", 1000),
            ("ms3l-ultrasonic", 1000),
            ("ms3l-teleop", 1000),
            ("ms3l-sim", 1000),
            ("ms3l-visualizer", 2000),
            ("ms3l-inference", 3000),
            ("ms3l-recorder", 3000),
            ("ms3l-ros2", 3000),
            ("ms3l-trainer", 120_000),
            ("ms3l-uplink", 120_000),
        ] {
            assert_eq!(one(command, "").unwrap(), Some(ms), "{command}");
        }
        assert_eq!(one("ms3l-base", "heartbeat_ms = 0").unwrap(), None, "0 turns it off");
        assert_eq!(one("ms3l-base", "heartbeat_ms = 500").unwrap(), Some(500));
        // Commands that do not beat are not watched unless asked.
        assert_eq!(one("sh", "").unwrap(), None);
        assert_eq!(one("ms3l", "").unwrap(), None);
        assert_eq!(one("ms3l-trainer", "args = [\"--remote\"]").unwrap(), None, "off board");
        assert_eq!(one("sh", "heartbeat_ms = 1000").unwrap(), Some(1000));
        let e = one("ms3l-base", "heartbeat_ms = 0\nstartup_ms = 100").unwrap_err().to_string();
        assert!(e.contains("line 3:") && e.contains("heartbeat_ms = 0 turns liveness off"), "{e}");
    }

    #[test]
    fn the_image_limits_are_the_largest_the_image_publishers_are_told() {
        let file = |processes: &str| {
            LaunchFile::parse(&format!("[launch]\nname = \"x\"\n{processes}"), "x.toml").unwrap()
        };
        let process = |name: &str, command: &str, args: &str| {
            format!("[[process]]\nname = \"{name}\"\ncommand = \"{command}\"\nargs = [{args}]\n")
        };
        let limits = |w, h| ms3l_ipc::ImageLimits { width: w, height: h };
        let sized = process("a", "ms3l-sim", r#""--width", "336", "--height", "188""#)
            + &process("b", "/opt/bin/ms3l-camera", r#""--width=640", "--height", "120""#)
            + &process("c", "ms3l-inference", r#""--width", "4000", "--height", "4000""#);
        assert_eq!(file(&sized).image_limits(), limits(640, 188));
        // Defaults: the camera's VGA eye, the simulator's 672×376; a mode; a width alone.
        assert_eq!(file(&process("a", "ms3l-camera", "")).image_limits(), limits(672, 376));
        assert_eq!(file(&process("a", "ms3l-sim", "")).image_limits(), limits(672, 376));
        let hd = process("a", "ms3l-camera", r#""--mode", "hd1080""#);
        assert_eq!(file(&hd).image_limits(), limits(1920, 1080));
        let wide = process("a", "ms3l-camera", r#""--mode", "hd720", "--width", "640""#);
        assert_eq!(file(&wide).image_limits(), limits(640, 360));
        let unknown = process("a", "ms3l-camera", r#""--mode", "huge""#);
        assert_eq!(file(&unknown).image_limits(), limits(2208, 1242));
        // Through a wrapper.
        let nice =
            process("a", "nice", r#""-n", "5", "ms3l-sim", "--width", "96", "--height", "72""#);
        assert_eq!(file(&nice).image_limits(), limits(96, 72));
        assert_eq!(file(&process("a", "sh", "")).image_limits(), limits(1, 1));
    }

    #[test]
    fn without_dependencies_the_file_order_is_the_start_order() {
        let text = "[launch]\nname = \"x\"\n[[process]]\nname = \"b\"\ncommand = \"b\"\n\
                    [[process]]\nname = \"a\"\ncommand = \"a\"\n";
        let f = LaunchFile::parse(text, "x.toml").unwrap();
        assert_eq!(f.start_order, [0, 1]);
        assert_eq!(f.processes[1].ready, None);
        let e = LaunchFile::parse(
            &text.replace("command = \"a\"", "command = \"a\"\nready = { event = \"up\" }"),
            "x.toml",
        );
        assert!(
            e.unwrap_err().to_string().contains("event"),
            "an unsupported readiness is refused"
        );
    }

    fn error(text: &str) -> String {
        LaunchFile::parse(text, "bad.toml").unwrap_err().to_string()
    }

    #[test]
    fn each_mistake_is_named_with_its_line() {
        let typo = SIM.replace("restart = \"on-failure\"", "restart = \"sometimes\"");
        let line = SIM.lines().position(|l| l.starts_with("restart = \"on-failure\"")).unwrap() + 1;
        let e = error(&typo);
        assert!(
            e.starts_with(&format!("bad.toml: line {line}: ")) && e.contains("sometimes"),
            "{e}"
        );
        let e = error(&SIM.replace("priority = \"background\"", "nice = 19"));
        assert!(e.contains("nice"), "{e}");
        // Errors about one process name the line of its [[process]] (the second starts on line 11).
        assert_eq!(SIM.lines().nth(10), Some("[[process]]"));
        let e = error(&SIM.replace("\"camera/left\"", "\"camera/right\""));
        assert!(
            e.contains("line 11:") && e.contains("camera/right") && e.contains("camera/depth"),
            "{e}"
        );
        let e = error(&SIM.replace("after = [\"sim\"]", "after = [\"simulator\"]"));
        assert!(
            e.contains("line 5:") && e.contains("\"simulator\", which is not in the file"),
            "{e}"
        );
        let e = error(&SIM.replace("name = \"trainer\"", "name = \"sim\""));
        assert!(e.contains("a second process named \"sim\""), "{e}");
        let e = error(&SIM.replace("name = \"trainer\"", "name = \"Trainer\""));
        assert!(e.contains("not [a-z0-9_-]+"), "{e}");
        let e = error(
            &SIM.replace("env = { RUST_LOG = \"info\" }", "env = { MS3L_IPC_PREFIX = \"x_\" }"),
        );
        assert!(e.contains("[launch] prefix"), "{e}");
        let e = error(&SIM.replace("max_restarts = 10", "max_restarts = 10\nheartbeat_ms = 150"));
        assert!(e.contains("line 19:") && e.contains("heartbeat_ms = 150 is under 200"), "{e}");
        let e = error(&SIM.replace("max_restarts = 10", "max_restarts = 10\nstable_s = -1"));
        assert!(e.contains("stable_s = -1 is not a duration"), "{e}");
        assert!(error("process = []\n[launch]\nname = \"x\"\n").contains("no [[process]]"));
        assert!(error("[launch]\nname = \"x\"\n").contains("process"));
    }

    #[test]
    fn a_dependency_cycle_is_named() {
        let cyclic =
            SIM.replace("command = \"ms3l-sim\"", "command = \"ms3l-sim\"\nafter = [\"trainer\"]");
        let e = error(&cyclic);
        assert!(e.contains("cycle"), "{e}");
        for name in ["sim", "inference", "trainer"] {
            assert!(e.contains(name), "{e}");
        }
        let own = SIM.replace("after = [\"sim\"]", "after = [\"inference\"]");
        assert!(error(&own).contains("inference → inference"));
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            /// A launch file with any one byte changed, cut short, or grown by any text is read
            /// or refused with an error naming the file and a line it has: never a panic.
            #[test]
            fn a_damaged_launch_file_is_read_or_refused_naming_its_line(
                at in 0usize..1000,
                byte in any::<u8>(),
                cut in 0usize..1000,
                tail in ".{0,40}",
            ) {
                let mut bytes = SIM.as_bytes().to_vec();
                let at = at % bytes.len();
                bytes[at] = byte;
                bytes.truncate(bytes.len() - cut % bytes.len());
                let mut text = String::from_utf8_lossy(&bytes).into_owned();
                text.push_str(&tail);
                let lines = text.lines().count().max(1);
                if let Err(e) = LaunchFile::parse(&text, "bad.toml") {
                    let e = e.to_string();
                    let line: usize = e
                        .strip_prefix("bad.toml: line ")
                        .and_then(|r| r.split(':').next())
                        .and_then(|n| n.parse().ok())
                        .unwrap_or_else(|| panic!("no line in {e:?}"));
                    prop_assert!(line <= lines + 1, "line {} of {}: {}", line, lines, e);
                }
            }
        }
    }
}
