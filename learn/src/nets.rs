//! The navigation policy π_θn and the recording policy π_θr (tch).
//!
//! - `paper`: the text of §III — conv3×3 64, conv3×3 64, max-pool 2, conv3×3 128, conv3×3 128,
//!   fc 256 (fc5), fc 2, tanh; ReLU everywhere. Taken literally, at 128×128 the fc layer sees
//!   64·64·128 = 524,288 features (134 M weights): the text has no second pool.
//! - `code`: the authors' `tf_model.py` — four conv3×3 (64, 64, 128, 128), each followed by a 2×2
//!   max-pool, fc 256 (fc5) + dropout, fc 2, tanh (8·8·128 = 8,192 features at 128×128).
//!
//! Inputs are NCHW float RGB in [0, 1]; outputs are the normalised action (v, ω) ∈ [-1, 1] and
//! the fc5 features the recording head reads.

use tch::Tensor;
use tch::nn::{self, ModuleT};

pub use ms3l_policy::arch::Arch;

/// `x·Wᵀ + b` as one libtorch `linear` (addmm); `nn::Linear`'s own forward is a matmul and a
/// separate add.
fn linear(layer: &nn::Linear, x: &Tensor) -> Tensor {
    x.linear(&layer.ws, layer.bs.as_ref())
}

/// The same [N, C, H, W] tensor with its channels stored innermost. libtorch's CPU convolutions
/// run about 1.5× faster on that layout (measured: one training step of the `code` net, batch 64,
/// 64 px, 2 threads), and every layer after the first keeps it; `flatten` still reads C, H, W in
/// order, so fc5 sees the same features.
fn channels_last(x: &Tensor) -> Tensor {
    if x.dim() == 4 {
        x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
    } else {
        x.shallow_clone()
    }
}

fn conv(vs: nn::Path, i: i64, o: i64) -> nn::Conv2D {
    nn::conv2d(vs, i, o, 3, nn::ConvConfig { padding: 1, ..Default::default() })
}

/// π_θn. Parameter names (`conv1.weight`, …, `fc5.bias`, `out.weight`) match `tests/parity.py`.
#[derive(Debug)]
pub struct NavNet {
    /// The layer layout.
    pub arch: Arch,
    /// Side of the square input image (px); fixes fc5's input width.
    pub input: i64,
    conv1: nn::Conv2D,
    conv2: nn::Conv2D,
    conv3: nn::Conv2D,
    conv4: nn::Conv2D,
    fc5: nn::Linear,
    out: nn::Linear,
}

impl NavNet {
    /// Freshly initialised weights under `vs`, for `input`×`input` images.
    pub fn new(vs: &nn::Path, arch: Arch, input: i64) -> Self {
        Self {
            arch,
            input,
            conv1: conv(vs / "conv1", 3, 64),
            conv2: conv(vs / "conv2", 64, 64),
            conv3: conv(vs / "conv3", 64, 128),
            conv4: conv(vs / "conv4", 128, 128),
            fc5: nn::linear(vs / "fc5", arch.flat_features(input), 256, Default::default()),
            out: nn::linear(vs / "out", 256, 2, Default::default()),
        }
    }

    /// (action [N, 2] in [-1, 1], fc5 features [N, 256]).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> (Tensor, Tensor) {
        let x = channels_last(x);
        let x = match self.arch {
            Arch::Paper => {
                let x = x.apply(&self.conv1).relu().apply(&self.conv2).relu().max_pool2d_default(2);
                x.apply(&self.conv3).relu().apply(&self.conv4).relu()
            }
            Arch::Code => x
                .apply(&self.conv1)
                .relu()
                .max_pool2d_default(2)
                .apply(&self.conv2)
                .relu()
                .max_pool2d_default(2)
                .apply(&self.conv3)
                .relu()
                .max_pool2d_default(2)
                .apply(&self.conv4)
                .relu()
                .max_pool2d_default(2),
        };
        let fc5 = linear(&self.fc5, &x.flatten(1, -1)).relu();
        let action = linear(&self.out, &fc5.dropout(self.arch.dropout(), train)).tanh();
        (action, fc5)
    }
}

/// π_θr: fc → ReLU → (dropout) → fc 1, a logit; p_record = sigmoid(logit).
#[derive(Debug)]
pub struct RecordHead {
    /// Decides the hidden width (256 paper, 200 code) and the dropout.
    pub arch: Arch,
    hidden: nn::Linear,
    out: nn::Linear,
}

impl RecordHead {
    /// Freshly initialised weights under `vs`, reading the 256 fc5 features of π_θn.
    pub fn new(vs: &nn::Path, arch: Arch) -> Self {
        Self {
            arch,
            hidden: nn::linear(vs / "hidden", 256, arch.record_hidden(), Default::default()),
            out: nn::linear(vs / "out", arch.record_hidden(), 1, Default::default()),
        }
    }

    /// Logits [N, 1].
    pub fn forward_t(&self, fc5: &Tensor, train: bool) -> Tensor {
        linear(&self.out, &linear(&self.hidden, fc5).relu().dropout(self.arch.dropout(), train))
    }

    /// p_record [N, 1].
    pub fn probability(&self, fc5: &Tensor) -> Tensor {
        linear(&self.out, &linear(&self.hidden, fc5).relu()).sigmoid()
    }
}

impl ModuleT for NavNet {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        NavNet::forward_t(self, xs, train).0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, nn::VarStore};

    #[test]
    fn shapes_and_ranges() {
        for arch in [Arch::Paper, Arch::Code] {
            let vs = VarStore::new(Device::Cpu);
            let size = if arch == Arch::Paper { 32 } else { 64 };
            let net = NavNet::new(&vs.root(), arch, size);
            let head = RecordHead::new(&(vs.root() / "record"), arch);
            let x = Tensor::rand([3, 3, size, size], (Kind::Float, Device::Cpu));
            let (a, f) = net.forward_t(&x, false);
            assert_eq!(a.size(), [3, 2]);
            assert_eq!(f.size(), [3, 256]);
            assert!(a.abs().max().double_value(&[]) <= 1.0);
            let p = head.probability(&f);
            assert_eq!(p.size(), [3, 1]);
            let (lo, hi) = (p.min().double_value(&[]), p.max().double_value(&[]));
            assert!((0.0..=1.0).contains(&lo) && hi <= 1.0);
        }
        assert_eq!(Arch::Code.flat_features(128), 8192);
        assert_eq!(Arch::Paper.flat_features(128), 524_288);
    }
}
