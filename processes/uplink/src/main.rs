//! `ms3l-uplink`: on the robot, at normal priority, puts every closed episode of the run folder's
//! datasets into S3-compatible storage under `robots/<robot-id>/datasets/…`, with its index
//! entry, each once, verified by its SHA-256 (`ms3l_fleet::journal`). It passes over the datasets
//! every `--every-s` seconds; while the store is unreachable it keeps what is left for the next
//! pass. Credentials come from the environment or `--store-config`, never from the command line.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use ms3l_fleet::config::{StoreConfig, StoreFlags};
use ms3l_fleet::journal::{self, Journal};
use ms3l_fleet::store::Store;
use ms3l_ipc::{Ipc, shutdown};

#[derive(Parser)]
#[command(name = "ms3l-uplink", version, about = "The robot's datasets into S3-compatible storage")]
struct Args {
    /// This robot's name in the store (`[a-z0-9_-]+`).
    #[arg(long)]
    robot: String,
    /// Run folder (its `datasets/` is uploaded; the journal goes in `uplink/`); default
    /// `$MS3L_RUN_DIR`.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Store endpoint, e.g. `http://minio.lab:9000` (else MS3L_S3_ENDPOINT or the file).
    #[arg(long)]
    s3_endpoint: Option<String>,
    /// Bucket (else MS3L_S3_BUCKET or the file).
    #[arg(long)]
    s3_bucket: Option<String>,
    /// Region the signature names (else MS3L_S3_REGION, the file, or us-east-1).
    #[arg(long)]
    s3_region: Option<String>,
    /// A TOML file with a `[store]` table (endpoint, bucket, region, access_key, secret_key).
    #[arg(long)]
    store_config: Option<PathBuf>,
    /// Seconds between two passes over the datasets.
    #[arg(long, default_value_t = 5.0)]
    every_s: f64,
    /// One pass, then exit (its report as JSON on stdout).
    #[arg(long)]
    once: bool,
}

fn main() -> ExitCode {
    ms3l_runtime::logging::init();
    let args = Args::parse();
    shutdown::install();
    match uplink(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn uplink(args: &Args) -> Result<()> {
    journal::check_robot_id(&args.robot)?;
    let run_dir = match &args.run_dir {
        Some(d) => d.clone(),
        None => PathBuf::from(
            std::env::var("MS3L_RUN_DIR").context("no --run-dir and no MS3L_RUN_DIR")?,
        ),
    };
    let flags = StoreFlags {
        endpoint: args.s3_endpoint.clone(),
        bucket: args.s3_bucket.clone(),
        region: args.s3_region.clone(),
        file: args.store_config.clone(),
    };
    let config = StoreConfig::resolve(&flags, |k| std::env::var(k).ok())?;
    let store = Store::new(&config)?;
    let datasets = run_dir.join("datasets");
    let mut journal = Journal::open(&run_dir.join("uplink"))?;
    tracing::info!(
        robot = args.robot,
        endpoint = config.endpoint,
        bucket = config.bucket,
        datasets = %datasets.display(),
        journaled = journal.len(),
        "uplink up"
    );
    if args.once {
        let report = journal::sync(&store, &mut journal, &datasets, &args.robot)?;
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let ipc = Ipc::new("uplink").context("join the iceoryx2 domain")?;
    let mut pulse = ms3l_runtime::heartbeat::Pulse::start(&ipc)?;
    let every = Duration::from_secs_f64(args.every_s.max(0.1));
    let mut next = Instant::now();
    while !shutdown::requested() {
        pulse.beat()?;
        if Instant::now() >= next {
            let report = journal::sync(&store, &mut journal, &datasets, &args.robot)?;
            if report.sent + report.already_there > 0 || report.left > 0 {
                tracing::info!(?report, "uplink pass");
            }
            next = Instant::now() + every;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}
