//! `ms3l-ultrasonic-emu --link PATH`: the sonar microcontroller (or a MaxBotix sensor) on a
//! pseudo-terminal whose slave `PATH` names. Commands from stdin, one per line: `range L R`
//! (mm), `noecho left|right|both`, `fault left|right|both`, `garbage`, `partial`, `badsum`,
//! `silence MS`, `disconnect MS`, `quit`. Its state changes are printed on stdout.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use ms3l_drivers::sonar_emulator::{Device, SonarCommand, serve};
use ms3l_ipc::shutdown;

#[derive(Clone, Copy, ValueEnum)]
enum Kind {
    Pair,
    Maxbotix,
}

#[derive(Parser)]
#[command(name = "ms3l-ultrasonic-emu", version, about = "A sonar device on a pseudo-terminal")]
struct Args {
    /// Symlink to create for the emulated port.
    #[arg(long)]
    link: PathBuf,
    #[arg(long, value_enum, default_value_t = Kind::Pair)]
    device: Kind,
    /// Milliseconds between lines (the firmware's pair cycle is ≈ 70 ms; HRLV ≈ 150 ms).
    #[arg(long, default_value_t = 70)]
    period_ms: u64,
}

fn main() -> Result<()> {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    let rx = ms3l_driver_processes::stdin_commands::<SonarCommand>();
    let device = match args.device {
        Kind::Pair => Device::Pair,
        Kind::Maxbotix => Device::MaxBotix,
    };
    let period = Duration::from_millis(args.period_ms.max(1));
    serve(device, &args.link, period, &rx, shutdown::requested, |line| println!("{line}"))
        .with_context(|| format!("emulate on {}", args.link.display()))
}
