//! Adam with L2 weight decay, as `torch.optim.Adam` computes it (decay added to the gradient, bias
//! correction, ε outside the square root), written with in-place libtorch ops and one reused buffer
//! per parameter, so a step allocates nothing. libtorch's C++ Adam (what `tch::nn::Adam` wraps) does
//! the same maths with two passes where this does one (`lerp_`) and a fresh tensor per parameter for
//! the denominator; on the `paper` net's 134 M-weight layer that is the difference between Rust
//! being slower and faster than PyTorch per training step (see the README).

use tch::nn::VarStore;
use tch::{COptimizer, Tensor};

/// Adam with L2 weight decay over one `VarStore`'s trainable variables (see the module doc).
pub struct Adam {
    params: Vec<Tensor>,
    exp_avg: Vec<Tensor>,
    exp_avg_sq: Vec<Tensor>,
    denom: Vec<Tensor>,
    weight_decay: Tensor,
    /// Learning rate; read at every step, so it may be changed between steps.
    pub lr: f64,
    /// Decay rate of the first-moment (gradient mean) estimate; 0.9.
    pub beta1: f64,
    /// Decay rate of the second-moment (squared gradient) estimate; 0.999.
    pub beta2: f64,
    /// Added to the denominator outside the square root, for numerical stability; 1e-8.
    pub eps: f64,
    /// Fixed at construction (its tensor is cached).
    wd: f64,
    steps: u64,
    /// Only for `zero_grad`: libtorch's sets gradients to None (as PyTorch's default does), so the
    /// backward pass writes fresh gradients instead of adding to zeroed ones.
    zeroer: COptimizer,
}

impl std::fmt::Debug for Adam {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Adam")
            .field("lr", &self.lr)
            .field("wd", &self.wd)
            .field("steps", &self.steps)
            .finish()
    }
}

impl Adam {
    /// Over the trainable variables of `vs`; β = (0.9, 0.999), ε = 1e-8 as in PyTorch.
    pub fn new(vs: &VarStore, lr: f64, weight_decay: f64) -> Result<Self, tch::TchError> {
        let params: Vec<Tensor> = vs.trainable_variables();
        let mut zeroer = COptimizer::sgd(0.0, 0.0, 0.0, 0.0, false)?;
        for p in &params {
            zeroer.add_parameters(p, 0)?;
        }
        let zeros = |p: &Tensor| p.zeros_like();
        Ok(Self {
            exp_avg: params.iter().map(zeros).collect(),
            exp_avg_sq: params.iter().map(zeros).collect(),
            denom: params.iter().map(zeros).collect(),
            weight_decay: Tensor::from(weight_decay as f32).to_device(vs.device()),
            params,
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            wd: weight_decay,
            steps: 0,
            zeroer,
        })
    }

    /// Clears the gradients by leaving them undefined (PyTorch's `set_to_none`), not by zeroing.
    pub fn zero_grad(&mut self) -> Result<(), tch::TchError> {
        self.zeroer.zero_grad()
    }

    /// One update. The gradients are consumed: their buffers are reused as scratch (scaled in
    /// place), so read or clip them before `step`, and call `zero_grad` before the next backward.
    pub fn step(&mut self) {
        self.steps += 1;
        let t = self.steps as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        let step_size = self.lr / bias1;
        let grad_scale = (1.0 - self.beta2).sqrt();
        tch::no_grad(|| {
            for i in 0..self.params.len() {
                let mut g = self.params[i].grad();
                if !g.defined() {
                    continue;
                }
                if self.wd != 0.0 {
                    // g ← g + wd·p, in the gradient's own storage (it is discarded next step).
                    let _ = g.addcmul_(&self.params[i], &self.weight_decay);
                }
                let _ = self.exp_avg[i].lerp_(&g, 1.0 - self.beta1);
                // v ← β₂v + (1 − β₂)g², as β₂v + (√(1 − β₂)g)².
                let _ = g.g_mul_scalar_(grad_scale);
                let _ = self.exp_avg_sq[i].g_mul_scalar_(self.beta2);
                let _ = self.exp_avg_sq[i].addcmul_(&g, &g);
                // p ← p − s·m / (√v / √bias₂ + ε), with the −1/s folded into the denominator.
                let d = &mut self.denom[i];
                let _ = self.exp_avg_sq[i].sqrt_out(d);
                let _ = d.g_mul_scalar_(-1.0 / (bias2_sqrt * step_size));
                let _ = d.g_add_scalar_(-self.eps / step_size);
                let _ = self.params[i].addcdiv_(&self.exp_avg[i], d);
            }
        });
    }

    /// zero_grad, backward, step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<(), tch::TchError> {
        self.zero_grad()?;
        loss.f_backward()?;
        self.step();
        Ok(())
    }

    /// Updates taken so far: Adam's t, which drives the bias correction.
    pub fn steps(&self) -> u64 {
        self.steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{Arch, NavNet};
    use tch::Kind;
    use tch::nn::{self, OptimizerConfig};
    use tch::{Device, Reduction};

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        f64::try_from((a - b).abs().max().to_kind(Kind::Double)).unwrap()
    }

    #[test]
    fn matches_libtorchs_adam_step_for_step() {
        tch::manual_seed(4);
        let x = Tensor::rand([8, 3, 32, 32], (Kind::Float, Device::Cpu));
        let y = Tensor::rand([8, 2], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let ours_vs = VarStore::new(Device::Cpu);
        let ours_net = NavNet::new(&ours_vs.root(), Arch::Code, 32);
        let mut theirs_vs = VarStore::new(Device::Cpu);
        let theirs_net = NavNet::new(&theirs_vs.root(), Arch::Code, 32);
        theirs_vs.copy(&ours_vs).unwrap();
        let mut ours = Adam::new(&ours_vs, 1e-3, 1e-4).unwrap();
        let mut theirs =
            nn::Adam { wd: 1e-4, ..Default::default() }.build(&theirs_vs, 1e-3).unwrap();
        let before: Vec<(String, Tensor)> =
            ours_vs.variables().into_iter().map(|(k, v)| (k, v.detach().copy())).collect();
        let theirs_vars = theirs_vs.variables();
        let ours_vars = ours_vs.variables();
        for _ in 0..5 {
            ours.zero_grad().unwrap();
            ours_net.forward_t(&x, false).0.mse_loss(&y, Reduction::Mean).backward();
            theirs.zero_grad();
            theirs_net.forward_t(&x, false).0.mse_loss(&y, Reduction::Mean).backward();
            // Both optimizers get the very same gradients: two backward passes may differ in the
            // last bit, and Adam turns a sign flip of a near-zero gradient into a full-size step.
            tch::no_grad(|| {
                for (name, p) in &ours_vars {
                    theirs_vars[name].grad().copy_(&p.grad());
                }
            });
            ours.step();
            theirs.step();
        }
        for (name, p) in &ours_vars {
            let q = &theirs_vars[name];
            let scale = f64::try_from(q.abs().max()).unwrap().max(1e-3);
            assert!(max_abs_diff(p, q) / scale < 1e-5, "{name}: {}", max_abs_diff(p, q));
        }
        // Every parameter moved (Adam's first steps are ≈ lr in size).
        for (name, b) in &before {
            assert!(max_abs_diff(&ours_vars[name], b) > 1e-4, "{name} did not move");
        }
        assert_eq!(ours.steps(), 5);
    }
}
