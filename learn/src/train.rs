//! Training π_θn and then π_θr (§III), seeded, on the CPU or a CUDA device.
//!
//! Navigation: Adam (preset learning rate, L2 weight decay 1e-4) on the imitation MSE; the `code`
//! preset adds 0.4·MSE(v, 1) and colour-randomises 30 % of each batch. Recording: the navigation
//! net just trained labels every recording sample with ε = [e > τ]; the head learns ε from the fc5
//! features with binary cross-entropy. 10 % of the data is held out for validation, in blocks of
//! one second (30 consecutive frames) because neighbouring frames are near copies and a per-frame
//! split would make the validation loss a training loss.

use std::time::Instant;

use ms3l_schemas::{TrainerPhase, TrainerStatus};
use tch::nn;
use tch::{Device, Kind, Reduction, Tensor};

use crate::batch::Batches;
use crate::optim::Adam;
use crate::policy::Policy;
use ms3l_formats::dataset::SampleSet;
use ms3l_formats::sample::LabelSource;
use ms3l_policy::config::SOURCE_BALANCE_RATIO;
pub use ms3l_policy::config::TrainConfig;
use ms3l_policy::objectives::{DeviationParams, deviation};

/// Frames per validation block (one second at 30 fps).
pub const VAL_BLOCK: usize = 30;

/// One epoch of one network.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpochStats {
    /// Epoch number, counted from 1 (0: a warm start's weights before any training).
    pub epoch: u32,
    /// Mean training loss over the epoch's batches (imitation loss for π_θn, BCE for π_θr).
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub train_loss: f64,
    /// NaN when nothing is held out.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub val_loss: f64,
    /// Recording head: fraction of validation samples whose ε it predicts (p > 0.5).
    pub val_accuracy: Option<f64>,
    /// These are the weights the network ends with (the best epoch after early stopping, else the
    /// last).
    pub kept: bool,
}

/// The epoch whose weights were kept.
pub fn kept(stats: &[EpochStats]) -> Option<&EpochStats> {
    stats.iter().find(|e| e.kept)
}

/// The outcome of `train`, written to `report.json`: sample counts and per-epoch losses of both
/// networks.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainReport {
    /// The device trained on, as tch prints it (`Cpu`, `Cuda(0)`).
    pub device: String,
    /// Navigation samples trained on.
    pub nav_train_samples: usize,
    /// Navigation samples held out for validation.
    pub nav_val_samples: usize,
    /// The operator's idle frames left out of the navigation data (`drop_idle`), before the
    /// split: the data's frames are these plus the trained and the validation samples.
    #[serde(default)]
    pub nav_idle_dropped: usize,
    /// The weight each π_s sample had in π_θn's loss (`balance_sources`; `None`: every sample 1).
    #[serde(default)]
    pub nav_sensor_weight: Option<f64>,
    /// π_θn, one entry per epoch run.
    pub nav: Vec<EpochStats>,
    /// Recording samples trained on.
    pub record_train_samples: usize,
    /// Recording samples held out for validation.
    pub record_val_samples: usize,
    /// Fraction of recording samples labelled ε = 1 by the new navigation net.
    pub epsilon_rate: f64,
    /// The τ of those labels.
    pub tau: f32,
    /// π_θr, one entry per epoch run.
    pub record: Vec<EpochStats>,
    /// Accuracy of always answering the majority class on the validation set.
    pub record_chance_accuracy: Option<f64>,
    /// Wall-clock time of both trainings (s), of the kept attempt.
    pub seconds: f64,
    /// Trainings run for this job: more than 1 when π_θn collapsed and was retrained with the
    /// next seed (see `retrain::COLLAPSE_FACTOR`).
    #[serde(default = "one")]
    pub attempts: u32,
}

fn one() -> u32 {
    1
}

impl TrainReport {
    /// The epoch of π_θn whose weights were kept.
    pub fn nav_kept(&self) -> Option<&EpochStats> {
        kept(&self.nav)
    }
    /// The epoch of π_θr whose weights were kept.
    pub fn record_kept(&self) -> Option<&EpochStats> {
        kept(&self.record)
    }
}

/// Training cannot go on: libtorch refused an operation or the data does not fit the networks.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A libtorch operation failed (shapes, device, memory).
    #[error("libtorch: {0}")]
    Tch(#[from] tch::TchError),
    /// The sample set's image side is not the networks' input side.
    #[error("{what} data has {side}×{side} images; the networks take {input}×{input}")]
    InputSize {
        /// Which data set.
        what: &'static str,
        /// The data's side (px).
        side: usize,
        /// The networks' side (px).
        input: i64,
    },
    /// Nothing to train on.
    #[error("{0} data is empty")]
    Empty(&'static str),
    /// `Hooks::stop` was set.
    #[error("stopped on request")]
    Stopped,
}

/// Progress reporting: the status callback gets a `TrainerStatus` after every batch (the trainer
/// publishes it; the CLI draws a progress bar from it).
#[derive(Default)]
pub struct Hooks<'a> {
    /// MS3L iteration, copied into every status.
    pub iteration: u32,
    /// Called after every batch.
    pub status: Option<&'a mut dyn FnMut(&TrainerStatus)>,
    /// Set (by a signal handler, say) to stop between two batches with `TrainError::Stopped`; the
    /// networks keep the weights of the last optimizer step and nothing is saved.
    pub stop: Option<&'a std::sync::atomic::AtomicBool>,
}

/// What training one network produced.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkTraining {
    /// One entry per epoch run; the kept one is marked.
    pub stats: Vec<EpochStats>,
    /// Samples trained on.
    pub train_samples: usize,
    /// Samples held out for validation.
    pub val_samples: usize,
    /// The weight of a π_s sample in the loss (`balance_sources` applied), else `None`.
    pub sensor_weight: Option<f64>,
}

/// What training the recording head produced, with its labels' statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordTraining {
    /// Epochs and sample counts.
    pub network: NetworkTraining,
    /// Fraction of recording samples labelled ε = 1 by the navigation net.
    pub epsilon_rate: f64,
    /// The τ of ε = [e > τ] (the profile's, or its quantile of e).
    pub tau: f32,
    /// Accuracy of always answering the validation set's majority class (`None`: no validation).
    pub chance_accuracy: Option<f64>,
}

impl Hooks<'_> {
    fn check_stop(&self) -> Result<(), TrainError> {
        match self.stop {
            Some(flag) if flag.load(std::sync::atomic::Ordering::Relaxed) => {
                Err(TrainError::Stopped)
            }
            _ => Ok(()),
        }
    }

    fn emit(&mut self, s: TrainerStatus) {
        if let Some(cb) = self.status.as_mut() {
            cb(&s);
        }
    }
}

/// SplitMix64: a small seeded generator for shuffles and splits.
#[derive(Debug, Clone)]
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = (self.next() % (i as u64 + 1)) as usize;
            v.swap(i, j);
        }
    }
}

/// (train, validation) sample indices: whole blocks of `VAL_BLOCK` frames of one episode go to
/// validation, `fraction` of the blocks (rounded up), never all of them.
pub fn split(set: &SampleSet, fraction: f64, seed: u64) -> (Vec<i64>, Vec<i64>) {
    let mut blocks: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    for i in 1..=set.len() {
        if i == set.len() || set.episode[i] != set.episode[start] || i - start == VAL_BLOCK {
            blocks.push((start, i));
            start = i;
        }
    }
    let n_val = if fraction <= 0.0 || blocks.len() < 2 {
        0
    } else {
        ((blocks.len() as f64 * fraction).ceil() as usize).min(blocks.len() - 1)
    };
    let mut order: Vec<usize> = (0..blocks.len()).collect();
    Rng(seed ^ 0x5a17).shuffle(&mut order);
    let mut is_val = vec![false; blocks.len()];
    for &b in &order[..n_val] {
        is_val[b] = true;
    }
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (b, &(s, e)) in blocks.iter().enumerate() {
        let dst = if is_val[b] { &mut val } else { &mut train };
        dst.extend((s..e).map(|i| i as i64));
    }
    (train, val)
}

/// Colour randomisation of a random `fraction` of the batch: brightness, contrast and per-channel
/// gain, clamped to [0, 1].
fn augment(x: &Tensor, fraction: f64) -> Tensor {
    if fraction <= 0.0 {
        return x.shallow_clone();
    }
    let (b, dev) = (x.size()[0], x.device());
    let opts = (Kind::Float, dev);
    let pick = Tensor::rand([b, 1, 1, 1], opts).lt(fraction).to_kind(Kind::Float);
    let brightness = (Tensor::rand([b, 1, 1, 1], opts) - 0.5) * 0.4;
    let contrast = Tensor::rand([b, 1, 1, 1], opts) * 0.6 + 0.7;
    let gain = Tensor::rand([b, 3, 1, 1], opts) * 0.3 + 0.85;
    let mean = x.mean_dim([1i64, 2, 3].as_slice(), true, Kind::Float);
    let changed = (((x - &mean) * contrast + &mean) * gain + brightness).clamp(0.0, 1.0);
    &pick * changed + (1.0 - &pick) * x
}

/// Mirror augmentation of a random `fraction` of the batch: the image flipped left for right and
/// ω negated, the world seen in a mirror and the turn that goes with it (v unchanged).
pub fn mirror(x: &Tensor, y: &Tensor, fraction: f64) -> (Tensor, Tensor) {
    if fraction <= 0.0 {
        return (x.shallow_clone(), y.shallow_clone());
    }
    let (b, dev) = (x.size()[0], x.device());
    let pick = Tensor::rand([b], (Kind::Float, dev)).lt(fraction).to_kind(Kind::Float);
    let px = pick.view([b, 1, 1, 1]);
    let flipped = x.flip([3]);
    let xm = &px * flipped + (1.0 - &px) * x;
    // ω's sign per sample: −1 where flipped, +1 elsewhere; v keeps its sign.
    let sign = Tensor::stack(&[Tensor::ones([b], (Kind::Float, dev)), 1.0 - 2.0 * &pick], 1);
    (xm, y * sign)
}

/// Shift augmentation: every sample of the batch moved by its own random whole number of pixels
/// in [−`max`, `max`] along each axis, the edge pixels repeated into the gap (the camera a little
/// off its mount; the label kept).
pub fn shift(x: &Tensor, max: i64) -> Result<Tensor, tch::TchError> {
    if max <= 0 {
        return Ok(x.shallow_clone());
    }
    let size = x.size();
    let (b, c, h, w) = (size[0], size[1], size[2], size[3]);
    let dev = x.device();
    let padded = x.f_replication_pad2d([max, max, max, max])?;
    // Two gathers, one per axis, each sample with its own offset: no per-sample loop.
    let offsets = |shape: [i64; 4]| Tensor::randint(2 * max + 1, shape, (Kind::Int64, dev));
    let (dy, dx) = (offsets([b, 1, 1, 1]), offsets([b, 1, 1, 1]));
    let rows = Tensor::arange(h, (Kind::Int64, dev)).view([1, 1, h, 1]) + dy;
    let padded = padded.f_gather(2, &rows.expand([b, c, h, w + 2 * max], false), false)?;
    let cols = Tensor::arange(w, (Kind::Int64, dev)).view([1, 1, 1, w]) + dx;
    padded.f_gather(3, &cols.expand([b, c, h, w], false), false)
}

/// The imitation loss: MSE, plus `forward_weight`·MSE(v, 1) (the code preset).
pub fn nav_loss(pred: &Tensor, target: &Tensor, forward_weight: f64) -> Tensor {
    let mse = pred.mse_loss(target, Reduction::Mean);
    if forward_weight == 0.0 {
        return mse;
    }
    let v = pred.select(1, 0);
    mse + (v - 1.0).square().mean(Kind::Float) * forward_weight
}

/// [`nav_loss`] with a weight per sample (`weights` [B]): each sample's terms scaled by its
/// weight, summed and divided by B, so a sample of weight 1 counts as in [`nav_loss`].
pub fn weighted_nav_loss(
    pred: &Tensor,
    target: &Tensor,
    forward_weight: f64,
    weights: &Tensor,
) -> Tensor {
    let per_sample = (pred - target).square().mean_dim([1i64].as_slice(), false, Kind::Float);
    let per_sample = if forward_weight == 0.0 {
        per_sample
    } else {
        per_sample + (pred.select(1, 0) - 1.0).square() * forward_weight
    };
    (per_sample * weights).mean(Kind::Float)
}

/// The weight of a π_s sample under `balance_sources`: var(operator) / var(π_s) of the labels
/// of `indices` (total variance of (v, ω)), when π_s's exceeds the operator's more than
/// [`SOURCE_BALANCE_RATIO`] times; `None` otherwise (or with fewer than two samples of a source).
pub fn sensor_weight(set: &SampleSet, indices: &[i64]) -> Option<f64> {
    let spread = |source: LabelSource| -> Option<f64> {
        let labels: Vec<[f32; 2]> = indices
            .iter()
            .map(|&i| i as usize)
            .filter(|&i| set.sources[i] == source)
            .map(|i| set.labels[i])
            .collect();
        if labels.len() < 2 {
            return None;
        }
        let n = labels.len() as f64;
        let mut total = 0.0;
        for d in 0..2 {
            let mean = labels.iter().map(|l| f64::from(l[d])).sum::<f64>() / n;
            total += labels.iter().map(|l| (f64::from(l[d]) - mean).powi(2)).sum::<f64>() / n;
        }
        Some(total)
    };
    let (human, sensor) = (spread(LabelSource::Human)?, spread(LabelSource::Sensor)?);
    (human > 0.0 && sensor > SOURCE_BALANCE_RATIO * human).then(|| human / sensor)
}

/// Per-sample loss weights of `set` (π_s's samples at `sensor`, the rest 1) on `device`.
fn weights_of(set: &SampleSet, sensor: f64, device: Device) -> Tensor {
    let w: Vec<f32> = set
        .sources
        .iter()
        .map(|s| if *s == LabelSource::Sensor { sensor as f32 } else { 1.0 })
        .collect();
    Tensor::from_slice(&w).to_device(device)
}

/// Early stopping: keeps the weights of the best validation epoch, says when `patience` epochs
/// brought nothing better, puts those weights back at the end and marks the epoch kept.
struct EarlyStop {
    what: &'static str,
    /// `None` when off or when nothing is held out.
    patience: Option<u32>,
    best: (f64, u32),
    saved: Option<Vec<(String, Tensor)>>,
}

impl EarlyStop {
    fn new(what: &'static str, patience: Option<u32>, has_validation: bool) -> Self {
        Self {
            what,
            patience: patience.filter(|_| has_validation),
            best: (f64::INFINITY, 0),
            saved: None,
        }
    }

    /// Records an epoch's validation loss; true when training should stop.
    fn stop_after(&mut self, epoch: u32, val_loss: f64, vs: &nn::VarStore) -> bool {
        let Some(patience) = self.patience else { return false };
        if val_loss < self.best.0 {
            self.best = (val_loss, epoch);
            self.saved = Some(snapshot(vs));
        } else if epoch - self.best.1 >= patience {
            tracing::info!(epoch, best_epoch = self.best.1, "{}: early stop", self.what);
            return true;
        }
        false
    }

    /// Restores the best weights (when early stopping ran) and marks the epoch the network ends
    /// with: that one, else the last.
    fn finish(self, vs: &nn::VarStore, stats: &mut [EpochStats]) {
        let kept = match &self.saved {
            Some(saved) => {
                restore(vs, saved);
                if self.best.1 == 0 {
                    tracing::info!(
                        "{}: no epoch beat the warm start's weights; kept them",
                        self.what
                    );
                }
                Some(self.best.1)
            }
            None => stats.last().map(|e| e.epoch),
        };
        for e in stats.iter_mut() {
            e.kept = Some(e.epoch) == kept;
        }
    }
}

/// An exponential moving average of a network's weights, updated after every step: the
/// average of the last ~1 / (1 − decay) steps' weights, smoother than any one of them. The decay
/// ramps up as (1 + t) / (10 + t) over the first steps, so the average soon forgets the initial
/// weights.
struct WeightAverage {
    decay: f64,
    steps: u64,
    shadow: Vec<(String, Tensor)>,
}

impl WeightAverage {
    fn new(vs: &nn::VarStore, decay: f64) -> Option<Self> {
        (decay > 0.0).then(|| Self { decay, steps: 0, shadow: snapshot(vs) })
    }

    fn update(&mut self, vs: &nn::VarStore) {
        self.steps += 1;
        let t = self.steps as f64;
        let decay = self.decay.min((1.0 + t) / (10.0 + t));
        let vars = vs.variables();
        tch::no_grad(|| {
            for (k, s) in &mut self.shadow {
                let _ = s.lerp_(&vars[k.as_str()], 1.0 - decay);
            }
        });
    }

    /// Exchanges the network's weights and the average.
    fn swap(&mut self, vs: &nn::VarStore) {
        let vars = vs.variables();
        tch::no_grad(|| {
            for (k, s) in &mut self.shadow {
                let live = vars[k.as_str()].shallow_clone();
                let held = live.detach().copy();
                live.shallow_clone().copy_(s);
                s.copy_(&held);
            }
        });
    }
}

fn snapshot(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    vs.variables().into_iter().map(|(k, v)| (k, v.detach().copy())).collect()
}

fn restore(vs: &nn::VarStore, saved: &[(String, Tensor)]) {
    let vars = vs.variables();
    tch::no_grad(|| {
        for (k, t) in saved {
            vars[k].shallow_clone().copy_(t);
        }
    });
}

fn batches_of(indices: &[i64], batch: i64) -> impl Iterator<Item = &[i64]> {
    indices.chunks(batch.max(1) as usize)
}

/// Mean imitation MSE over `indices` in evaluation mode.
fn nav_val_loss(
    policy: &Policy,
    data: &Batches,
    indices: &[i64],
    batch: i64,
    weights: Option<&Tensor>,
) -> Result<f64, TrainError> {
    if indices.is_empty() {
        return Ok(f64::NAN);
    }
    let dev = policy.device();
    let mut sum = 0.0;
    tch::no_grad(|| -> Result<(), TrainError> {
        for chunk in batches_of(indices, batch) {
            let idx = Tensor::from_slice(chunk).to_device(dev);
            let (x, y) = data.get(&idx)?;
            let pred = policy.nav.forward_t(&x, false).0;
            sum += match weights {
                None => f64::try_from(pred.f_mse_loss(&y, Reduction::Sum)?)? / 2.0,
                Some(w) => {
                    let per_sample =
                        (&pred - &y).square().mean_dim([1i64].as_slice(), false, Kind::Float);
                    f64::try_from((per_sample * w.index_select(0, &idx)).sum(Kind::Float))?
                }
            };
        }
        Ok(())
    })?;
    Ok(sum / indices.len() as f64)
}

/// The data must exist and match the networks' input side (a forward on the wrong size would
/// abort inside libtorch).
fn check_set(what: &'static str, set: &SampleSet, policy: &Policy) -> Result<(), TrainError> {
    if set.is_empty() {
        return Err(TrainError::Empty(what));
    }
    if set.side as i64 != policy.input() {
        return Err(TrainError::InputSize { what, side: set.side, input: policy.input() });
    }
    Ok(())
}

/// Trains π_θn on `set` (warm start: whatever weights `policy` holds).
pub fn train_nav(
    policy: &mut Policy,
    set: &SampleSet,
    cfg: &TrainConfig,
    hooks: &mut Hooks<'_>,
) -> Result<NetworkTraining, TrainError> {
    check_set("navigation", set, policy)?;
    let dev = policy.device();
    let data = Batches::new(set, dev)?;
    let (mut train, val) = split(set, cfg.val_fraction, cfg.seed);
    let sensor_weight = if cfg.balance_sources { sensor_weight(set, &train) } else { None };
    let weights = sensor_weight.map(|w| weights_of(set, w, dev));
    if let Some(w) = sensor_weight {
        tracing::info!(weight = w, "π_s's labels spread more than the operator's: weighed down");
    }
    let mut rng = Rng(cfg.draw_seed());
    let mut opt = Adam::new(&policy.nav_vs, cfg.nav_lr, cfg.weight_decay)?;
    let steps = train.len().div_ceil(cfg.batch as usize) as u64;
    let mut stats = Vec::new();
    let mut early = EarlyStop::new("nav", cfg.patience, !val.is_empty());
    if cfg.warm_start && early.patience.is_some() {
        // Epoch 0: the warm start's weights, both losses in evaluation mode.
        let val_loss = nav_val_loss(policy, &data, &val, cfg.batch.max(64), weights.as_ref())?;
        let train_loss = nav_val_loss(policy, &data, &train, cfg.batch.max(64), weights.as_ref())?;
        stats.push(EpochStats { epoch: 0, train_loss, val_loss, val_accuracy: None, kept: false });
        early.stop_after(0, val_loss, &policy.nav_vs);
    }
    let mut average = WeightAverage::new(&policy.nav_vs, cfg.weight_average);
    for epoch in 1..=cfg.epochs {
        rng.shuffle(&mut train);
        let (mut sum, mut n) = (0.0, 0usize);
        for (k, chunk) in batches_of(&train, cfg.batch).enumerate() {
            let idx = Tensor::from_slice(chunk).to_device(dev);
            let (x, y) = data.get(&idx)?;
            let (x, y) = mirror(&x, &y, cfg.mirror_fraction);
            let x = shift(&x, cfg.shift_px)?;
            let x = augment(&x, cfg.augment_fraction);
            let pred = policy.nav.forward_t(&x, true).0;
            let loss = match &weights {
                None => nav_loss(&pred, &y, cfg.forward_weight),
                Some(w) => {
                    weighted_nav_loss(&pred, &y, cfg.forward_weight, &w.index_select(0, &idx))
                }
            };
            opt.backward_step(&loss)?;
            if let Some(a) = average.as_mut() {
                a.update(&policy.nav_vs);
            }
            sum += f64::try_from(&loss)? * chunk.len() as f64;
            n += chunk.len();
            hooks.emit(TrainerStatus {
                iteration: hooks.iteration,
                epoch,
                epochs: cfg.epochs,
                phase: TrainerPhase::TrainingNav.raw(),
                progress: ((epoch - 1) as f32 + (k + 1) as f32 / steps as f32) / cfg.epochs as f32,
                train_loss: (sum / n as f64) as f32,
                val_loss: stats.last().map_or(f32::NAN, |s: &EpochStats| s.val_loss as f32),
                record_loss: f32::NAN,
                samples: set.len() as u64,
                ..Default::default()
            });
            hooks.check_stop()?;
        }
        // Validated (and kept by early stopping) is the averaged net, when there is one.
        if let Some(a) = average.as_mut() {
            a.swap(&policy.nav_vs);
        }
        let val_loss = nav_val_loss(policy, &data, &val, cfg.batch.max(64), weights.as_ref())?;
        stats.push(EpochStats {
            epoch,
            train_loss: sum / n.max(1) as f64,
            val_loss,
            val_accuracy: None,
            kept: false,
        });
        tracing::debug!(epoch, train = sum / n.max(1) as f64, val = val_loss, "nav epoch");
        let stop = early.stop_after(epoch, val_loss, &policy.nav_vs);
        if let Some(a) = average.as_mut() {
            a.swap(&policy.nav_vs);
        }
        if stop {
            break;
        }
    }
    if let Some(a) = average.as_mut()
        && early.saved.is_none()
    {
        a.swap(&policy.nav_vs);
    }
    early.finish(&policy.nav_vs, &mut stats);
    Ok(NetworkTraining { stats, train_samples: train.len(), val_samples: val.len(), sensor_weight })
}

/// τ as the `q`-quantile of the deviations `e` (linear interpolation; `None` for no data): ε = 1
/// then marks the (1 − q) share of frames the navigation net follows worst.
pub fn quantile_tau(e: &[f32], q: f64) -> Option<f32> {
    if e.is_empty() {
        return None;
    }
    let mut sorted = e.to_vec();
    sorted.sort_by(f32::total_cmp);
    let at = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    let w = (at - lo as f64) as f32;
    Some(sorted[lo] * (1.0 - w) + sorted[hi] * w)
}

/// The features and ε labels the recording head learns from, computed by the current π_θn, and
/// the τ used: `params.tau`, or with `tau_quantile` the quantile of e over `set`.
pub fn record_targets(
    policy: &Policy,
    set: &SampleSet,
    params: &DeviationParams,
    tau_quantile: Option<f64>,
) -> Result<(Tensor, Tensor, f32), TrainError> {
    check_set("recording", set, policy)?;
    let dev = policy.device();
    let data = Batches::new(set, dev)?;
    let all: Vec<i64> = (0..set.len() as i64).collect();
    let (mut feats, mut devs) = (Vec::new(), Vec::with_capacity(set.len()));
    tch::no_grad(|| -> Result<(), TrainError> {
        for chunk in batches_of(&all, 256) {
            let (x, _) = data.get(&Tensor::from_slice(chunk).to_device(dev))?;
            let (action, fc5) = policy.nav.forward_t(&x, false);
            let a: Vec<f32> = Vec::try_from(action.to_device(Device::Cpu).f_view([-1])?)?;
            for (j, &i) in chunk.iter().enumerate() {
                let i = i as usize;
                let nav = [a[2 * j], a[2 * j + 1]];
                devs.push(deviation(params, nav, set.human[i], set.sensor[i]));
            }
            feats.push(fc5);
        }
        Ok(())
    })?;
    let tau = match tau_quantile {
        Some(q) => quantile_tau(&devs, q).unwrap_or(params.tau),
        None => params.tau,
    };
    let eps: Vec<f32> = devs.iter().map(|&e| if e > tau { 1.0 } else { 0.0 }).collect();
    Ok((Tensor::f_cat(&feats, 0)?, Tensor::from_slice(&eps).to_device(dev).f_view([-1, 1])?, tau))
}

/// Trains π_θr on `set` with ε from the navigation net `policy` holds now.
pub fn train_record(
    policy: &mut Policy,
    set: &SampleSet,
    cfg: &TrainConfig,
    hooks: &mut Hooks<'_>,
) -> Result<RecordTraining, TrainError> {
    let dev = policy.device();
    let (feats, eps, tau) = record_targets(policy, set, &cfg.deviation(), cfg.tau_quantile)?;
    let epsilon_rate = f64::try_from(eps.f_mean(Kind::Float)?)?;
    let (mut train, val) = split(set, cfg.val_fraction, cfg.seed.wrapping_add(1));
    let val_t = Tensor::from_slice(&val).to_device(dev);
    let chance = if val.is_empty() {
        None
    } else {
        let p = f64::try_from(eps.f_index_select(0, &val_t)?.f_mean(Kind::Float)?)?;
        Some(p.max(1.0 - p))
    };
    let mut rng = Rng(cfg.draw_seed().wrapping_add(2));
    let mut opt = Adam::new(&policy.record_vs, cfg.record_lr, cfg.weight_decay)?;
    let steps = train.len().div_ceil(cfg.batch as usize) as u64;
    let mut stats = Vec::new();
    let patience = if cfg.record_early_stop { cfg.patience } else { None };
    let mut early = EarlyStop::new("record", patience, !val.is_empty());
    for epoch in 1..=cfg.record_epochs {
        rng.shuffle(&mut train);
        let (mut sum, mut n) = (0.0, 0usize);
        for (k, chunk) in batches_of(&train, cfg.batch).enumerate() {
            let idx = Tensor::from_slice(chunk).to_device(dev);
            let logits = policy.head.forward_t(&feats.index_select(0, &idx), true);
            let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
                &eps.index_select(0, &idx),
                None,
                None,
                Reduction::Mean,
            );
            opt.backward_step(&loss)?;
            sum += f64::try_from(&loss)? * chunk.len() as f64;
            n += chunk.len();
            hooks.emit(TrainerStatus {
                iteration: hooks.iteration,
                epoch,
                epochs: cfg.record_epochs,
                phase: TrainerPhase::TrainingRecord.raw(),
                progress: ((epoch - 1) as f32 + (k + 1) as f32 / steps as f32)
                    / cfg.record_epochs as f32,
                train_loss: f32::NAN,
                val_loss: f32::NAN,
                record_loss: (sum / n as f64) as f32,
                samples: set.len() as u64,
                ..Default::default()
            });
            hooks.check_stop()?;
        }
        let (val_loss, acc) = if val.is_empty() {
            (f64::NAN, None)
        } else {
            tch::no_grad(|| -> Result<_, TrainError> {
                let logits = policy.head.forward_t(&feats.index_select(0, &val_t), false);
                let target = eps.index_select(0, &val_t);
                let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
                    &target,
                    None,
                    None,
                    Reduction::Mean,
                );
                let hit =
                    logits.gt(0.0).to_kind(Kind::Float).eq_tensor(&target).to_kind(Kind::Float);
                Ok((f64::try_from(loss)?, Some(f64::try_from(hit.f_mean(Kind::Float)?)?)))
            })?
        };
        stats.push(EpochStats {
            epoch,
            train_loss: sum / n.max(1) as f64,
            val_loss,
            val_accuracy: acc,
            kept: false,
        });
        if early.stop_after(epoch, val_loss, &policy.record_vs) {
            break;
        }
    }
    early.finish(&policy.record_vs, &mut stats);
    // The rank table comes from the data the head was trained on: all of it was there before
    // the iteration the head will gate.
    policy.record_ranks = if cfg.record_rank {
        let logits = tch::no_grad(|| {
            policy.head.forward_t(&feats, false).to_device(Device::Cpu).f_view([-1])
        })?;
        crate::checkpoint::rank_table(&Vec::<f32>::try_from(logits)?)
    } else {
        Vec::new()
    };
    Ok(RecordTraining {
        network: NetworkTraining {
            stats,
            train_samples: train.len(),
            val_samples: val.len(),
            sensor_weight: None,
        },
        epsilon_rate,
        tau,
        chance_accuracy: chance,
    })
}

/// Both networks in order: π_θn on `nav_set`, then π_θr on `record_set` with ε from the new π_θn.
pub fn train(
    policy: &mut Policy,
    nav_set: &SampleSet,
    record_set: &SampleSet,
    cfg: &TrainConfig,
    hooks: &mut Hooks<'_>,
) -> Result<TrainReport, TrainError> {
    let start = Instant::now();
    tch::manual_seed(cfg.draw_seed() as i64);
    let nav = train_nav(policy, nav_set, cfg, hooks)?;
    let record = train_record(policy, record_set, cfg, hooks)?;
    Ok(TrainReport {
        device: format!("{:?}", policy.device()),
        nav_train_samples: nav.train_samples,
        nav_val_samples: nav.val_samples,
        nav_idle_dropped: 0, // the caller knows what it left out
        nav_sensor_weight: nav.sensor_weight,
        nav: nav.stats,
        record_train_samples: record.network.train_samples,
        record_val_samples: record.network.val_samples,
        epsilon_rate: record.epsilon_rate,
        tau: record.tau,
        record: record.network.stats,
        record_chance_accuracy: record.chance_accuracy,
        seconds: start.elapsed().as_secs_f64(),
        attempts: 1,
    })
}

#[cfg(test)]
mod tests {
    use super::{mirror, nav_loss, quantile_tau, sensor_weight, shift, weighted_nav_loss};
    use ms3l_formats::dataset::SampleSet;
    use ms3l_formats::sample::LabelSource;
    use tch::{Kind, Tensor};

    #[test]
    fn pi_s_samples_are_weighed_down_by_their_spread_only_past_the_ratio() {
        // The operator: ω 0 or 0.125 (v 1); π_s: ω ±0.5. Spreads 0.0039 and 0.25: 64×.
        let mut set = SampleSet::default();
        for k in 0..40 {
            let (label, source) = if k % 4 == 3 {
                ([1.0, if k % 8 == 3 { 0.5 } else { -0.5 }], LabelSource::Sensor)
            } else {
                ([1.0, if k % 2 == 0 { 0.0 } else { 0.125 }], LabelSource::Human)
            };
            set.labels.push(label);
            set.sources.push(source);
        }
        let all: Vec<i64> = (0..40).collect();
        let w = sensor_weight(&set, &all).unwrap();
        // Human ω: 0 on 20, 0.125 on 10 of 30 → variance (1/3)(2/3)·0.125².
        let human = (1.0 / 3.0) * (2.0 / 3.0) * 0.125f64.powi(2);
        assert!((w - human / 0.25).abs() < 1e-9, "{w}");
        // π_s turning at ±0.1: 0.01 against 0.0035 is under 4×: no weighting.
        for (l, s) in set.labels.iter_mut().zip(&set.sources) {
            if *s == LabelSource::Sensor {
                l[1] = l[1].signum() * 0.1;
            }
        }
        assert_eq!(sensor_weight(&set, &all), None);
        // One source alone: nothing to balance.
        let humans: Vec<i64> = all.iter().copied().filter(|i| i % 4 != 3).collect();
        assert_eq!(sensor_weight(&set, &humans), None);
    }

    #[test]
    fn a_weight_of_one_is_the_plain_loss_and_weights_scale_each_sample() {
        let pred = Tensor::from_slice(&[0.5f32, 0.1, 0.9, -0.3]).view([2, 2]);
        let target = Tensor::from_slice(&[1.0f32, 0.0, 1.0, 0.5]).view([2, 2]);
        for fw in [0.0, 0.4] {
            let plain = f64::try_from(nav_loss(&pred, &target, fw)).unwrap();
            let ones = Tensor::from_slice(&[1.0f32, 1.0]);
            let same = f64::try_from(weighted_nav_loss(&pred, &target, fw, &ones)).unwrap();
            assert!((plain - same).abs() < 1e-6, "{plain} {same}");
        }
        // Sample 0: (0.25 + 0.01) / 2 = 0.13; sample 1: (0.01 + 0.64) / 2 = 0.325.
        let w = Tensor::from_slice(&[1.0f32, 0.1]);
        let got = f64::try_from(weighted_nav_loss(&pred, &target, 0.0, &w)).unwrap();
        assert!((got - (0.13 + 0.0325) / 2.0).abs() < 1e-6, "{got}");
    }

    #[test]
    fn shifting_moves_each_sample_by_at_most_max_pixels() {
        // 64 samples of one bright pixel in the middle of a 3×9×9 image, and a grey left column
        // that a shift to the right repeats into the gap.
        let x = Tensor::zeros([64, 3, 9, 9], (Kind::Float, tch::Device::Cpu));
        let _ = x.narrow(2, 4, 1).narrow(3, 4, 1).fill_(1.0);
        let _ = x.narrow(3, 0, 1).fill_(0.5);
        tch::manual_seed(3);
        let y = shift(&x, 2).unwrap();
        assert_eq!(y.size(), [64, 3, 9, 9]);
        let mut moved = std::collections::BTreeSet::new();
        for i in 0..64 {
            let mut at = None;
            for ch in 0..3 {
                let img: Vec<f32> = Vec::try_from(y.get(i).get(ch).view([-1])).unwrap();
                let lit: Vec<usize> = (0..81).filter(|&k| img[k] == 1.0).collect();
                assert_eq!(lit.len(), 1, "sample {i}: {lit:?}");
                assert!(at.is_none_or(|a| a == lit[0]), "channels move together");
                at = Some(lit[0]);
                let (r, c) = (lit[0] / 9, lit[0] % 9);
                assert!(r.abs_diff(4) <= 2 && c.abs_diff(4) <= 2, "sample {i}: ({r}, {c})");
                moved.insert((r, c));
                // Moved right by c − 4: columns 0..=c−4 all repeat the grey edge.
                if c >= 4 {
                    for (col, px) in img.iter().enumerate().take(c - 3) {
                        assert_eq!(*px, 0.5, "sample {i} column {col}");
                    }
                }
            }
        }
        // The shifts differ between samples and go both ways.
        assert!(moved.len() > 10, "{moved:?}");
        assert!(shift(&x, 0).unwrap().equal(&x));
    }

    #[test]
    fn the_weight_average_follows_the_steps_and_swaps_back() {
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let w = vs.root().zeros("w", &[2]);
        let mut avg = super::WeightAverage::new(&vs, 0.5).unwrap();
        assert!(super::WeightAverage::new(&vs, 0.0).is_none(), "0 is off");
        let value = |t: &Tensor| Vec::<f32>::try_from(t).unwrap();
        // The decay ramps as (1 + t) / (10 + t): 2/11, 3/12, 4/13 (below the 0.5 asked for).
        let _ = tch::no_grad(|| w.shallow_clone().fill_(1.0));
        avg.update(&vs);
        avg.update(&vs);
        let _ = tch::no_grad(|| w.shallow_clone().fill_(3.0));
        avg.update(&vs);
        let after_two = 1.0 - (2.0 / 11.0) * (3.0 / 12.0);
        let expected = (after_two * 4.0 / 13.0 + 3.0 * 9.0 / 13.0) as f32;
        avg.swap(&vs);
        assert!((value(&w)[0] - expected).abs() < 1e-6, "{:?} against {expected}", value(&w));
        avg.swap(&vs);
        assert_eq!(value(&w), [3.0, 3.0], "swapped back to the live weights");
    }

    #[test]
    fn mirroring_flips_the_image_and_negates_omega() {
        // One 1×3×2×3 image, asymmetric: the left column bright, the rest dark.
        let mut px = vec![0f32; 3 * 2 * 3];
        for c in 0..3 {
            for r in 0..2 {
                px[c * 6 + r * 3] = 1.0;
                px[c * 6 + r * 3 + 1] = 0.25;
            }
        }
        let x = Tensor::from_slice(&px).view([1, 3, 2, 3]);
        let y = Tensor::from_slice(&[0.7f32, 0.4]).view([1, 2]);
        let (xm, ym) = mirror(&x, &y, 1.0);
        let got: Vec<f32> = Vec::try_from(xm.view([-1])).unwrap();
        for c in 0..3 {
            for r in 0..2 {
                let row = &got[c * 6 + r * 3..c * 6 + r * 3 + 3];
                assert_eq!(row, [0.0, 0.25, 1.0], "channel {c} row {r}");
            }
        }
        assert_eq!(Vec::<f32>::try_from(ym.view([-1])).unwrap(), [0.7, -0.4]);
        // Nothing mirrored at fraction 0; about half at 0.5.
        let (x0, y0) = mirror(&x, &y, 0.0);
        assert!(x0.equal(&x) && y0.equal(&y));
        tch::manual_seed(1);
        let many = Tensor::ones([2000, 2], (Kind::Float, tch::Device::Cpu));
        let imgs = Tensor::zeros([2000, 3, 2, 3], (Kind::Float, tch::Device::Cpu));
        let (_, ym) = mirror(&imgs, &many, 0.5);
        let negated =
            f64::try_from(ym.select(1, 1).lt(0.0).to_kind(Kind::Float).mean(Kind::Float)).unwrap();
        assert!((negated - 0.5).abs() < 0.05, "{negated}");
        assert_eq!(f64::try_from(ym.select(1, 0).min()).unwrap(), 1.0);
    }

    #[test]
    fn tau_quantiles_interpolate_and_refuse_nothing() {
        let e = [0.4, 0.0, 0.1, 0.3, 0.2];
        assert_eq!(quantile_tau(&e, 0.0), Some(0.0));
        assert_eq!(quantile_tau(&e, 1.0), Some(0.4));
        assert!((quantile_tau(&e, 0.5).unwrap() - 0.2).abs() < 1e-7);
        assert!((quantile_tau(&e, 0.9).unwrap() - 0.36).abs() < 1e-6);
        assert_eq!(quantile_tau(&[], 0.5), None);
    }
}
