//! `ms3l-replay`: republishes a full log on the live topics (the same as `ms3l replay`).

use std::process::ExitCode;

use clap::Parser;

#[derive(Parser)]
#[command(name = "ms3l-replay", version, about)]
struct Cli {
    #[command(flatten)]
    args: ms3l_replay::cli::Args,
}

fn main() -> ExitCode {
    ms3l_runtime::logging::init();
    match ms3l_replay::cli::run(Cli::parse().args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
