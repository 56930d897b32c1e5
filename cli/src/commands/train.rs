//! `ms3l train`: both networks from datasets into a checkpoint folder.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

/// Trains π_θn and then π_θr from MCAP datasets into a checkpoint folder.
#[derive(clap::Args)]
pub struct Args {
    /// Navigation datasets (folders with index.json), aggregated: D_n⁰ ∪ … ∪ D_nⁱ.
    #[arg(long, num_args = 1.., required = true)]
    pub data: Vec<PathBuf>,
    /// Recording-policy datasets (D_r ∪ D_n); default: the navigation data.
    #[arg(long, num_args = 1..)]
    pub record_data: Vec<PathBuf>,
    /// Profile: `paper`, `code`, `quick`, `selective` (profiles/) or a path to a .toml profile.
    #[arg(long, default_value = "code")]
    pub preset: String,
    /// Output folder: nav.safetensors, record.safetensors, sidecars, report.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Warm start from the previous iteration's checkpoint folder.
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long)]
    pub epochs: Option<u32>,
    #[arg(long)]
    pub record_epochs: Option<u32>,
    #[arg(long)]
    pub batch: Option<i64>,
    /// Square input side (px).
    #[arg(long)]
    pub input: Option<i64>,
    /// Stop after this many epochs without a better validation loss.
    #[arg(long)]
    pub patience: Option<u32>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// MS3L iteration these weights belong to (0 = human pre-training).
    #[arg(long, default_value_t = 0)]
    pub iteration: u32,
    /// `auto` (CUDA when visible), `cpu` or `cuda`.
    #[arg(long, default_value = "auto")]
    pub device: ms3l_learn::device::DeviceChoice,
    /// libtorch intra-op threads (default: all cores).
    #[arg(long)]
    pub threads: Option<i32>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `ms3l train`.
pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        data,
        record_data,
        preset,
        out,
        init,
        epochs,
        record_epochs,
        batch,
        input,
        patience,
        seed,
        iteration,
        device,
        threads,
        json,
    } = args;
    let mut config = ms3l_policy::profile::Profile::load(&preset)?.train;
    config.epochs = epochs.unwrap_or(config.epochs);
    config.record_epochs = record_epochs.unwrap_or(config.record_epochs);
    config.batch = batch.unwrap_or(config.batch);
    config.input = input.unwrap_or(config.input);
    config.seed = seed.unwrap_or(config.seed);
    if patience.is_some() {
        config.patience = patience;
    }
    tch::set_num_threads(threads.unwrap_or_else(super::cores));
    ms3l_learn::device::tune_allocator();
    let args = ms3l_learn::retrain::TrainJob {
        data,
        record_data,
        config,
        out,
        init,
        device,
        iteration,
        require_learning: false,
    };
    let report = crate::commands::train_bar::run(&args)?;
    if json {
        // serde_json writes a NaN (a loss not measured) as null.
        println!("{}", serde_json::to_string(&report)?);
    } else {
        let nav = report.nav_kept();
        let rec = report.record_kept();
        println!(
            "trained on {} (+{} held out) in {:.1} s on {}: nav val MSE {:.4} (epoch {}), \
             ε rate {:.2} (τ {:.2e}), record val BCE {:.4} (accuracy {}, chance {}); wrote {}",
            report.nav_train_samples,
            report.nav_val_samples,
            report.seconds,
            report.device,
            nav.map_or(f64::NAN, |e| e.val_loss),
            nav.map_or(0, |e| e.epoch),
            report.epsilon_rate,
            report.tau,
            rec.map_or(f64::NAN, |e| e.val_loss),
            rec.and_then(|e| e.val_accuracy).map_or("-".into(), |a| format!("{a:.2}")),
            report.record_chance_accuracy.map_or("-".into(), |a| format!("{a:.2}")),
            args.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
