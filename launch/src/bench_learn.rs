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

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum What {
    Inference,
    Training,
}

#[derive(Debug, Clone)]
pub struct LearnBenchConfig {
    pub what: What,
    pub archs: Vec<Arch>,
    pub batches: Vec<i64>,
    pub input: i64,
    pub threads: i32,
    /// Rust measuring time per half (before and after PyTorch) that sets the iteration count.
    pub seconds: f64,
    pub min_iters: usize,
    pub max_iters: usize,
    pub warmup: usize,
    pub device: Device,
    pub python: PathBuf,
    pub script: PathBuf,
    /// PyTorch runs between Rust runs this many times (Rust runs one time more).
    pub rounds: usize,
    /// Both sides with `ms3l_learn::device::ALLOCATOR_SETTINGS` (Rust by mallopt, PyTorch by the
    /// matching glibc environment variables); false: both with glibc's defaults.
    pub tuned_allocator: bool,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct LearnBenchResult {
    pub what: What,
    pub arch: Arch,
    pub batch: i64,
    pub input: i64,
    pub threads: i32,
    pub iters: usize,
    /// Medians over all iterations of each side.
    pub rust_ms: f64,
    pub torch_ms: f64,
    /// rust_ms / torch_ms.
    pub ratio: f64,
    /// Fastest iteration of each side (what the step costs when the VM is quiet).
    pub rust_min_ms: f64,
    pub torch_min_ms: f64,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

/// The repository root: where `scripts/` and `.venv/` are (this crate sits in `launch/`).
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
    fn step(&mut self) {
        match &mut self.opt {
            None => {
                tch::no_grad(|| {
                    let _ = self.net.forward_t(&self.x, false);
                });
            }
            Some(opt) => {
                let pred = self.net.forward_t(&self.x, true).0;
                let loss = nav_loss(&pred, &self.y, self.forward_weight);
                opt.backward_step(&loss);
            }
        }
    }
}

fn time_iters(cell: &mut Cell, device: Device, iters: usize) -> Vec<f64> {
    (0..iters)
        .map(|_| {
            let t = Instant::now();
            cell.step();
            sync(device);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

fn arch_name(arch: Arch) -> &'static str {
    match arch {
        Arch::Paper => "paper",
        Arch::Code => "code",
    }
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
        .args(["--what", what, "--arch", arch_name(arch), "--device", device])
        .args(["--input", &cfg.input.to_string(), "--batch", &batch.to_string()])
        .args(["--threads", &cfg.threads.to_string(), "--iters", &iters.to_string()])
        .args(["--warmup", &cfg.warmup.to_string()])
        .args(["--lr", &lr.to_string(), "--weight-decay", &wd.to_string()])
        .args(["--forward-weight", &forward_weight.to_string()])
        .arg("--weights")
        .arg(weights)
        .arg("--io")
        .arg(io);
    for (_, value, name) in ALLOCATOR_SETTINGS {
        if cfg.tuned_allocator {
            cmd.env(name, value.to_string());
        } else {
            cmd.env_remove(name);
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
    let weights = dir.join(format!("{}-{batch}-weights.safetensors", arch_name(arch)));
    let io = dir.join(format!("{}-{batch}-io.safetensors", arch_name(arch)));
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
        cell.step();
    }
    sync(cfg.device);
    // The first Rust half sets the iteration count for all three runs.
    let start = Instant::now();
    let mut rust = Vec::new();
    while rust.len() < cfg.max_iters
        && (rust.len() < cfg.min_iters || start.elapsed().as_secs_f64() < cfg.seconds)
    {
        rust.extend(time_iters(&mut cell, cfg.device, 1));
    }
    let iters = rust.len();

    let mut torch = Vec::new();
    for _ in 0..cfg.rounds {
        torch.extend(run_torch(
            cfg,
            arch,
            batch,
            iters,
            (lr, wd, forward_weight),
            (&weights, &io),
        )?);
        rust.extend(time_iters(&mut cell, cfg.device, iters));
    }
    let (rust_ms, torch_ms) = (median(&mut rust), median(&mut torch));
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
    })
}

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

pub fn json(results: &[LearnBenchResult]) -> String {
    serde_json::json!({ "results": results }).to_string()
}

pub fn table(results: &[LearnBenchResult]) -> String {
    let mut s = format!(
        "{:>9} {:>5} {:>5} {:>5} {:>7} {:>6} {:>10} {:>10} {:>7} {:>10}\n",
        "what",
        "arch",
        "batch",
        "input",
        "threads",
        "iters",
        "rust ms",
        "torch ms",
        "ratio",
        "min ratio"
    );
    for r in results {
        s += &format!(
            "{:>9} {:>5} {:>5} {:>5} {:>7} {:>6} {:>10.2} {:>10.2} {:>7.3} {:>10.3}\n",
            format!("{:?}", r.what).to_lowercase(),
            arch_name(r.arch),
            r.batch,
            r.input,
            r.threads,
            r.iters,
            r.rust_ms,
            r.torch_ms,
            r.ratio,
            r.rust_min_ms / r.torch_min_ms
        );
    }
    for r in results {
        let ok = r.ratio <= 1.05;
        s += &format!(
            "{} {:?} {} batch {}: Rust/PyTorch {:.3} (target ≤ 1.05)\n",
            if ok { "PASS" } else { "MISS" },
            r.what,
            arch_name(r.arch),
            r.batch,
            r.ratio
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
}
