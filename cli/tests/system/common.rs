//! Helpers shared by the launch tests (each test file includes what it uses).

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ms3l_ipc::topics::Delivery;
use ms3l_ipc::{Ipc, IpcConfig};

/// A fresh folder for one test, under the system's temp folder.
pub fn scratch(kind: &str, tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ms3l-{kind}-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Files of `prefix` in /dev/shm and /tmp/iceoryx2 (iceoryx2's root).
pub fn ipc_files(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let path = e.path();
            if path.is_dir() {
                walk(&path, prefix, out);
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut out);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut out);
    out
}

/// `unshare` flags for a private user and mount namespace: a test mounts a small tmpfs there
/// (a small `/dev/shm`, a full disk) without root.
pub const UNSHARE: [&str; 3] = ["--user", "--map-root-user", "--mount"];

/// Whether this machine lets an unprivileged user make such a namespace; says why not. The
/// namespace is a property of the machine, not of ms3l: what the tests try in one is also
/// judged by unit tests.
pub fn user_namespaces() -> bool {
    let probe = Command::new("unshare").args(UNSHARE).arg("true").status();
    let ok = probe.as_ref().is_ok_and(|s| s.success());
    if !ok {
        eprintln!("skipped: unprivileged user namespaces are not available here ({probe:?})");
    }
    ok
}

/// Whether process `pid` exists.
pub fn alive(pid: i32) -> bool {
    kill(Pid::from_raw(pid), None).is_ok()
}

/// A launched set, stopped (SIGINT) when dropped.
pub struct Set {
    /// The launcher.
    pub child: Option<Child>,
    /// The set's iceoryx2 prefix.
    pub prefix: String,
    /// The test's folder (the run folder is `run/` in it).
    pub dir: PathBuf,
    /// (name, pid) of each started process, from the supervisor's log.
    pub pids: Arc<Mutex<Vec<(String, i32)>>>,
    log: Arc<Mutex<String>>,
}

impl Set {
    /// Launches `processes` (launch-file `[[process]]` tables) and waits until the recorder (or,
    /// without one, inference) has reported.
    pub fn launch(tag: &str, processes: &str) -> Self {
        let bin = Path::new(env!("CARGO_BIN_EXE_ms3l")).parent().unwrap().to_path_buf();
        assert!(bin.join("ms3l-inference").is_file(), "build the workspace's binaries first");
        let dir = scratch("pipeline", tag);
        let prefix = format!("ms3l_test_pipe_{tag}_{}_", std::process::id());
        let file = dir.join("set.toml");
        std::fs::write(&file, format!("[launch]\nname = \"test-{tag}\"\n\n{processes}")).unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_ms3l"))
            .env_clear()
            .env("PATH", "/usr/bin:/bin")
            .env("RUST_LOG", "info")
            .arg("launch")
            .arg(&file)
            .arg("--run-dir")
            .arg(dir.join("run"))
            .arg("--prefix")
            .arg(&prefix)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let pids = Arc::new(Mutex::new(Vec::new()));
        let log = Arc::new(Mutex::new(String::new()));
        for stream in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let (pids, log) = (pids.clone(), log.clone());
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    // The supervisor's "started process=NAME pid=N".
                    if let (Some(p), Some(n)) = (line.find("process="), line.find(" pid="))
                        && line.contains("started")
                    {
                        let name = line[p + 8..].split_whitespace().next().unwrap_or("");
                        let pid = line[n + 5..].split_whitespace().next().unwrap_or("");
                        if let Ok(pid) = pid.parse() {
                            pids.lock().unwrap().push((name.to_string(), pid));
                        }
                    }
                    let mut l = log.lock().unwrap();
                    l.push_str(&line);
                    l.push('\n');
                }
            });
        }
        Set { child: Some(child), prefix, dir, pids, log }
    }

    pub fn ipc(&self, name: &str) -> Ipc {
        Ipc::with_config(name, IpcConfig::with_prefix(&self.prefix).unwrap()).unwrap()
    }

    pub fn run_dir(&self) -> PathBuf {
        self.dir.join("run")
    }

    pub fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    pub fn pid(&self, name: &str) -> i32 {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some((_, pid)) = self.pids.lock().unwrap().iter().find(|(n, _)| n == name) {
                return *pid;
            }
            assert!(Instant::now() < deadline, "{name} never started:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Every pid `name` was started with so far, in order (restarts after the first).
    pub fn pids(&self, name: &str) -> Vec<i32> {
        self.pids.lock().unwrap().iter().filter(|(n, _)| n == name).map(|&(_, p)| p).collect()
    }

    /// Waits until a sample of `M` has been published (the set is up to that point).
    pub fn wait_for<M: ms3l_ipc::Message>(&self, ipc: &Ipc) {
        let sub = ipc.subscriber::<M>(Delivery::LatestWins).unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        while sub.wait(Duration::from_millis(200)).unwrap().is_none() {
            assert!(Instant::now() < deadline, "no {} sample:\n{}", M::TOPIC.name, self.log());
        }
    }

    /// SIGINT to the launcher; its exit status.
    pub fn stop(&mut self) -> ExitStatus {
        let mut child = self.child.take().unwrap();
        let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGINT);
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(status) = child.try_wait().unwrap() {
                return status;
            }
            if Instant::now() > deadline {
                child.kill().unwrap();
                panic!("the launcher did not stop:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Set {
    fn drop(&mut self) {
        if self.child.is_some() {
            let _ = self.stop();
        }
        let _ = IpcConfig::with_prefix(&self.prefix).map(|c| c.remove_leftover_files());
    }
}
