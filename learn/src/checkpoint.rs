//! Checkpoints: weights as safetensors plus a JSON sidecar (architecture, preset, input size,
//! iteration, datasets, validation losses, the weights' SHA-256). Loading checks everything before
//! touching the model, so a corrupt or mismatched file is an error and the caller keeps the model
//! it has. The digest catches what the other checks cannot: a flipped bit inside a weight parses
//! as another valid number.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tch::nn::VarStore;

use crate::nets::Arch;

/// Sidecar format this build writes and the only one it reads (2: with the weights' digest).
pub const FORMAT_VERSION: u32 = 2;

/// The JSON sidecar next to a weights file: what network it holds and where it came from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointMeta {
    /// Sidecar format; must equal `FORMAT_VERSION` to load.
    pub format: u32,
    /// `navigation` or `recording`.
    pub network: String,
    /// The architecture the weights were built for.
    pub architecture: Arch,
    /// The training profile's name (`paper`, `code`, `quick` or a custom one).
    pub preset: String,
    /// Side of the square network input (px).
    pub input_size: i64,
    /// MS3L iteration i that produced these weights.
    pub iteration: u32,
    /// The dataset folders trained on (recording-only ones prefixed `record:`).
    pub datasets: Vec<String>,
    /// Validation metrics of the kept epoch by name (`nav_mse`, `record_bce`, …); unmeasured
    /// ones are left out.
    pub validation_losses: BTreeMap<String, f64>,
    /// The recording head only, when its profile ranks p_record (`TrainConfig::record_rank`):
    /// its logits over the frames it was trained on, sorted, at most [`RANK_TABLE`] evenly
    /// spaced quantiles (logits, not probabilities: a confident head's sigmoid rounds to exactly
    /// 1 in f32 and its ties could never rank high). Empty: p_record is the head's probability.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub record_ranks: Vec<f32>,
}

/// The sidecar as stored: the metadata and the SHA-256 of the weights file beside it.
#[derive(serde::Serialize, serde::Deserialize)]
struct Sidecar {
    #[serde(flatten)]
    meta: CheckpointMeta,
    /// Lowercase hex SHA-256 of the `.safetensors` file, taken after it was written.
    sha256: String,
}

/// Quantiles kept of the recording head's logits for its rank table.
pub const RANK_TABLE: usize = 1001;

/// A checkpoint that could not be written or read; the model it was meant for is left as it was.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The sidecar does not parse, has another format version, or the path is not `.safetensors`.
    #[error("{path}: sidecar is not valid: {why}")]
    BadSidecar {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// libtorch failed on the weights: the file does not parse, or saving or copying them failed.
    #[error("{path}: weights are unreadable: {why}")]
    Corrupt {
        /// The file concerned.
        path: PathBuf,
        /// libtorch's message.
        why: String,
    },
    /// The weights are not the bytes the sidecar's digest was taken of.
    #[error("{path}: weights changed since they were saved ({why})")]
    Digest {
        /// The weights file.
        path: PathBuf,
        /// Both digests.
        why: String,
    },
    /// The file is sound but holds another network, architecture, input size or tensor set.
    #[error("{path}: does not fit this model: {why}")]
    Mismatch {
        /// The file concerned.
        path: PathBuf,
        /// The first difference found.
        why: String,
    },
}

/// The sidecar of `weights.safetensors` is `weights.json`.
pub fn sidecar(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// Writes `vs` to `weights` (which must end in `.safetensors`) and `meta` to its sidecar.
pub fn save(vs: &VarStore, meta: &CheckpointMeta, weights: &Path) -> Result<(), CheckpointError> {
    if weights.extension().and_then(|e| e.to_str()) != Some("safetensors") {
        return Err(CheckpointError::BadSidecar {
            path: weights.to_path_buf(),
            why: "weights must be a .safetensors path".into(),
        });
    }
    vs.save(weights).map_err(|e| CheckpointError::Corrupt {
        path: weights.to_path_buf(),
        why: e.to_string(),
    })?;
    let sha256 = ms3l_formats::digest::sha256_file(weights)
        .map_err(|source| CheckpointError::Io { path: weights.to_path_buf(), source })?;
    let json = serde_json::to_string_pretty(&Sidecar { meta: meta.clone(), sha256 })
        .map_err(|e| CheckpointError::BadSidecar { path: sidecar(weights), why: e.to_string() })?;
    std::fs::write(sidecar(weights), json)
        .map_err(|source| CheckpointError::Io { path: sidecar(weights), source })
}

/// Reads and checks the sidecar of `weights` without touching the weights themselves.
pub fn read_meta(weights: &Path) -> Result<CheckpointMeta, CheckpointError> {
    read_sidecar(weights).map(|s| s.meta)
}

fn read_sidecar(weights: &Path) -> Result<Sidecar, CheckpointError> {
    let path = sidecar(weights);
    let text = std::fs::read_to_string(&path)
        .map_err(|source| CheckpointError::Io { path: path.clone(), source })?;
    // The format first, so an older sidecar is named as such rather than as a missing field.
    let format = serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v.get("format").and_then(|f| f.as_u64()));
    if let Some(format) = format.filter(|f| *f != u64::from(FORMAT_VERSION)) {
        let why = if format < u64::from(FORMAT_VERSION) {
            format!(
                "format {format} (this build reads {FORMAT_VERSION}, which keeps the weights' digest; retrain to write it)"
            )
        } else {
            format!("format {format} (this build reads {FORMAT_VERSION})")
        };
        return Err(CheckpointError::BadSidecar { path, why });
    }
    let stored: Sidecar = serde_json::from_str(&text)
        .map_err(|e| CheckpointError::BadSidecar { path: path.clone(), why: e.to_string() })?;
    if !ms3l_formats::digest::is_sha256_hex(&stored.sha256) {
        return Err(CheckpointError::BadSidecar {
            path,
            why: format!("sha256 {:?} is not 64 lowercase hex digits", stored.sha256),
        });
    }
    let meta = &stored.meta;
    if meta.format != FORMAT_VERSION {
        return Err(CheckpointError::BadSidecar {
            path,
            why: format!("format {} (this build reads {FORMAT_VERSION})", meta.format),
        });
    }
    let r = &meta.record_ranks;
    if r.len() > RANK_TABLE || r.iter().any(|p| !p.is_finite()) || r.windows(2).any(|w| w[0] > w[1])
    {
        return Err(CheckpointError::BadSidecar {
            path,
            why: format!(
                "record_ranks must be at most {RANK_TABLE} sorted finite logits ({} given)",
                r.len()
            ),
        });
    }
    Ok(stored)
}

/// The rank table of scores `p` (any order; non-finite ones left out): at most [`RANK_TABLE`]
/// evenly spaced quantiles, sorted (empty for no data).
pub fn rank_table(p: &[f32]) -> Vec<f32> {
    let mut sorted: Vec<f32> = p.iter().copied().filter(|x| x.is_finite()).collect();
    sorted.sort_by(f32::total_cmp);
    if sorted.len() <= RANK_TABLE {
        return sorted;
    }
    let last = (sorted.len() - 1) as f64;
    (0..RANK_TABLE)
        .map(|k| sorted[(k as f64 * last / (RANK_TABLE - 1) as f64).round() as usize])
        .collect()
}

/// `p`'s rank among the scores a [`rank_table`] summarises, in [0, 1]: the fraction of them
/// below it, interpolated between neighbours; a table of one value or none gives `p` back.
/// Ties rank at their lowest place, so a head that says the same for everything never exceeds a
/// high β by its ties alone.
pub fn rank_of(table: &[f32], p: f32) -> f32 {
    if table.len() < 2 {
        return p;
    }
    let i = table.partition_point(|&q| q < p);
    let last = (table.len() - 1) as f32;
    if i == 0 {
        return 0.0;
    }
    if i == table.len() {
        return 1.0;
    }
    let (lo, hi) = (table[i - 1], table[i]);
    let within = if hi > lo { (p - lo) / (hi - lo) } else { 0.0 };
    ((i - 1) as f32 + within) / last
}

/// Loads `weights` into `vs`, whose model was built as `network`/`architecture`/`input_size`.
pub fn load_into(
    vs: &mut VarStore,
    network: &str,
    architecture: Arch,
    input_size: i64,
    weights: &Path,
) -> Result<CheckpointMeta, CheckpointError> {
    let Sidecar { meta, sha256 } = read_sidecar(weights)?;
    let mismatch = |why: String| CheckpointError::Mismatch { path: weights.to_path_buf(), why };
    if meta.network != network || meta.architecture != architecture || meta.input_size != input_size
    {
        return Err(mismatch(format!(
            "file holds {} {:?} at {}×{}, model is {network} {architecture:?} at {input_size}×{input_size}",
            meta.network, meta.architecture, meta.input_size, meta.input_size
        )));
    }
    let found = ms3l_formats::digest::sha256_file(weights)
        .map_err(|source| CheckpointError::Io { path: weights.to_path_buf(), source })?;
    if found != sha256 {
        return Err(CheckpointError::Digest {
            path: weights.to_path_buf(),
            why: format!("SHA-256 {found}, the sidecar says {sha256}"),
        });
    }
    // Installed models are swapped in by rename, never rewritten, so the file read next is the
    // one just hashed.
    let tensors = tch::Tensor::read_safetensors(weights).map_err(|e| CheckpointError::Corrupt {
        path: weights.to_path_buf(),
        why: e.to_string(),
    })?;
    let file: BTreeMap<String, tch::Tensor> = tensors.into_iter().collect();
    let vars = vs.variables();
    for (name, var) in &vars {
        match file.get(name) {
            None => return Err(mismatch(format!("tensor {name} missing"))),
            Some(t) if t.size() != var.size() => {
                return Err(mismatch(format!(
                    "tensor {name} is {:?}, model has {:?}",
                    t.size(),
                    var.size()
                )));
            }
            Some(_) => {}
        }
    }
    if let Some(extra) = file.keys().find(|k| !vars.contains_key(*k)) {
        return Err(mismatch(format!("unexpected tensor {extra}")));
    }
    tch::no_grad(|| {
        for (name, mut var) in vars {
            var.copy_(&file[&name]);
        }
    });
    Ok(meta)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_place_a_probability_among_the_training_frames() {
        let p: Vec<f32> = (0..=100).map(|k| k as f32 / 100.0).rev().collect();
        let t = rank_table(&p);
        assert_eq!(t.len(), 101);
        assert!(t.windows(2).all(|w| w[0] <= w[1]));
        assert!((rank_of(&t, 0.995) - 0.995).abs() < 1e-4);
        assert_eq!((rank_of(&t, -1.0), rank_of(&t, 2.0)), (0.0, 1.0));
        // Thinned to RANK_TABLE quantiles: a uniform sample ranks as its value.
        let many: Vec<f32> = (0..20_000).map(|k| k as f32 / 19_999.0).collect();
        let t = rank_table(&many);
        assert_eq!(t.len(), RANK_TABLE);
        assert!((rank_of(&t, 0.25) - 0.25).abs() < 2e-3);
        // A head that says 0.999 for everything: its ties rank lowest.
        let flat = rank_table(&[0.999; 50]);
        assert_eq!(rank_of(&flat, 0.999), 0.0);
        assert_eq!(rank_of(&[], 0.7), 0.7);
    }
    use crate::nets::NavNet;
    use tch::{Device, Kind, Tensor};

    fn meta(arch: Arch, input: i64) -> CheckpointMeta {
        CheckpointMeta {
            format: FORMAT_VERSION,
            network: "navigation".into(),
            architecture: arch,
            preset: "code".into(),
            input_size: input,
            iteration: 2,
            datasets: vec!["runs/d0".into(), "runs/d1".into()],
            validation_losses: BTreeMap::from([("nav_mse".into(), 0.012)]),
            record_ranks: vec![],
        }
    }

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ms3l-ckpt-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn round_trip_gives_identical_outputs() {
        let d = dir("rt");
        let path = d.join("nav.safetensors");
        tch::manual_seed(1);
        let vs = VarStore::new(Device::Cpu);
        let net = NavNet::new(&vs.root(), Arch::Code, 64);
        save(&vs, &meta(Arch::Code, 64), &path).unwrap();
        let x = Tensor::rand([2, 3, 64, 64], (Kind::Float, Device::Cpu));
        let (a, _) = net.forward_t(&x, false);

        tch::manual_seed(2);
        let mut other = VarStore::new(Device::Cpu);
        let net2 = NavNet::new(&other.root(), Arch::Code, 64);
        assert!(!net2.forward_t(&x, false).0.allclose(&a, 1e-6, 1e-6, false));
        let m = load_into(&mut other, "navigation", Arch::Code, 64, &path).unwrap();
        assert_eq!(m, meta(Arch::Code, 64));
        let (b, _) = net2.forward_t(&x, false);
        assert_eq!(f64::try_from((a - b).abs().max()).unwrap(), 0.0);
        std::fs::remove_dir_all(d).unwrap();
    }

    /// Rewrites the sidecar's digest to match the weights as they are now.
    fn redigest(path: &Path) {
        let text = std::fs::read_to_string(sidecar(path)).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["sha256"] = ms3l_formats::digest::sha256_file(path).unwrap().into();
        std::fs::write(sidecar(path), v.to_string()).unwrap();
    }

    #[test]
    fn corrupt_or_mismatched_files_leave_the_model_alone() {
        let d = dir("bad");
        let path = d.join("nav.safetensors");
        let vs = VarStore::new(Device::Cpu);
        let _net = NavNet::new(&vs.root(), Arch::Code, 64);
        save(&vs, &meta(Arch::Code, 64), &path).unwrap();

        let mut target = VarStore::new(Device::Cpu);
        let net = NavNet::new(&target.root(), Arch::Code, 64);
        let x = Tensor::rand([1, 3, 64, 64], (Kind::Float, Device::Cpu));
        let before = net.forward_t(&x, false).0;
        let unchanged =
            |net: &NavNet| net.forward_t(&x, false).0.allclose(&before, 0.0, 0.0, false);

        // Another input size in the sidecar.
        let e = load_into(&mut target, "navigation", Arch::Code, 128, &path).unwrap_err();
        assert!(matches!(e, CheckpointError::Mismatch { .. }), "{e}");
        // A flipped bit inside a weight (past the safetensors header): still a valid file, only
        // the digest can tell.
        let good = std::fs::read(&path).unwrap();
        let mut flipped = good.clone();
        let at = flipped.len() - 100;
        flipped[at] ^= 0x04;
        std::fs::write(&path, &flipped).unwrap();
        assert!(tch::Tensor::read_safetensors(&path).is_ok(), "the flipped file still parses");
        let e = load_into(&mut target, "navigation", Arch::Code, 64, &path).unwrap_err();
        assert!(matches!(e, CheckpointError::Digest { .. }), "{e}");
        assert!(unchanged(&net));
        // Truncated weights: caught by the digest; and with a sidecar re-digested to match, by
        // libtorch.
        std::fs::write(&path, &good[..good.len() / 2]).unwrap();
        let e = load_into(&mut target, "navigation", Arch::Code, 64, &path).unwrap_err();
        assert!(matches!(e, CheckpointError::Digest { .. }), "{e}");
        redigest(&path);
        let e = load_into(&mut target, "navigation", Arch::Code, 64, &path).unwrap_err();
        assert!(matches!(e, CheckpointError::Corrupt { .. }), "{e}");
        assert!(unchanged(&net));
        // Weights of another architecture under a lying (but re-digested) sidecar.
        let paper = VarStore::new(Device::Cpu);
        let _p = NavNet::new(&paper.root(), Arch::Paper, 64);
        paper.save(&path).unwrap();
        redigest(&path);
        let e = load_into(&mut target, "navigation", Arch::Code, 64, &path).unwrap_err();
        assert!(e.to_string().contains("fc5.weight"), "{e}");
        assert!(unchanged(&net));
        // A sidecar of the previous format (no digest) is named as such.
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(sidecar(&path)).unwrap()).unwrap();
        v["format"] = 1.into();
        v.as_object_mut().unwrap().remove("sha256");
        std::fs::write(sidecar(&path), v.to_string()).unwrap();
        let e = read_meta(&path).unwrap_err().to_string();
        assert!(e.contains("format 1") && e.contains("digest"), "{e}");
        // A broken sidecar.
        std::fs::write(sidecar(&path), "{ not json").unwrap();
        assert!(matches!(read_meta(&path).unwrap_err(), CheckpointError::BadSidecar { .. }));
        std::fs::remove_dir_all(d).unwrap();
    }
}
