//! Helpers for ms3l's multi-process tests: an isolated iceoryx2 domain per test and a peer process
//! (`ms3l-test-peer`) that plays the other side.

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

pub mod fleet;
pub mod layout;

use anyhow::{Context, Result, anyhow, bail};
use ms3l_ipc::IpcConfig;
use ms3l_ipc::topics::{self, TopicSpec};

/// Echo service of each topic: the peer republishes what it receives on `T` under `echo/T`.
pub fn echo_topic(spec: TopicSpec) -> TopicSpec {
    let name = match spec.name {
        "camera/left" => "echo/camera/left",
        "camera/depth" => "echo/camera/depth",
        "ultrasonic/ranges" => "echo/ultrasonic/ranges",
        "base/state" => "echo/base/state",
        "base/cmd" => "echo/base/cmd",
        "teleop/cmd" => "echo/teleop/cmd",
        "policy/decision" => "echo/policy/decision",
        "policy/model" => "echo/policy/model",
        "trainer/status" => "echo/trainer/status",
        "sim/truth" => "echo/sim/truth",
        "run/control" => "echo/run/control",
        "recorder/status" => "echo/recorder/status",
        other => panic!("no echo topic for {other}"),
    };
    spec.renamed(name)
}

/// Every topic of the pipeline, for tests that must cover all of them.
pub fn all_topics() -> Vec<TopicSpec> {
    let mut v: Vec<TopicSpec> = topics::IMAGE_TOPICS.to_vec();
    v.extend(topics::MESSAGE_TOPICS.iter().map(|(t, _)| *t));
    v
}

/// A running `ms3l-test-peer`. It reports on stdout, one line per event; closing its stdin asks it
/// to exit; dropping the handle kills it.
pub struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<String>,
}

impl Peer {
    /// Starts the peer executable `exe` (integration tests pass
    /// `env!("CARGO_BIN_EXE_ms3l-test-peer")`) in `role` inside `domain` (passed as
    /// `MS3L_IPC_PREFIX`, the way every ms3l process gets it) and waits for it to print `ready`.
    pub fn spawn(exe: &str, role: &str, domain: &IpcConfig, args: &[&str]) -> Result<Self> {
        Self::spawn_with_env(exe, role, domain, args, &[])
    }

    /// [`Peer::spawn`] with extra environment variables for the peer.
    pub fn spawn_with_env(
        exe: &str,
        role: &str,
        domain: &IpcConfig,
        args: &[&str],
        env: &[(&str, &str)],
    ) -> Result<Self> {
        let mut cmd = Command::new(exe);
        cmd.arg(role)
            .args(args)
            .env(ms3l_ipc::config::PREFIX_ENV, domain.prefix())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().context("spawn ms3l-test-peer")?;
        let stdout: ChildStdout = child.stdout.take().context("peer stdout")?;
        let stdin = child.stdin.take();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut peer = Self { child, stdin, lines };
        peer.expect_line("ready", Duration::from_secs(20))?;
        Ok(peer)
    }

    /// Waits for a line starting with `prefix`; returns the rest of it.
    pub fn expect_line(&mut self, prefix: &str, timeout: Duration) -> Result<String> {
        loop {
            match self.lines.recv_timeout(timeout) {
                Ok(line) => {
                    if let Some(rest) = line.strip_prefix(prefix) {
                        return Ok(rest.trim().to_string());
                    }
                }
                Err(_) => {
                    let status = self.child.try_wait().ok().flatten();
                    bail!(
                        "peer did not print {prefix:?} within {timeout:?} (exit status {status:?})"
                    );
                }
            }
        }
    }

    /// The peer's process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// SIGKILL, then reap it, so it is dead (not a zombie) when this returns.
    pub fn kill_hard(mut self) -> Result<()> {
        kill(Pid::from_raw(self.pid()), Signal::SIGKILL).map_err(|e| anyhow!("kill: {e}"))?;
        self.child.wait().context("reap killed peer")?;
        Ok(())
    }

    /// Closes stdin (the peer exits cleanly) and checks its exit status.
    pub fn finish(mut self) -> Result<()> {
        if let Some(mut stdin) = self.stdin.take() {
            let _ = stdin.write_all(b"\n");
        }
        let status = self.child.wait().context("wait for peer")?;
        if !status.success() {
            bail!("peer exited with {status}");
        }
        Ok(())
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
