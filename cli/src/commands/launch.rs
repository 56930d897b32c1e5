//! `ms3l launch FILE`: starts a launch file's process set and supervises it until SIGINT/SIGTERM.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use ms3l_ipc::IpcConfig;
use ms3l_runtime::launchfile::LaunchFile;
use ms3l_runtime::shm::Verdict;
use ms3l_runtime::supervisor::{LaunchOptions, Supervisor};

/// Starts, supervises and stops a set of processes described by a launch file.
#[derive(clap::Args)]
pub struct Args {
    /// The launch file (TOML; see `ms3l_runtime::launchfile`).
    pub file: PathBuf,
    /// Run folder (default: runs/<name>-<unix seconds>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// iceoryx2 prefix (default: the file's `[launch] prefix`, else ms3l_<name>_<pid>_).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Seconds a process may take to become ready.
    #[arg(long, default_value_t = 30.0)]
    pub ready_timeout: f64,
    /// Start even when /dev/shm looks too small for the set's topics (the need is estimated from
    /// the image publishers' arguments; a publisher may then die of SIGBUS under load).
    #[arg(long)]
    pub skip_shm_check: bool,
    /// Also start these optional processes of the file (`optional = true`), e.g. `--with ros2`.
    #[arg(long, value_delimiter = ',')]
    pub with: Vec<String>,
}

/// Runs `ms3l launch`: exit 0 after a requested stop, 1 when a process failed.
pub fn run(args: Args) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("reading {}", args.file.display()))?;
    let file =
        LaunchFile::parse(&text, &args.file.display().to_string())?.with_optional(&args.with)?;
    let name = &file.launch.name;
    let prefix = match args.prefix.clone().or_else(|| file.launch.prefix.clone()) {
        Some(p) => p,
        None => format!("ms3l_{}_{}_", name.replace('-', "_"), std::process::id()),
    };
    let ipc = IpcConfig::with_prefix(&prefix)?;
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        PathBuf::from("runs").join(format!("{name}-{secs}"))
    });
    // Too little /dev/shm does not fail when a segment is made, only at its first write (SIGBUS,
    // minutes into the run): refuse before anything starts.
    let room = ms3l_runtime::shm::room(file.image_limits())
        .context("measuring /dev/shm (iceoryx2's shared memory)")?;
    match room.verdict() {
        Verdict::TooLittle if args.skip_shm_check => tracing::warn!(
            detail = room.detail(),
            "not enough shared memory, starting anyway (--skip-shm-check)"
        ),
        Verdict::TooLittle => {
            eprintln!(
                "error: launch {name}: not enough shared memory: {}\n  fix: {} \
                 (or --skip-shm-check to start anyway)",
                room.detail(),
                room.fix()
            );
            return Ok(ExitCode::FAILURE);
        }
        Verdict::Tight => tracing::warn!(
            detail = room.detail(),
            fix = room.fix(),
            "shared memory for one set only: a restart that overlaps its predecessor may not fit"
        ),
        Verdict::Enough => {}
    }
    let bin_dir = std::env::current_exe().ok().and_then(|p| p.parent().map(PathBuf::from));
    ms3l_ipc::shutdown::install();
    println!("launch {name}: MS3L_IPC_PREFIX={prefix} run folder {}", run_dir.display());
    let options = LaunchOptions {
        run_dir,
        bin_dir,
        ipc,
        ready_timeout: Duration::from_secs_f64(args.ready_timeout.max(0.1)),
    };
    match Supervisor::new(&file, &text, options)?.run() {
        Ok(()) => {
            println!("launch {name}: stopped");
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("error: {:#}", anyhow::Error::from(e));
            Ok(ExitCode::FAILURE)
        }
    }
}
