//! `ms3l bench inference|training`: the Rust networks against the same networks in PyTorch eager
//! (`scripts/bench_torch.py`, the project's `.venv`), same weights, inputs, thread count and
//! iteration count, in the same run. Rust and PyTorch runs alternate (R P R P R P R by default) and each
//! side's time is the median over all its iterations, so a drift of the machine shows in both.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ms3l_learn::device::{ALLOCATOR_SETTINGS, tune_allocator};
use ms3l_learn::nets::{Arch, NavNet};
use ms3l_learn::optim::Adam;
use ms3l_learn::train::nav_loss;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Which step is timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum What {
    /// A forward pass without gradients.
    Inference,
    /// Forward, backward and one optimiser step.
    Training,
}

/// One `ms3l bench learn` run: which cells, and how each is timed.
#[derive(Debug, Clone)]
pub struct LearnBenchConfig {
    /// The step timed.
    pub what: What,
    /// The networks, one cell per architecture and batch size.
    pub archs: Vec<Arch>,
    /// The batch sizes.
    pub batches: Vec<i64>,
    /// The input side in pixels (square images).
    pub input: i64,
    /// Intra-op threads, the same on both sides.
    pub threads: i32,
    /// Rust measuring time per half (before and after PyTorch) that sets the iteration count.
    pub seconds: f64,
    /// At least this many timed iterations per run.
    pub min_iters: usize,
    /// At most this many timed iterations per run.
    pub max_iters: usize,
    /// Untimed iterations before each run.
    pub warmup: usize,
    /// Where both sides run.
    pub device: Device,
    /// The Python with torch (the project's `.venv`).
    pub python: PathBuf,
    /// The PyTorch side (`scripts/bench_torch.py`).
    pub script: PathBuf,
    /// PyTorch runs between Rust runs this many times (Rust runs one time more).
    pub rounds: usize,
    /// Both sides with `ms3l_learn::device::ALLOCATOR_SETTINGS` (Rust by mallopt, PyTorch by the
    /// matching glibc environment variables); false: both with glibc's defaults.
    pub tuned_allocator: bool,
}

/// One cell's timings, Rust against PyTorch.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LearnBenchResult {
    /// The step timed.
    pub what: What,
    /// The network.
    pub arch: Arch,
    /// The batch size.
    pub batch: i64,
    /// The input side in pixels.
    pub input: i64,
    /// Intra-op threads.
    pub threads: i32,
    /// Timed iterations per run.
    pub iters: usize,
    /// Medians over all iterations of each side: Rust.
    pub rust_ms: f64,
    /// The same for PyTorch.
    pub torch_ms: f64,
    /// rust_ms / torch_ms.
    pub ratio: f64,
    /// Fastest iteration of each side (what the step costs when the VM is quiet).
    pub rust_min_ms: f64,
    /// The same for PyTorch.
    pub torch_min_ms: f64,
    /// Median of each run, in the order they ran (Rust runs = PyTorch runs + 1, alternating).
    pub rust_run_ms: Vec<f64>,
    /// The same for PyTorch.
    pub torch_run_ms: Vec<f64>,
    /// (slowest − fastest run median) / overall median, per side: the run-to-run noise.
    pub rust_spread: f64,
    /// The same for PyTorch.
    pub torch_spread: f64,
    /// A/A: PyTorch against PyTorch, the median of its odd-numbered runs over that of its
    /// even-numbered ones (1.0 ± the noise a Rust/PyTorch ratio must beat to mean anything; NaN
    /// with a single PyTorch run).
    pub torch_aa_ratio: f64,
}

/// (slowest − fastest) / median of `runs` (each already a median).
fn spread(runs: &[f64], overall: f64) -> f64 {
    let lo = runs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = runs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (hi - lo) / overall
}

/// Median of the odd-numbered runs' samples over the even-numbered runs' samples.
fn aa_ratio(runs: &[Vec<f64>]) -> f64 {
    if runs.len() < 2 {
        return f64::NAN;
    }
    let (mut odd, mut even) = (Vec::new(), Vec::new());
    for (i, r) in runs.iter().enumerate() {
        if i % 2 == 0 { odd.extend(r) } else { even.extend(r) }
    }
    median(&mut odd) / median(&mut even)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

/// The repository root: where `scripts/` and `.venv/` are (this crate sits in `bench/`).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

struct Cell {
    net: NavNet,
    _vs: VarStore,
    opt: Option<Adam>,
    x: Tensor,
    y: Tensor,
    forward_weight: f64,
}

impl Cell {
    fn step(&mut self) -> Result<()> {
        match &mut self.opt {
            None => {
                tch::no_grad(|| {
                    let _ = self.net.forward_t(&self.x, false);
                });
            }
            Some(opt) => {
                let pred = self.net.forward_t(&self.x, true).0;
                let loss = nav_loss(&pred, &self.y, self.forward_weight);
                opt.backward_step(&loss).context("Adam step")?;
            }
        }
        Ok(())
    }
}

fn time_iters(cell: &mut Cell, device: Device, iters: usize) -> Result<Vec<f64>> {
    (0..iters)
        .map(|_| {
            let t = Instant::now();
            cell.step()?;
            sync(device);
            Ok(t.elapsed().as_secs_f64() * 1e3)
        })
        .collect()
}

fn run_torch(
    cfg: &LearnBenchConfig,
    arch: Arch,
    batch: i64,
    iters: usize,
    (lr, wd, forward_weight): (f64, f64, f64),
    (weights, io): (&Path, &Path),
) -> Result<Vec<f64>> {
    let device = match cfg.device {
        Device::Cuda(_) => "cuda",
        _ => "cpu",
    };
    let what = match cfg.what {
        What::Inference => "inference",
        What::Training => "training",
    };
    let mut cmd = Command::new(&cfg.python);
    cmd.arg(&cfg.script)
        .args(["--what", what, "--arch", arch.name(), "--device", device])
        .args(["--input", &cfg.input.to_string(), "--batch", &batch.to_string()])
        .args(["--threads", &cfg.threads.to_string(), "--iters", &iters.to_string()])
        .args(["--warmup", &cfg.warmup.to_string()])
        .args(["--lr", &lr.to_string(), "--weight-decay", &wd.to_string()])
        .args(["--forward-weight", &forward_weight.to_string()])
        .arg("--weights")
        .arg(weights)
        .arg("--io")
        .arg(io);
    for setting in ALLOCATOR_SETTINGS {
        if cfg.tuned_allocator {
            cmd.env(setting.env, setting.env_value);
        } else {
            cmd.env_remove(setting.env);
        }
    }
    let out = cmd.output().with_context(|| format!("running {}", cfg.python.display()))?;
    if !out.status.success() {
        bail!(
            "{} {} failed: {}",
            cfg.python.display(),
            cfg.script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let reply: serde_json::Value = serde_json::from_slice(&out.stdout).with_context(|| {
        format!("bench_torch.py printed {:?}", String::from_utf8_lossy(&out.stdout))
    })?;
    let torch: Vec<f64> = reply["times_ms"]
        .as_array()
        .context("bench_torch.py: no times_ms")?
        .iter()
        .filter_map(|v| v.as_f64())
        .collect();
    if torch.len() != iters {
        bail!("bench_torch.py timed {} iterations, asked {iters}", torch.len());
    }
    Ok(torch)
}

fn run_cell(
    cfg: &LearnBenchConfig,
    arch: Arch,
    batch: i64,
    dir: &Path,
) -> Result<LearnBenchResult> {
    let (lr, wd, forward_weight) = match arch {
        Arch::Paper => (1e-4, 1e-4, 0.0),
        Arch::Code => (5e-4, 1e-4, 0.4),
    };
    tch::manual_seed(0);
    let vs = VarStore::new(cfg.device);
    let net = NavNet::new(&vs.root(), arch, cfg.input);
    let weights = dir.join(format!("{}-{batch}-weights.safetensors", arch.name()));
    let io = dir.join(format!("{}-{batch}-io.safetensors", arch.name()));
    vs.save(&weights).with_context(|| format!("writing {}", weights.display()))?;
    let x = Tensor::rand([batch, 3, cfg.input, cfg.input], (Kind::Float, cfg.device));
    let y = Tensor::rand([batch, 2], (Kind::Float, cfg.device)) * 2.0 - 1.0;
    Tensor::write_safetensors(&[("input", &x), ("target", &y)], &io)
        .with_context(|| format!("writing {}", io.display()))?;
    let opt = match cfg.what {
        What::Inference => None,
        What::Training => Some(Adam::new(&vs, lr, wd)?),
    };
    let mut cell = Cell { net, _vs: vs, opt, x, y, forward_weight };

    for _ in 0..cfg.warmup {
        cell.step()?;
    }
    sync(cfg.device);
    // The first Rust half sets the iteration count for all three runs.
    let start = Instant::now();
    let mut rust = Vec::new();
    while rust.len() < cfg.max_iters
        && (rust.len() < cfg.min_iters || start.elapsed().as_secs_f64() < cfg.seconds)
    {
        rust.extend(time_iters(&mut cell, cfg.device, 1)?);
    }
    let iters = rust.len();

    let mut rust_runs = vec![rust.clone()];
    let mut torch_runs = Vec::new();
    for _ in 0..cfg.rounds {
        let t = run_torch(cfg, arch, batch, iters, (lr, wd, forward_weight), (&weights, &io))?;
        torch_runs.push(t);
        rust_runs.push(time_iters(&mut cell, cfg.device, iters)?);
    }
    let mut torch: Vec<f64> = torch_runs.concat();
    let mut rust: Vec<f64> = rust_runs.concat();
    let (rust_ms, torch_ms) = (median(&mut rust), median(&mut torch));
    let run_medians =
        |runs: &[Vec<f64>]| runs.iter().map(|r| median(&mut r.clone())).collect::<Vec<f64>>();
    let (rust_run_ms, torch_run_ms) = (run_medians(&rust_runs), run_medians(&torch_runs));
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let (rust_min_ms, torch_min_ms) = (min(&rust), min(&torch));
    Ok(LearnBenchResult {
        what: cfg.what,
        arch,
        batch,
        input: cfg.input,
        threads: cfg.threads,
        iters,
        rust_ms,
        torch_ms,
        ratio: rust_ms / torch_ms,
        rust_min_ms,
        torch_min_ms,
        rust_spread: spread(&rust_run_ms, rust_ms),
        torch_spread: spread(&torch_run_ms, torch_ms),
        torch_aa_ratio: aa_ratio(&torch_runs),
        rust_run_ms,
        torch_run_ms,
    })
}

/// Runs every cell, Rust and PyTorch alternating, and reports each cell as it finishes.
pub fn run(
    cfg: &LearnBenchConfig,
    mut on_cell: impl FnMut(&LearnBenchResult),
) -> Result<Vec<LearnBenchResult>> {
    if cfg.min_iters == 0 || cfg.max_iters < cfg.min_iters {
        bail!("need 1 ≤ min_iters ≤ max_iters (got {} and {})", cfg.min_iters, cfg.max_iters);
    }
    if !cfg.python.exists() {
        bail!("{} missing: `make test` or `make demo` creates the .venv", cfg.python.display());
    }
    tch::set_num_threads(cfg.threads);
    if cfg.tuned_allocator {
        let accepted = tune_allocator();
        if accepted.len() != ALLOCATOR_SETTINGS.len() {
            bail!(
                "glibc refused the allocator settings (accepted {accepted:?}); use --default-allocator"
            );
        }
    }
    let dir = std::env::temp_dir().join(format!("ms3l-bench-learn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut results = Vec::new();
    for &arch in &cfg.archs {
        for &batch in &cfg.batches {
            let r = run_cell(cfg, arch, batch, &dir);
            let r = match r {
                Ok(r) => r,
                Err(e) => {
                    let _ = std::fs::remove_dir_all(&dir);
                    return Err(e);
                }
            };
            on_cell(&r);
            results.push(r);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(results)
}

/// The results as `{"results": [...]}`.
pub fn json(results: &[LearnBenchResult]) -> String {
    serde_json::json!({ "results": results }).to_string()
}

/// The results as an aligned text table, one row per cell.
pub fn table(results: &[LearnBenchResult]) -> String {
    let mut s = format!(
        "{:>9} {:>5} {:>5} {:>5} {:>7} {:>6} {:>10} {:>10} {:>7} {:>10} {:>8} {:>8} {:>6}\n",
        "what",
        "arch",
        "batch",
        "input",
        "threads",
        "iters",
        "rust ms",
        "torch ms",
        "ratio",
        "min ratio",
        "R spread",
        "P spread",
        "P/P"
    );
    for r in results {
        s += &format!(
            "{:>9} {:>5} {:>5} {:>5} {:>7} {:>6} {:>10.2} {:>10.2} {:>7.3} {:>10.3} {:>7.1}% {:>7.1}% {:>6.3}\n",
            format!("{:?}", r.what).to_lowercase(),
            r.arch.name(),
            r.batch,
            r.input,
            r.threads,
            r.iters,
            r.rust_ms,
            r.torch_ms,
            r.ratio,
            r.rust_min_ms / r.torch_min_ms,
            r.rust_spread * 100.0,
            r.torch_spread * 100.0,
            r.torch_aa_ratio
        );
    }
    let runs = |v: &[f64]| v.iter().map(|m| format!("{m:.1}")).collect::<Vec<_>>().join(" ");
    for r in results {
        s += &format!(
            "runs {:?} {} batch {}: Rust {} | PyTorch {} (ms, medians, in the order run)\n",
            r.what,
            r.arch.name(),
            r.batch,
            runs(&r.rust_run_ms),
            runs(&r.torch_run_ms)
        );
    }
    for r in results {
        let ok = r.ratio <= 1.05;
        s += &format!(
            "{} {:?} {} batch {}: Rust/PyTorch {:.3} (target ≤ 1.05; PyTorch A/A {:.3})\n",
            if ok { "PASS" } else { "MISS" },
            r.what,
            r.arch.name(),
            r.batch,
            r.ratio,
            r.torch_aa_ratio
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
    }

    #[test]
    fn spread_and_aa_measure_run_to_run_noise() {
        assert!((spread(&[9.0, 10.0, 11.0], 10.0) - 0.2).abs() < 1e-12);
        assert_eq!(spread(&[10.0, 10.0], 10.0), 0.0);
        // Runs 1 and 3 at 10 ms, run 2 at 12.5 ms: odd/even = 0.8.
        let runs = vec![vec![10.0, 10.0], vec![12.5, 12.5], vec![10.0, 10.0]];
        assert!((aa_ratio(&runs) - 0.8).abs() < 1e-12);
        assert!(aa_ratio(&runs[..1]).is_nan());
    }
}
