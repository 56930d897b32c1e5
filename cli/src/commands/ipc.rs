//! `ms3l ipc hz`: the running pipeline's topics as a consumer sees them.

use std::process::ExitCode;

use anyhow::Result;
use clap::Subcommand;

/// Looks at the running pipeline's topics.
#[derive(Subcommand)]
pub enum Command {
    /// Rate, age (now − stamp) and drops of every sensor topic, in the domain of MS3L_IPC_PREFIX.
    Hz {
        /// Listening window (s).
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        #[arg(long)]
        json: bool,
    },
}

/// Runs one `ms3l ipc` subcommand.
pub fn run(what: Command) -> Result<ExitCode> {
    match what {
        Command::Hz { seconds, json } => {
            ms3l_ipc::shutdown::install();
            let ipc = ms3l_ipc::Ipc::new("ms3l-ipc-hz")?;
            let stats =
                ms3l_bench::ipc_stats::measure(&ipc, std::time::Duration::from_secs_f64(seconds))?;
            if json {
                println!("{}", serde_json::json!({ "topics": stats }));
            } else {
                print!("{}", ms3l_bench::ipc_stats::table(&stats));
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
