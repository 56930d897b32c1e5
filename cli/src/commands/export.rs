//! `ms3l export`: recordings in other tools' formats.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use ms3l_ros::bag;
use ms3l_ros::time::TimeRule;

/// What to export.
#[derive(clap::Subcommand)]
pub enum Command {
    /// A dataset (a folder with index.json) or a full log (`ms3l-recorder --full`: a .mcap file
    /// or a folder of them) as a rosbag2 folder in MCAP storage, for `ros2 bag`, rosbags and
    /// Foxglove.
    Rosbag2 {
        /// The dataset folder, or the full-log file or folder.
        input: PathBuf,
        /// The rosbag2 folder to create (must not exist).
        out: PathBuf,
        /// A full log's stamps in its simulated time (what `/clock` said), not the robot's wall
        /// time at recording.
        #[arg(long)]
        sim_time: bool,
        /// Print what was written as JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Runs `ms3l export`.
pub fn run(what: Command) -> Result<ExitCode> {
    let Command::Rosbag2 { input, out, sim_time, json } = what;
    let is_dataset = input.join(ms3l_formats::dataset::INDEX_FILE).is_file()
        || (input.is_dir() && !has_full_log(&input));
    let summary = if is_dataset {
        bag::export_dataset(std::slice::from_ref(&input), &out)
    } else {
        // The recording's wall time is not known afterwards: its monotonic stamps are kept as
        // they are (time since the recording machine booted), unless simulated time is asked for.
        let rule =
            if sim_time { TimeRule::Sim { offset_ns: 0 } } else { TimeRule::Wall { offset_ns: 0 } };
        bag::export_full_log(&input, &out, rule)
    }
    .with_context(|| format!("export {} to {}", input.display(), out.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "{}: {} messages on {} topics from {} file(s){}",
            summary.path.display(),
            summary.messages,
            summary.topics.len(),
            summary.files,
            if summary.cut > 0 {
                format!(", {} cut short (read to the cut)", summary.cut)
            } else {
                String::new()
            }
        );
        for (topic, n) in &summary.topics {
            println!("  {topic:<28} {n}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// A folder of full-log files (`full-*.mcap`) rather than a dataset's episodes.
fn has_full_log(dir: &std::path::Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries.flatten().any(|e| e.file_name().to_string_lossy().starts_with("full"))
    })
}
