//! `ms3l launch` with real children: the simulator process, shell commands, SIGINT from outside.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn ms3l() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ms3l"));
    cmd.env_clear().env("PATH", "/usr/bin:/bin");
    cmd
}

use crate::common::{alive, ipc_files};

fn scratch(tag: &str) -> PathBuf {
    crate::common::scratch("launch", tag)
}

#[test]
fn a_launch_waits_for_readiness_stops_on_sigint_and_leaves_nothing() {
    let bin = Path::new(env!("CARGO_BIN_EXE_ms3l")).parent().unwrap().join("ms3l-sim");
    assert!(bin.is_file(), "{} missing: build the workspace's binaries first", bin.display());
    let dir = scratch("sigint");
    let prefix = format!("ms3l_test_launch_{}_", std::process::id());
    // The watcher must start only once the simulator's first frame is out: it prints its pid and
    // then waits; the launcher must stop both.
    let file = dir.join("sim.toml");
    std::fs::write(
        &file,
        r#"
[launch]
name = "test-sim"

[[process]]
name = "sim"
command = "ms3l-sim"
args = ["--realtime", "--drive", "expert", "--width", "64", "--height", "48"]
env = { RUST_LOG = "warn" }
ready = { topic = "camera/left" }

[[process]]
name = "watcher"
command = "sh"
args = ["-c", "echo pid $$; exec sleep 600"]
priority = "background"
after = ["sim"]
"#,
    )
    .unwrap();
    let run_dir = dir.join("run");
    let mut launcher = ms3l()
        .arg("launch")
        .arg(&file)
        .arg("--run-dir")
        .arg(&run_dir)
        .args(["--prefix", &prefix])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = BufReader::new(launcher.stdout.take().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in stdout.lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut lines = Vec::new();
    let watcher_pid = loop {
        let line = rx.recv_timeout(deadline.saturating_duration_since(Instant::now()));
        let line = line.unwrap_or_else(|_| panic!("no watcher output; got {lines:?}"));
        if let Some(pid) = line.strip_prefix("[watcher] pid ") {
            break pid.trim().parse::<i32>().unwrap();
        }
        lines.push(line);
    };
    assert!(lines[0].contains(&format!("MS3L_IPC_PREFIX={prefix}")), "{lines:?}");
    // The simulator publishes in the launch's domain: its files exist while it runs.
    assert!(!ipc_files(&prefix).is_empty(), "no iceoryx2 files of {prefix}");
    assert!(alive(watcher_pid));
    let _ = kill(Pid::from_raw(launcher.id() as i32), Signal::SIGINT);
    let status = launcher.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut launcher.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{status}: {stderr}");
    assert!(!alive(watcher_pid), "the watcher outlived the launch");
    assert_eq!(ipc_files(&prefix), Vec::<PathBuf>::new(), "iceoryx2 files left behind");
    // The run folder: the launch file as given, the prefix, a log per process.
    assert_eq!(std::fs::read_to_string(run_dir.join("prefix")).unwrap().trim(), prefix);
    assert!(std::fs::read_to_string(run_dir.join("launch.toml")).unwrap().contains("test-sim"));
    let watcher_log = std::fs::read_to_string(run_dir.join("logs/watcher.log")).unwrap();
    assert_eq!(watcher_log.trim(), format!("pid {watcher_pid}"));
    assert!(run_dir.join("logs/sim.log").is_file());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_failing_process_is_restarted_per_policy_then_fails_the_launch() {
    let dir = scratch("restart");
    let count = dir.join("runs.txt");
    let file = dir.join("flaky.toml");
    std::fs::write(
        &file,
        format!(
            r#"
[launch]
name = "flaky"

[[process]]
name = "flaky"
command = "sh"
args = ["-c", "echo run >> {}; exit 3"]
restart = "on-failure"
backoff_ms = 10
max_restarts = 2
"#,
            count.display()
        ),
    )
    .unwrap();
    let out = ms3l()
        .arg("launch")
        .arg(&file)
        .arg("--run-dir")
        .arg(dir.join("run"))
        .args(["--prefix", &format!("ms3l_test_flaky_{}_", std::process::id())])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("process \"flaky\" failed (exit 3) after 2 restart(s)"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&count).unwrap().lines().count(), 3, "1 run + 2 restarts");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_process_that_ran_stable_s_has_its_restart_count_start_over() {
    let dir = scratch("stable");
    let count = dir.join("runs.txt");
    let file = dir.join("stable.toml");
    // Fails after 300 ms each time; with max_restarts = 1 it would fail the launch at its second
    // failure, but each run outlasts stable_s, so every failure is a first one.
    std::fs::write(
        &file,
        format!(
            r#"
[launch]
name = "stable"

[[process]]
name = "flaky"
command = "sh"
args = ["-c", "echo run >> {}; sleep 0.3; exit 3"]
restart = "on-failure"
backoff_ms = 10
max_restarts = 1
stable_s = 0.2
"#,
            count.display()
        ),
    )
    .unwrap();
    let mut launcher = ms3l()
        .arg("launch")
        .arg(&file)
        .arg("--run-dir")
        .arg(dir.join("run"))
        .args(["--prefix", &format!("ms3l_test_stable_{}_", std::process::id())])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let runs = || std::fs::read_to_string(&count).map_or(0, |t| t.lines().count());
    let deadline = Instant::now() + Duration::from_secs(20);
    while runs() < 4 {
        assert!(launcher.try_wait().unwrap().is_none(), "the launch gave up after {} runs", runs());
        assert!(Instant::now() < deadline, "only {} runs", runs());
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = kill(Pid::from_raw(launcher.id() as i32), Signal::SIGINT);
    let status = launcher.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut launcher.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{status}: {stderr}");
    assert!(stderr.contains("exit 3; restart 1 in 10ms"), "{stderr}");
    assert!(!stderr.contains("restart 2 in"), "the count never grows: {stderr}");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn bad_launch_files_and_missing_binaries_get_one_clear_error() {
    let dir = scratch("bad");
    let run = |text: &str| {
        let file = dir.join("x.toml");
        std::fs::write(&file, text).unwrap();
        let out = ms3l()
            .arg("launch")
            .arg(&file)
            .arg("--run-dir")
            .arg(dir.join("run"))
            .args(["--prefix", &format!("ms3l_test_bad_{}_", std::process::id())])
            .output()
            .unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (code, err) = run(
        "[launch]\nname = \"x\"\n[[process]]\nname = \"a\"\ncommand = \"no-such-program-ms3l\"\n",
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("cannot start \"no-such-program-ms3l\"") && err.contains("No such file"),
        "{err}"
    );
    let (code, err) = run(
        "[launch]\nname = \"x\"\n[[process]]\nname = \"a\"\ncommand = \"sh\"\nrestart = \"maybe\"\n",
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("x.toml: line 6:") && err.contains("maybe"), "{err}");
    let (code, err) = run(
        "[launch]\nname = \"x\"\n[[process]]\nname = \"a\"\ncommand = \"sh\"\nargs = [\"-c\", \"exit 0\"]\n\
         ready = { topic = \"camera/left\" }\n",
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("process \"a\" exited before it was ready (exit 0)"), "{err}");
    let _ = std::fs::remove_dir_all(dir);
}

/// `/dev/shm` smaller than the set's topics need (a private 4 MiB tmpfs in a user and mount
/// namespace, as a container's small default would be): the launch is refused before any process
/// starts, with the numbers and the fix, instead of a publisher dying of SIGBUS later.
#[test]
fn a_launch_with_too_little_dev_shm_is_refused_before_anything_starts() {
    // The judgement itself is unit tested (`ms3l_runtime::shm`).
    if !crate::common::user_namespaces() {
        return;
    }
    let dir = scratch("small-shm");
    let file = dir.join("sim.toml");
    std::fs::write(
        &file,
        "[launch]\nname = \"test-small-shm\"\n\n[[process]]\nname = \"sim\"\n\
         command = \"ms3l-sim\"\nargs = [\"--realtime\", \"--width\", \"336\", \"--height\", \"188\"]\n\
         ready = { topic = \"camera/left\" }\n",
    )
    .unwrap();
    let script =
        "mount -t tmpfs -o size=4m tmpfs /dev/shm && exec \"$0\" launch \"$1\" --run-dir \"$2\"";
    let out = Command::new("unshare")
        .args(crate::common::UNSHARE)
        .args(["sh", "-c", script, env!("CARGO_BIN_EXE_ms3l")])
        .arg(&file)
        .arg(dir.join("run"))
        .env("PATH", "/usr/bin:/bin")
        .output()
        .unwrap();
    let (stdout, stderr) =
        (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(1), "{stdout}{stderr}");
    assert!(stderr.contains("not enough shared memory"), "{stderr}");
    assert!(stderr.contains("/dev/shm 4 MiB total"), "{stderr}");
    assert!(stderr.contains("--shm-size=1g"), "{stderr}");
    assert!(!stdout.contains("started") && !stderr.contains("started"), "{stdout}{stderr}");
}
