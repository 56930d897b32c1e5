//! `ms3l-create2-emu --link PATH`: an iRobot Create 2 that follows the Open Interface, behind a
//! pseudo-terminal whose slave `PATH` names (a symlink, as udev gives the real robot). Point
//! `ms3l-base --port PATH` at it. Faults from stdin, one per line: `trip`, `clear`,
//! `bump left|right|both|none`, `wall X|none`, `corrupt N`, `drop N`, `disconnect MS`, `state`,
//! `quit`. Every executed command and state is printed to stdout as a JSON line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_drivers::create2::emulator::Emulator;
use ms3l_drivers::create2::emulator_link::{Fault, serve};
use ms3l_ipc::shutdown;

#[derive(Parser)]
#[command(name = "ms3l-create2-emu", version, about = "A Create 2 emulator on a pseudo-terminal")]
struct Args {
    /// Symlink to create for the emulated port (e.g. /tmp/ttyCREATE).
    #[arg(long)]
    link: PathBuf,
    /// A wall across the path at this x (m, the body's front stops there; bumpers pressed).
    #[arg(long)]
    wall_m: Option<f64>,
    /// Flip every N-th byte the robot sends (0 = none).
    #[arg(long, default_value_t = 0)]
    corrupt_every: usize,
    /// Drop every N-th byte the robot sends (0 = none).
    #[arg(long, default_value_t = 0)]
    drop_every: usize,
    /// Write `read_ns,right_mmps,left_mmps` per Drive Direct received (CLOCK_MONOTONIC at the
    /// read), for `ms3l bench latency`.
    #[arg(long)]
    trace: Option<PathBuf>,
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let mut emu = Emulator::new();
    emu.wall_x_m = args.wall_m;
    emu.corrupt_every = args.corrupt_every;
    emu.drop_every = args.drop_every;
    let rx = ms3l_driver_processes::stdin_commands::<Fault>();
    // It stands in for the robot's hardware, which no load on the computer delays: launched
    // `realtime` (as `bench latency` does), its loop takes SCHED_FIFO like the drivers'.
    ms3l_runtime::priority::apply_requested_realtime(
        ms3l_runtime::priority::DRIVER_FIFO_PRIORITY,
        "emulator loop",
    );
    tracing::info!(link = %args.link.display(), "Create 2 emulator up");
    let mut trace = match &args.trace {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("create {}", path.display()))?,
        )),
        None => None,
    };
    let mut stdout = std::io::stdout().lock();
    serve(
        emu,
        &args.link,
        &rx,
        shutdown::requested,
        |event| {
            if let Ok(line) = serde_json::to_string(event) {
                use std::io::Write;
                let _ = writeln!(stdout, "{line}");
            }
        },
        trace.as_mut().map(|t| t as &mut dyn std::io::Write),
    )
    .with_context(|| format!("emulate on {}", args.link.display()))?;
    if let Some(t) = trace.as_mut() {
        std::io::Write::flush(t).context("write the trace")?;
    }
    Ok(())
}
