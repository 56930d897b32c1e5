//! The Rust networks against the same architectures in PyTorch (`scripts/parity.py`, run with the
//! project's `.venv`), on random inputs, within 1e-5.

use std::path::PathBuf;
use std::process::Command;

use ms3l_learn::nets::{Arch, NavNet};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn parity(arch: Arch, name: &str, size: i64) {
    let dir = std::env::temp_dir().join(format!("ms3l-parity-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    tch::manual_seed(7);
    let vs = VarStore::new(Device::Cpu);
    let net = NavNet::new(&vs.root(), arch, size);
    vs.save(dir.join("weights.safetensors")).unwrap();
    let input = Tensor::rand([4, 3, size, size], (Kind::Float, Device::Cpu));
    let (action, fc5) = net.forward_t(&input, false);
    Tensor::write_safetensors(
        &[("input", &input), ("action", &action), ("fc5", &fc5)],
        dir.join("io.safetensors"),
    )
    .unwrap();
    let python = repo().join(".venv/bin/python");
    assert!(
        python.exists(),
        "{} missing: run `make test`, which creates the .venv",
        python.display()
    );
    let out = Command::new(python)
        .arg(repo().join("scripts/parity.py"))
        .arg(&dir)
        .arg(name)
        .arg(size.to_string())
        .output()
        .unwrap();
    let text =
        format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    eprintln!("{text}");
    assert!(out.status.success(), "{text}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn code_architecture_matches_pytorch() {
    parity(Arch::Code, "code", 128);
}

#[test]
fn paper_architecture_matches_pytorch() {
    // 32×32 keeps the literal paper fc layer (128·16·16 → 256) at 8 M weights for the test.
    parity(Arch::Paper, "paper", 32);
}
