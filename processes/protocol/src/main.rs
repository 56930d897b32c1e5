//! `ms3l-protocol`: the MS3L protocol executor over a launched process set (the same as `ms3l protocol`).

use std::process::ExitCode;

use clap::Parser;

#[derive(Parser)]
#[command(name = "ms3l-protocol", version, about)]
struct Cli {
    #[command(flatten)]
    args: ms3l_protocol::cli::Args,
}

fn main() -> ExitCode {
    ms3l_runtime::logging::init();
    match ms3l_protocol::cli::run(Cli::parse().args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
