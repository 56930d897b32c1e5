//! `ms3l`: the command line of the ms3l robot stack (one module per subcommand in `commands/`).

mod commands;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    ms3l_runtime::logging::init();
    match commands::run(commands::Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
