//! `ms3l doctor`: checks the machine for what the stack needs.

use std::process::ExitCode;

use anyhow::Result;
use ms3l_bench::doctor;
use ms3l_ipc::ImageLimits;
use ms3l_schemas::limits::zed;

/// Checks shared memory, iceoryx2, libtorch, OpenCV, serial ports and real-time priority.
#[derive(clap::Args)]
pub struct Args {
    /// Camera mode the topics are sized for: vga, hd720, hd1080, hd2k.
    #[arg(long, default_value_t = zed::Mode::Hd720)]
    pub camera_mode: zed::Mode,
}

/// Runs `ms3l doctor`; exits 1 when a check fails.
pub fn run(args: Args) -> Result<ExitCode> {
    let checks = doctor::run_all(ImageLimits::for_mode(args.camera_mode));
    print!("{}", doctor::render(&checks));
    let failed = checks.iter().any(|c| c.level == doctor::Level::Fail);
    Ok(if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS })
}
