//! Per-op profile of a NavNet forward (default: the paper net at batch 64, 2 threads), with the
//! minor page faults per forward: the tool that found why the paper net's batch-64 forward was
//! 1.2× PyTorch (the heap was trimmed and re-faulted every forward; see `device::ALLOCATOR_SETTINGS`).
//!
//! ```sh
//! target/release/examples/paper_ops [--arch paper|code] [--batch 64] [--untuned] [--out DIR]
//! .venv/bin/python scripts/paper_ops.py DIR      # the same ops in PyTorch, same weights and input
//! ```

// A developer tool on fixed inputs: a failed unwrap is a bug to see at once, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::error::Error;
use std::path::PathBuf;
use std::time::Instant;

use ms3l_learn::device::tune_allocator;
use ms3l_learn::nets::{Arch, NavNet};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Minor page faults of this process so far.
fn minor_faults() -> i64 {
    // SAFETY: getrusage writes into the zeroed struct we own.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    usage.ru_minflt
}

fn main() -> Result<(), Box<dyn Error>> {
    let mut arch = Arch::Paper;
    let (mut batch, mut tuned, mut out) =
        (64i64, true, std::env::temp_dir().join("ms3l-paper-ops"));
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--arch" => arch = args.next().ok_or("--arch needs a value")?.parse()?,
            "--batch" => batch = args.next().ok_or("--batch needs a value")?.parse()?,
            "--untuned" => tuned = false,
            "--out" => out = PathBuf::from(args.next().ok_or("--out needs a folder")?),
            other => return Err(format!("unknown argument {other:?}").into()),
        }
    }
    tch::set_num_threads(2);
    if tuned {
        println!("allocator settings accepted: {:?}", tune_allocator());
    }
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let net = NavNet::new(&vs.root(), arch, 128);
    let x = Tensor::rand([batch, 3, 128, 128], (Kind::Float, Device::Cpu));
    let vars = vs.variables();
    let w = |name: String| vars.get(&name).map(|t| t.shallow_clone()).ok_or(name);
    let forward = || {
        let _ = tch::no_grad(|| net.forward_t(&x, false));
    };
    for _ in 0..2 {
        forward();
    }
    let iters = 8;
    for i in 0..iters {
        let (faults, t) = (minor_faults(), Instant::now());
        forward();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        println!("forward {i}: {ms:7.1} ms, {:6} minor faults", minor_faults() - faults);
    }
    // The same ops one by one (the order of `NavNet::forward_t`).
    let mut names: Vec<&str> = Vec::new();
    let mut total: Vec<f64> = Vec::new();
    for _ in 0..iters {
        let mut k = 0;
        let mut lap = Instant::now();
        let mut mark = |name: &'static str| {
            if names.len() == k {
                names.push(name);
                total.push(0.0);
            }
            total[k] += lap.elapsed().as_secs_f64() * 1e3;
            k += 1;
            lap = Instant::now();
        };
        tch::no_grad(|| -> Result<(), String> {
            let conv = |y: &Tensor, n: &str| -> Result<Tensor, String> {
                let b = w(format!("{n}.bias"))?;
                Ok(y.conv2d(&w(format!("{n}.weight"))?, Some(&b), [1, 1], [1, 1], [1, 1], 1))
            };
            let pool_after = |i: usize| arch == Arch::Code || i == 2;
            let mut y = x.shallow_clone();
            for (i, (c, r, p)) in [
                ("conv1", "relu1", "pool1"),
                ("conv2", "relu2", "pool2"),
                ("conv3", "relu3", "pool3"),
                ("conv4", "relu4", "pool4"),
            ]
            .into_iter()
            .enumerate()
            {
                y = conv(&y, c)?;
                mark(c);
                y = y.relu();
                mark(r);
                if pool_after(i + 1) {
                    y = y.max_pool2d_default(2);
                    mark(p);
                }
            }
            let y = y.flatten(1, -1);
            mark("flatten");
            let y = y.linear(&w("fc5.weight".into())?, Some(&w("fc5.bias".into())?));
            mark("fc5");
            let y = y.relu();
            mark("relu5");
            let y = y.linear(&w("out.weight".into())?, Some(&w("out.bias".into())?));
            mark("out");
            let _ = y.tanh();
            mark("tanh");
            Ok(())
        })?;
    }
    for (n, t) in names.iter().zip(&total) {
        println!("{n:>8} {:8.2} ms", t / iters as f64);
    }
    std::fs::create_dir_all(&out)?;
    vs.save(out.join("weights.safetensors"))?;
    Tensor::write_safetensors(&[("input", &x)], out.join("input.safetensors"))?;
    std::fs::write(out.join("arch"), arch.name())?;
    println!("weights and input in {} (for scripts/paper_ops.py)", out.display());
    Ok(())
}
