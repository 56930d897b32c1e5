//! `ms3l doctor`: checks what the pipeline needs from the machine and prints a fix for each problem.

use std::path::PathBuf;

use ms3l_ipc::topics::ImageLimits;
use ms3l_ipc::{Ipc, IpcConfig};
use ms3l_runtime::shm::{ShmRoom, Verdict};
use nix::unistd::{AccessFlags, access};

/// How a check came out, in increasing order of trouble.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Nothing to do.
    Ok,
    /// Works, with a risk worth fixing.
    Warn,
    /// The pipeline would fail at run time.
    Fail,
}

/// One line of the doctor's report.
#[derive(Debug, Clone)]
pub struct Check {
    /// What was checked ("shared memory", "serial ports", …).
    pub name: &'static str,
    /// How it came out.
    pub level: Level,
    /// What was found.
    pub detail: String,
    /// What to do about it (empty when all is well).
    pub fix: String,
}

impl Check {
    fn ok(name: &'static str, detail: impl Into<String>) -> Self {
        Self { name, level: Level::Ok, detail: detail.into(), fix: String::new() }
    }
    fn warn(name: &'static str, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self { name, level: Level::Warn, detail: detail.into(), fix: fix.into() }
    }
    fn fail(name: &'static str, detail: impl Into<String>, fix: impl Into<String>) -> Self {
        Self { name, level: Level::Fail, detail: detail.into(), fix: fix.into() }
    }
}

/// Judges `/dev/shm` against what the topics need (`ms3l_runtime::shm`, which the launcher also
/// checks before it starts a set). Below the need is a failure (SIGBUS at run time); less than
/// twice the need is a warning (a restart overlapping with cleanup needs a second set).
pub fn judge_shm(room: ShmRoom) -> Check {
    match room.verdict() {
        Verdict::TooLittle => Check::fail("shared memory", room.detail(), room.fix()),
        Verdict::Tight => Check::warn("shared memory", room.detail(), room.fix()),
        Verdict::Enough => Check::ok("shared memory", room.detail()),
    }
}

/// The size and free space of `/dev/shm` against what the topics need at these image limits.
pub fn check_shm(limits: ImageLimits) -> Check {
    match ms3l_runtime::shm::room(limits) {
        Ok(room) => judge_shm(room),
        Err(e) => Check::fail(
            "shared memory",
            format!("/dev/shm: {e}"),
            "mount a tmpfs on /dev/shm: sudo mount -t tmpfs -o size=2G tmpfs /dev/shm",
        ),
    }
}

/// A node and a topic in a throw-away domain: shared memory and `/tmp/iceoryx2` are usable.
pub fn check_iceoryx2() -> Check {
    let run = || -> Result<(), ms3l_ipc::IpcError> {
        let config = IpcConfig::unique("ms3l_doctor")?;
        {
            let ipc = Ipc::with_config("doctor", config.clone())?;
            let publisher = ipc.publisher::<ms3l_schemas::BaseCmd>()?;
            let subscriber =
                ipc.subscriber::<ms3l_schemas::BaseCmd>(ms3l_ipc::Delivery::LatestWins)?;
            publisher.publish_now(&ms3l_schemas::BaseCmd::default())?;
            subscriber.wait(std::time::Duration::from_secs(1))?.ok_or_else(|| {
                ms3l_ipc::IpcError::Io {
                    context: "no sample came back".into(),
                    source: std::io::ErrorKind::TimedOut.into(),
                }
            })?;
        }
        let _ = config.remove_leftover_files();
        Ok(())
    };
    match run() {
        Ok(()) => Check::ok("iceoryx2", "publish/subscribe through shared memory works"),
        // `{:#}` prints the whole chain: the iceoryx2 error is the source of ours.
        Err(e) => Check::fail(
            "iceoryx2",
            format!("{:#}", anyhow::Error::from(e)),
            "check that /dev/shm and /tmp/iceoryx2 are writable by this user, and under systemd set RemoveIPC=no",
        ),
    }
}

/// Library folder `ms3l` was linked against (its RUNPATH).
pub fn check_libtorch() -> Vec<Check> {
    let dir = ms3l_learn::device::libtorch_dir().unwrap_or("<unknown>");
    let result = std::panic::catch_unwind(|| {
        let t = tch::Tensor::ones([4, 4], (tch::Kind::Float, tch::Device::Cpu));
        t.matmul(&t).sum(tch::Kind::Float).double_value(&[])
    });
    let mut checks = vec![match result {
        Ok(v) if (v - 64.0).abs() < 1e-6 => Check::ok(
            "libtorch",
            format!("loads from {dir}; {} CPU threads", tch::get_num_threads()),
        ),
        Ok(v) => Check::fail(
            "libtorch",
            format!("4×4 ones matmul summed to {v}, not 64"),
            "reinstall: rm -rf .venv && make",
        ),
        Err(_) => Check::fail(
            "libtorch",
            format!("a tensor operation panicked (libtorch from {dir})"),
            "reinstall: rm -rf .venv && make",
        ),
    }];
    checks.push(check_cuda());
    checks
}

/// CUDA support lives in `libtorch_cuda.so`, which is only mapped when asked for, so CPU-only runs
/// don't pay for loading the CUDA libraries.
fn check_cuda() -> Check {
    match ms3l_learn::device::load_cuda() {
        Ok(false) => {
            Check::ok("cuda", "this libtorch is CPU-only; training and inference run on the CPU")
        }
        Ok(true) if tch::Cuda::is_available() => Check::ok(
            "cuda",
            format!(
                "{} device(s), cuDNN {}",
                tch::Cuda::device_count(),
                tch::Cuda::cudnn_is_available()
            ),
        ),
        Ok(true) => {
            Check::ok("cuda", "no CUDA device visible; training and inference run on the CPU")
        }
        Err(e) => Check::warn(
            "cuda",
            format!("libtorch_cuda.so did not load: {e}"),
            "reinstall: rm -rf .venv && make",
        ),
    }
}

/// The OpenCV library the drivers link, by its version string.
pub fn check_opencv() -> Check {
    match opencv::core::get_version_string() {
        Ok(v) => {
            let major: u32 = v.split('.').next().and_then(|m| m.parse().ok()).unwrap_or(0);
            if major >= 4 {
                Check::ok("opencv", format!("OpenCV {v}"))
            } else {
                Check::fail(
                    "opencv",
                    format!("OpenCV {v} is older than 4"),
                    "sudo apt-get install libopencv-dev (4.x)",
                )
            }
        }
        Err(e) => Check::fail("opencv", e.to_string(), "sudo apt-get install libopencv-dev"),
    }
}

/// Serial devices a robot would use: the Create 2 cable and the sonar board.
pub fn serial_candidates() -> Vec<PathBuf> {
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir("/dev") {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("ttyUSB") || name.starts_with("ttyACM") {
                found.push(e.path());
            }
        }
    }
    found.sort();
    found
}

/// Read and write access to each attached serial port (the base and the ultrasonic board).
pub fn check_serial_ports(ports: &[PathBuf]) -> Check {
    if ports.is_empty() {
        return Check::ok("serial ports", "none attached (fine for simulation)");
    }
    let mut denied = Vec::new();
    for p in ports {
        if access(p.as_path(), AccessFlags::R_OK | AccessFlags::W_OK).is_err() {
            denied.push(p.display().to_string());
        }
    }
    let list = ports.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ");
    if denied.is_empty() {
        Check::ok("serial ports", format!("read/write: {list}"))
    } else {
        Check::fail(
            "serial ports",
            format!("no read/write access to {}", denied.join(", ")),
            "sudo usermod -aG dialout $USER, then log in again",
        )
    }
}

/// Whether SCHED_FIFO is permitted (tried on a scratch thread by `ms3l_runtime::priority`).
pub fn check_realtime() -> Check {
    let limit = ms3l_runtime::priority::rtprio_limit();
    if ms3l_runtime::priority::fifo_permitted() {
        Check::ok("real-time priority", format!("SCHED_FIFO permitted (RLIMIT_RTPRIO {limit})"))
    } else {
        Check::warn(
            "real-time priority",
            format!(
                "SCHED_FIFO not permitted (RLIMIT_RTPRIO {limit}); inference and drivers fall back to normal priority"
            ),
            "add '@realtime - rtprio 99' and '@realtime - memlock unlimited' to /etc/security/limits.conf and \
             join the group (sudo groupadd -f realtime && sudo usermod -aG realtime $USER), or grant CAP_SYS_NICE; \
             in Docker: --cap-add=sys_nice --ulimit rtprio=99",
        )
    }
}

/// All checks, in the order printed.
pub fn run_all(limits: ImageLimits) -> Vec<Check> {
    let mut checks = vec![check_shm(limits), check_iceoryx2()];
    checks.extend(check_libtorch());
    checks.push(check_opencv());
    checks.push(check_serial_ports(&serial_candidates()));
    checks.push(check_realtime());
    checks
}

/// The report: one line per check, with its fix under it.
pub fn render(checks: &[Check]) -> String {
    let mut out = String::new();
    for c in checks {
        let mark = match c.level {
            Level::Ok => "ok  ",
            Level::Warn => "WARN",
            Level::Fail => "FAIL",
        };
        out.push_str(&format!("[{mark}] {:<19} {}\n", c.name, c.detail));
        if !c.fix.is_empty() {
            out.push_str(&format!("       {:<19} fix: {}\n", "", c.fix));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIB: u64 = 1 << 20;

    #[test]
    fn shm_judgement() {
        let room = |available| ShmRoom { total: available, available, need: 200 * MIB };
        assert_eq!(judge_shm(room(1000 * MIB)).level, Level::Ok);
        assert_eq!(judge_shm(room(300 * MIB)).level, Level::Warn);
        let fail = judge_shm(room(64 * MIB));
        assert_eq!(fail.level, Level::Fail);
        assert!(fail.fix.contains("size=1G"), "{}", fail.fix);
        assert!(fail.detail.contains("64 MiB total"), "{}", fail.detail);
    }

    #[test]
    fn serial_permission_check() {
        assert_eq!(check_serial_ports(&[]).level, Level::Ok);
        // A writable file stands in for a device node: access() is all the check looks at.
        let dir = std::env::temp_dir().join(format!("ms3l-doctor-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let port = dir.join("ttyUSB0");
        std::fs::write(&port, b"").unwrap();
        assert_eq!(check_serial_ports(std::slice::from_ref(&port)).level, Level::Ok);
        let missing = dir.join("ttyUSB9");
        let c = check_serial_ports(&[missing]);
        assert_eq!(c.level, Level::Fail);
        assert!(c.fix.contains("dialout"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn render_prints_fixes() {
        let text = render(&[Check::ok("a", "fine"), Check::fail("b", "broken", "do x")]);
        assert!(text.contains("[ok  ] a"));
        assert!(text.contains("[FAIL] b"));
        assert!(text.contains("fix: do x"));
    }
}
