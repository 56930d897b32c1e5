//! ms3l-learn: the networks and their training (libtorch) — the navigation CNN π_θn and the
//! recording head π_θr ([`nets`], behind [`policy::Policy`], which implements the control step's
//! `Networks`), the optimiser, training on MCAP datasets, checkpoints, the retrain job the trainer
//! and the experiment share, scoring on a fixed held-out set, and the choice of device.
//!
//! Module graph (no cycles): `nets` is the leaf; `checkpoint` and `optim` use it; `policy` loads
//! and saves through `checkpoint`; `batch` puts a sample set on the device; `train` uses `batch`,
//! `optim` and `policy`; `retrain` runs `train` into checkpoints;
//! `heldout` scores a `policy` through `batch`.

pub mod batch;
pub mod checkpoint;
pub mod device;
pub mod heldout;
pub mod nets;
pub mod optim;
pub mod policy;
pub mod retrain;
pub mod train;
