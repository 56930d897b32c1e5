//! The learned pair π_θn + π_θr as one unit: built, saved and loaded together, run on one device.

use std::path::{Path, PathBuf};

use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use crate::checkpoint::{self, CheckpointError, CheckpointMeta};
use crate::nets::{Arch, NavNet, RecordHead};

/// π_θn's weights inside a checkpoint folder (sidecar `nav.json`).
pub const NAV_FILE: &str = "nav.safetensors";
/// π_θr's weights inside a checkpoint folder (sidecar `record.json`).
pub const RECORD_FILE: &str = "record.safetensors";

/// π_θn and π_θr, each in its own `VarStore` (so each has its own optimiser), on one device.
#[derive(Debug)]
pub struct Policy {
    /// π_θn's variables.
    pub nav_vs: VarStore,
    /// π_θn, the navigation CNN.
    pub nav: NavNet,
    /// π_θr's variables.
    pub record_vs: VarStore,
    /// π_θr, the recording head on π_θn's fc5 features.
    pub head: RecordHead,
    /// The head's rank table (`checkpoint::rank_table`, logits): when not empty, the p_record
    /// the control step sees is the rank of the head's logit among the frames it was trained on.
    pub record_ranks: Vec<f32>,
}

/// The two halves of a checkpoint folder must come from one training run.
fn same_pair(
    nav: &CheckpointMeta,
    record: &CheckpointMeta,
    dir: &Path,
) -> Result<(), CheckpointError> {
    if nav.iteration != record.iteration
        || nav.preset != record.preset
        || nav.datasets != record.datasets
    {
        return Err(CheckpointError::Mismatch {
            path: dir.join(RECORD_FILE),
            why: format!(
                "the recording head (iteration {}, preset {}) is not from the run of the navigation \
                 net (iteration {}, preset {})",
                record.iteration, record.preset, nav.iteration, nav.preset
            ),
        });
    }
    Ok(())
}

impl Policy {
    /// Fresh weights (libtorch's default initialisation, seeded by `tch::manual_seed`).
    pub fn new(arch: Arch, input: i64, device: Device) -> Self {
        let nav_vs = VarStore::new(device);
        let nav = NavNet::new(&nav_vs.root(), arch, input);
        let record_vs = VarStore::new(device);
        let head = RecordHead::new(&record_vs.root(), arch);
        Self { nav_vs, nav, record_vs, head, record_ranks: Vec::new() }
    }

    /// The architecture of both networks.
    pub fn arch(&self) -> Arch {
        self.nav.arch
    }

    /// Side of the square input image (px).
    pub fn input(&self) -> i64 {
        self.nav.input
    }

    /// Where the weights live and the forward passes run.
    pub fn device(&self) -> Device {
        self.nav_vs.device()
    }

    /// Loads `dir/nav.safetensors` and `dir/record.safetensors`, building the networks their
    /// sidecars describe. Any problem is an error and nothing of the caller's changes.
    pub fn load(dir: &Path, device: Device) -> Result<(Self, CheckpointMeta), CheckpointError> {
        let nav_path = dir.join(NAV_FILE);
        let meta = checkpoint::read_meta(&nav_path)?;
        let mut policy = Policy::new(meta.architecture, meta.input_size, device);
        checkpoint::load_into(
            &mut policy.nav_vs,
            "navigation",
            meta.architecture,
            meta.input_size,
            &nav_path,
        )?;
        let record = checkpoint::load_into(
            &mut policy.record_vs,
            "recording",
            meta.architecture,
            meta.input_size,
            &dir.join(RECORD_FILE),
        )?;
        same_pair(&meta, &record, dir)?;
        policy.record_ranks = record.record_ranks;
        Ok((policy, meta))
    }

    /// Loads weights into this policy in place (warm start); shapes must match.
    pub fn load_weights(&mut self, dir: &Path) -> Result<CheckpointMeta, CheckpointError> {
        let (arch, input) = (self.arch(), self.input());
        // Load into a scratch copy first so a bad record file cannot leave a half-updated pair.
        let mut scratch = Policy::new(arch, input, self.device());
        let meta = checkpoint::load_into(
            &mut scratch.nav_vs,
            "navigation",
            arch,
            input,
            &dir.join(NAV_FILE),
        )?;
        let record = checkpoint::load_into(
            &mut scratch.record_vs,
            "recording",
            arch,
            input,
            &dir.join(RECORD_FILE),
        )?;
        same_pair(&meta, &record, dir)?;
        self.record_ranks = record.record_ranks;
        self.nav_vs.copy(&scratch.nav_vs).map_err(|e| CheckpointError::Corrupt {
            path: dir.join(NAV_FILE),
            why: e.to_string(),
        })?;
        self.record_vs.copy(&scratch.record_vs).map_err(|e| CheckpointError::Corrupt {
            path: dir.join(RECORD_FILE),
            why: e.to_string(),
        })?;
        Ok(meta)
    }

    /// Writes both networks with their sidecars into `dir`; returns the two paths.
    pub fn save(
        &self,
        dir: &Path,
        meta: &CheckpointMeta,
    ) -> Result<(PathBuf, PathBuf), CheckpointError> {
        // Both files are written into a sibling folder that then replaces `dir`, so a reader (the
        // inference process hot-reloading) never sees a new navigation net with an old head.
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| CheckpointError::Io { path, source }
        };
        let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("model");
        let partial = dir.with_file_name(format!(".{name}.partial-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&partial);
        std::fs::create_dir_all(&partial).map_err(io(&partial))?;
        let nav_meta =
            CheckpointMeta { network: "navigation".into(), record_ranks: vec![], ..meta.clone() };
        let record_meta = CheckpointMeta {
            network: "recording".into(),
            record_ranks: self.record_ranks.clone(),
            ..meta.clone()
        };
        checkpoint::save(&self.nav_vs, &nav_meta, &partial.join(NAV_FILE))?;
        checkpoint::save(&self.record_vs, &record_meta, &partial.join(RECORD_FILE))?;
        if dir.exists() {
            // One atomic exchange: at every instant `dir` holds the complete old pair or the
            // complete new one (two renames left a moment with no folder at all).
            exchange(&partial, dir).map_err(io(dir))?;
            let _ = std::fs::remove_dir_all(&partial);
        } else {
            std::fs::rename(&partial, dir).map_err(io(dir))?;
        }
        if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::File::open(parent).and_then(|d| d.sync_all()).map_err(io(parent))?;
        }
        Ok((dir.join(NAV_FILE), dir.join(RECORD_FILE)))
    }

    /// Evaluation-mode forward of a [N, 3, S, S] batch in [0, 1]: (actions [N, 2], p_record [N]).
    pub fn act(&self, x: &Tensor) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let (action, fc5) = self.nav.forward_t(x, false);
            (action, self.head.probability(&fc5).squeeze_dim(1))
        })
    }

    /// One HWC RGB8 image of the input size → (v, ω, p_record), p_record ranked when the head
    /// has a rank table.
    /// An image that is not input × input × 3 bytes is an error.
    pub fn act_on_image(&self, hwc: &[u8]) -> Result<([f32; 2], f32), tch::TchError> {
        let s = self.input();
        if hwc.len() != (s * s * 3) as usize {
            return Err(tch::TchError::Shape(format!(
                "act_on_image: {} bytes for a {s}×{s}×3 input",
                hwc.len()
            )));
        }
        // No Rust allocation per frame (tch boxes every shape given to view/reshape, and
        // `try_from` builds Vecs): the image is wrapped in place and the outputs copied into
        // arrays. The blob lives only until `to_kind` has copied it.
        // SAFETY: `hwc` holds exactly 1·s·s·3 bytes, contiguous, and outlives `x`'s source.
        let x = unsafe {
            Tensor::f_from_blob(hwc.as_ptr(), &[1, s, s, 3], &[], Kind::Uint8, Device::Cpu)?
        }
        .permute([0, 3, 1, 2])
        .to_device(self.device())
        .to_kind(Kind::Float)
            / 255.0;
        // The head's probability, or the rank of its logit among its training frames'.
        let ranked = !self.record_ranks.is_empty();
        let (a, score) = tch::no_grad(|| {
            let (action, fc5) = self.nav.forward_t(&x, false);
            let score =
                if ranked { self.head.forward_t(&fc5, false) } else { self.head.probability(&fc5) };
            (action, score)
        });
        let (mut action, mut record) = ([0f32; 2], [0f32; 1]);
        a.to_device(Device::Cpu).contiguous().f_copy_data(&mut action, 2)?;
        score.to_device(Device::Cpu).contiguous().f_copy_data(&mut record, 1)?;
        let p = if ranked { checkpoint::rank_of(&self.record_ranks, record[0]) } else { record[0] };
        Ok((action, p))
    }
}

/// Swaps two paths atomically (`renameat2(RENAME_EXCHANGE)`, Linux ≥ 3.15).
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        std::ffi::CString::new(p.as_os_str().as_bytes())
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))
    };
    let (a, b) = (c(a)?, c(b)?);
    // SAFETY: both are valid NUL-terminated paths; renameat2 only reads them.
    let rc = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            a.as_ptr(),
            libc::AT_FDCWD,
            b.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if rc == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
}

impl ms3l_policy::control::Networks for Policy {
    fn input_side(&self) -> usize {
        self.input() as usize
    }

    fn act_on_image(&self, hwc: &[u8]) -> Result<([f32; 2], f32), ms3l_policy::control::NetError> {
        Policy::act_on_image(self, hwc).map_err(Into::into)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    #[test]
    fn a_reader_always_finds_a_complete_pair_while_the_folder_is_replaced() {
        let root = std::env::temp_dir().join(format!("ms3l-swap-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let dir = root.join("model");
        let policy = Policy::new(Arch::Code, 16, Device::Cpu);
        let meta = |iteration| CheckpointMeta {
            format: checkpoint::FORMAT_VERSION,
            network: String::new(),
            architecture: Arch::Code,
            preset: "code".into(),
            input_size: 16,
            iteration,
            datasets: Vec::new(),
            validation_losses: Default::default(),
            record_ranks: vec![],
        };
        policy.save(&dir, &meta(0)).unwrap();
        let done = AtomicBool::new(false);
        std::thread::scope(|s| {
            let reader = s.spawn(|| {
                let mut looks = 0u32;
                while !done.load(Ordering::Relaxed) {
                    // Both sidecars must be there and name the same iteration.
                    let nav = checkpoint::read_meta(&dir.join(NAV_FILE));
                    let rec = checkpoint::read_meta(&dir.join(RECORD_FILE));
                    match (nav, rec) {
                        (Ok(n), Ok(r)) => assert!(r.iteration >= n.iteration, "{n:?} {r:?}"),
                        (n, r) => panic!("look {looks}: incomplete folder: {n:?} {r:?}"),
                    }
                    looks += 1;
                }
                looks
            });
            for i in 1..=40 {
                policy.save(&dir, &meta(i)).unwrap();
            }
            done.store(true, Ordering::Relaxed);
            assert!(reader.join().unwrap() > 0);
        });
        assert_eq!(checkpoint::read_meta(&dir.join(NAV_FILE)).unwrap().iteration, 40);
        // Nothing left behind but the model folder.
        let names: Vec<_> =
            std::fs::read_dir(&root).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["model"]);
        std::fs::remove_dir_all(root).unwrap();
    }
}
