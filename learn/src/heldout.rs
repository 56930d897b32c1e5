//! The navigation net scored on a fixed held-out set: operator episodes that no training and no
//! early stopping ever sees, recorded once per run and reused by every training, so scores of
//! different iterations and lines are measured on the same frames.
//!
//! The measure is the *skill ratio*: the net's MSE over the MSE of always answering the training
//! data's mean label (what a net that learned nothing outputs), on the same frames. 1.0 is no
//! skill; 0 is perfect. ω alone gets its own ratio (v is nearly constant in a demonstration, so the
//! pair's ratio hides how well the net steers), and on the frames where the label turns, how
//! often the net turns the same way: the mean of the left-turn and the right-turn rates, so a net
//! that always turns the way the demonstration mostly turned scores 50 %, not the share of that
//! turn among the labels.

use tch::{Device, Tensor};

use crate::batch::Batches;
use crate::policy::Policy;
use ms3l_formats::dataset::SampleSet;
use ms3l_formats::sample::Action;

/// A label turns when its normalised |ω| is at least this: below the simulated operator's
/// smallest stick step (0.125), so its ordinary corrections count, not only its hard turns.
pub const TURN_OMEGA: f32 = 0.1;

/// Whether a command's ω turns the way a label's ω does. An ω of exactly zero drives straight and
/// turns no way, so it agrees with no turn (comparing `signum`s would not do: `0.0.signum()` is
/// 1, so driving straight would count as agreeing with every left turn).
///
/// Scores and counts carry the rule they were counted with ([`TURN_COUNTING`]), so a report
/// built from steps stored by older code can say so.
pub fn turns_same_way(omega: f64, label_omega: f64) -> bool {
    omega * label_omega > 0.0
}

/// The turn-agreement rule scores and counts are made with: 1, [`turns_same_way`]. 0 (what files
/// written before the field read as) compared `signum`s and counted driving straight as agreeing
/// with every left turn.
pub const TURN_COUNTING: u8 = 1;

/// One network on one held-out set.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HeldoutScore {
    /// Frames scored.
    pub samples: usize,
    /// The net's MSE, as training measures it (half the squared error of (v, ω), averaged).
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub mse: f64,
    /// The same for always answering the training data's mean label.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub baseline_mse: f64,
    /// `mse / baseline_mse`: below 1 the net knows more than the mean label.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub skill: f64,
    /// The net's squared error of ω alone, averaged.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub omega_mse: f64,
    /// The same for the mean label's ω.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub omega_baseline_mse: f64,
    /// `omega_mse / omega_baseline_mse`.
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub omega_skill: f64,
    /// Frames whose label turns (|ω| ≥ [`TURN_OMEGA`]).
    pub turn_frames: usize,
    /// Of those, where the net's ω has the label's sign: the mean of the rates on left-turning and
    /// on right-turning labels (the one rate where only one way occurs; NaN without any turn).
    #[serde(deserialize_with = "ms3l_formats::json::f64_or_nan")]
    pub turn_sign_agreement: f64,
    /// The rule `turn_sign_agreement` was counted with ([`TURN_COUNTING`]; 0 in older files).
    #[serde(default)]
    pub turn_counting: u8,
}

impl HeldoutScore {
    /// Scores `predicted` against `labels`, frame by frame, with `mean_label` as the no-skill
    /// answer. The two slices have one entry per frame.
    pub fn from_predictions(predicted: &[Action], labels: &[Action], mean_label: [f64; 2]) -> Self {
        let n = predicted.len().min(labels.len());
        let (mut sq, mut base_sq, mut w_sq, mut w_base_sq) = (0.0, 0.0, 0.0, 0.0);
        // [left, right]: turning labels and the net's agreements.
        let (mut turns, mut agree) = ([0usize; 2], [0usize; 2]);
        for (p, l) in predicted.iter().zip(labels).take(n) {
            let (p, l) = (p.map(f64::from), l.map(f64::from));
            let dw = p[1] - l[1];
            let bw = mean_label[1] - l[1];
            sq += ((p[0] - l[0]).powi(2) + dw.powi(2)) / 2.0;
            base_sq += ((mean_label[0] - l[0]).powi(2) + bw.powi(2)) / 2.0;
            w_sq += dw.powi(2);
            w_base_sq += bw.powi(2);
            if l[1].abs() >= f64::from(TURN_OMEGA) {
                let way = usize::from(l[1] < 0.0);
                turns[way] += 1;
                agree[way] += usize::from(turns_same_way(p[1], l[1]));
            }
        }
        let mean = |s: f64| if n == 0 { f64::NAN } else { s / n as f64 };
        let (mse, baseline_mse) = (mean(sq), mean(base_sq));
        let (omega_mse, omega_baseline_mse) = (mean(w_sq), mean(w_base_sq));
        Self {
            samples: n,
            mse,
            baseline_mse,
            skill: mse / baseline_mse,
            omega_mse,
            omega_baseline_mse,
            omega_skill: omega_mse / omega_baseline_mse,
            turn_frames: turns[0] + turns[1],
            turn_sign_agreement: balanced_rate(turns, agree),
            turn_counting: TURN_COUNTING,
        }
    }

    /// One score for several parts of a held-out set, each part weighing the same: the ratios
    /// and the turn agreement are the means of the parts' (pooling frames instead would let the
    /// part with the widest labels, e.g. one where the operator got stuck and backed off, decide
    /// the whole); the MSEs and counts are pooled over frames. Parts without frames are skipped.
    pub fn across_parts(parts: &[HeldoutScore]) -> Self {
        let parts: Vec<&HeldoutScore> = parts.iter().filter(|p| p.samples > 0).collect();
        let samples: usize = parts.iter().map(|p| p.samples).sum();
        let pooled = |f: fn(&HeldoutScore) -> f64| {
            if samples == 0 {
                f64::NAN
            } else {
                parts.iter().map(|p| f(p) * p.samples as f64).sum::<f64>() / samples as f64
            }
        };
        let mean_finite = |f: fn(&HeldoutScore) -> f64| {
            let v: Vec<f64> = parts.iter().map(|p| f(p)).filter(|x| x.is_finite()).collect();
            if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
        };
        Self {
            samples,
            mse: pooled(|p| p.mse),
            baseline_mse: pooled(|p| p.baseline_mse),
            skill: mean_finite(|p| p.skill),
            omega_mse: pooled(|p| p.omega_mse),
            omega_baseline_mse: pooled(|p| p.omega_baseline_mse),
            omega_skill: mean_finite(|p| p.omega_skill),
            turn_frames: parts.iter().map(|p| p.turn_frames).sum(),
            turn_sign_agreement: mean_finite(|p| p.turn_sign_agreement),
            turn_counting: parts.iter().map(|p| p.turn_counting).min().unwrap_or(TURN_COUNTING),
        }
    }
}

/// The mean of the per-direction agreement rates over the directions that occur.
fn balanced_rate(turns: [usize; 2], agree: [usize; 2]) -> f64 {
    let rates: Vec<f64> =
        (0..2).filter(|&w| turns[w] > 0).map(|w| agree[w] as f64 / turns[w] as f64).collect();
    if rates.is_empty() { f64::NAN } else { rates.iter().sum::<f64>() / rates.len() as f64 }
}

/// The mean label of `set`: the answer of a net that learned nothing from it.
pub fn mean_label(set: &SampleSet) -> [f64; 2] {
    let n = set.labels.len().max(1) as f64;
    set.labels
        .iter()
        .fold([0.0; 2], |m, l| [m[0] + f64::from(l[0]) / n, m[1] + f64::from(l[1]) / n])
}

/// π_θn's (v, ω) on every frame of `set`, in evaluation mode.
pub fn predict(policy: &Policy, set: &SampleSet) -> Result<Vec<Action>, tch::TchError> {
    if set.is_empty() {
        return Ok(vec![]);
    }
    let dev: Device = policy.device();
    let data = Batches::new(set, dev)?;
    let mut out = Vec::with_capacity(set.len());
    tch::no_grad(|| -> Result<(), tch::TchError> {
        for start in (0..set.len() as i64).step_by(256) {
            let end = (start + 256).min(set.len() as i64);
            let idx: Vec<i64> = (start..end).collect();
            let (x, _) = data.get(&Tensor::from_slice(&idx).to_device(dev))?;
            let pred = policy.nav.forward_t(&x, false).0.to_device(Device::Cpu);
            let flat: Vec<f32> = Vec::try_from(pred.f_flatten(0, -1)?)?;
            out.extend(flat.chunks_exact(2).map(|c| [c[0], c[1]]));
        }
        Ok(())
    })?;
    Ok(out)
}

/// Scores `policy` on `set` against `mean_label`.
pub fn score(
    policy: &Policy,
    set: &SampleSet,
    mean_label: [f64; 2],
) -> Result<HeldoutScore, tch::TchError> {
    Ok(HeldoutScore::from_predictions(&predict(policy, set)?, &set.labels, mean_label))
}

/// The name of the score over every part of a held-out set together, beside the parts' own.
pub const ALL_PARTS: &str = "all";

/// One part's score (or [`ALL_PARTS`]'s).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PartScore {
    /// The part's name (`seen`, `reversed`, …) or [`ALL_PARTS`].
    pub part: String,
    /// The net on it.
    pub score: HeldoutScore,
}

/// A held-out part that could not be read or scored.
#[derive(Debug, thiserror::Error)]
pub enum HeldoutError {
    /// The part's dataset could not be read.
    #[error("held-out part {part} ({dir}): {why}")]
    Read {
        /// The part.
        part: String,
        /// Its dataset folder.
        dir: std::path::PathBuf,
        /// Why.
        why: String,
    },
    /// The net failed on it.
    #[error("held-out part {part}: {source}")]
    Net {
        /// The part.
        part: String,
        /// Why.
        source: tch::TchError,
    },
}

/// A held-out set: named parts, each a dataset folder of operator episodes. Each part is read
/// once per image side (every training scores the same frames) with the operator's idle frames
/// dropped (standing still before the operator reacts is no navigation decision); parts without
/// an episode are skipped.
#[derive(Debug, Default)]
pub struct HeldoutSet {
    parts: Vec<(String, std::path::PathBuf)>,
    read: std::cell::RefCell<std::collections::BTreeMap<(usize, usize), std::rc::Rc<SampleSet>>>,
}

impl HeldoutSet {
    /// The set of `parts` (name, dataset folder), in the order scores are reported.
    pub fn new(parts: Vec<(String, std::path::PathBuf)>) -> Self {
        Self { parts, read: Default::default() }
    }

    /// `policy` on every part with an episode, then on all of them ([`ALL_PARTS`], each part weighing
    /// the same, see [`HeldoutScore::across_parts`]), against the training data's `mean_label`.
    /// Empty when no part has an episode.
    pub fn score(
        &self,
        policy: &Policy,
        mean_label: [f64; 2],
    ) -> Result<Vec<PartScore>, HeldoutError> {
        let side = policy.input() as usize;
        let mut out = vec![];
        for (k, (part, dir)) in self.parts.iter().enumerate() {
            if !ms3l_policy::protocol::has_episodes(dir) {
                continue;
            }
            let cached = self.read.borrow().get(&(k, side)).cloned();
            let set = match cached {
                Some(set) => set,
                None => {
                    let mut set =
                        SampleSet::load(std::slice::from_ref(dir), side).map_err(|e| {
                            HeldoutError::Read {
                                part: part.clone(),
                                dir: dir.clone(),
                                why: e.to_string(),
                            }
                        })?;
                    set.drop_idle();
                    let set = std::rc::Rc::new(set);
                    self.read.borrow_mut().insert((k, side), set.clone());
                    set
                }
            };
            let score = score(policy, &set, mean_label)
                .map_err(|source| HeldoutError::Net { part: part.clone(), source })?;
            out.push(PartScore { part: part.clone(), score });
        }
        if !out.is_empty() {
            let parts: Vec<HeldoutScore> = out.iter().map(|p| p.score).collect();
            out.push(PartScore {
                part: ALL_PARTS.into(),
                score: HeldoutScore::across_parts(&parts),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_label_scores_one_and_a_perfect_net_zero() {
        let labels: Vec<Action> = (0..40).map(|i| [0.8, ((i as f32) * 0.37).sin()]).collect();
        let set = SampleSet { labels: labels.clone(), ..Default::default() };
        let mean = mean_label(&set);
        let mean_answers = vec![[mean[0] as f32, mean[1] as f32]; labels.len()];
        let s = HeldoutScore::from_predictions(&mean_answers, &labels, mean);
        assert!((s.skill - 1.0).abs() < 1e-6 && (s.omega_skill - 1.0).abs() < 1e-6, "{s:?}");
        let perfect = HeldoutScore::from_predictions(&labels, &labels, mean);
        assert_eq!((perfect.mse, perfect.skill, perfect.omega_skill), (0.0, 0.0, 0.0));
        assert_eq!(perfect.turn_sign_agreement, 1.0);
        assert_eq!(perfect.samples, 40);
    }

    #[test]
    fn sign_agreement_counts_only_turning_labels() {
        // Two turning labels (one matched, one opposed) and one straight label the net gets wrong.
        let labels = [[0.5, 0.6], [0.5, -0.4], [0.5, 0.05]];
        let predicted = [[0.5, 0.2], [0.5, 0.3], [0.5, -0.5]];
        let s = HeldoutScore::from_predictions(&predicted, &labels, [0.5, 0.0]);
        assert_eq!(s.turn_frames, 2);
        assert_eq!(s.turn_sign_agreement, 0.5);
        // ω errors 0.4, 0.7, 0.55 against the mean's 0.6, 0.4, 0.05.
        let omega_mse = (0.16 + 0.49 + 0.3025) / 3.0;
        let omega_base = (0.36 + 0.16 + 0.0025) / 3.0;
        assert!((s.omega_mse - omega_mse).abs() < 1e-6, "{s:?}");
        assert!((s.omega_skill - omega_mse / omega_base).abs() < 1e-6);
        assert!((s.skill - s.omega_skill).abs() < 1e-6, "v is exact: both ratios agree");
    }

    #[test]
    fn driving_straight_agrees_with_no_turn() {
        // A net that answers ω = 0 on every frame turns neither way: it agrees with none of the
        // turns, left or right (a signum comparison would count every left turn as agreed).
        let labels = [[0.5, 0.375], [0.5, 0.125], [0.5, -0.25]];
        let straight = [[0.5, 0.0]; 3];
        let s = HeldoutScore::from_predictions(&straight, &labels, [0.5, 0.0]);
        assert_eq!(s.turn_frames, 3);
        assert_eq!(s.turn_sign_agreement, 0.0);
        assert!(!turns_same_way(0.0, 0.5) && !turns_same_way(-0.0, -0.5));
        assert!(turns_same_way(0.01, 0.5) && turns_same_way(-0.2, -0.5));
    }

    #[test]
    fn a_net_that_always_turns_one_way_agrees_half_the_time() {
        // Nine left turns and one right turn: always turning left matches 90 % of the turning
        // labels, but only one of the two ways.
        let mut labels = vec![[1.0, 0.125]; 9];
        labels.push([1.0, -0.125]);
        labels.push([1.0, 0.0]);
        let always_left = vec![[1.0, 0.05]; labels.len()];
        let s = HeldoutScore::from_predictions(&always_left, &labels, [1.0, 0.1]);
        assert_eq!(s.turn_frames, 10, "the operator's smallest stick step counts as a turn");
        assert_eq!(s.turn_sign_agreement, 0.5);
        let right = HeldoutScore::from_predictions(&labels, &labels, [1.0, 0.1]);
        assert_eq!(right.turn_sign_agreement, 1.0);
    }

    #[test]
    fn across_parts_each_part_weighs_the_same() {
        let mean = [1.0, 0.0];
        // A calm part the net predicts well and a wide one (a stuck operator) it does not.
        let calm_labels: Vec<Action> = (0..100).map(|i| [1.0, 0.1 * (i % 2) as f32]).collect();
        let calm = HeldoutScore::from_predictions(&calm_labels, &calm_labels, mean);
        let wide_labels: Vec<Action> =
            (0..50).map(|i| [-0.25, if i % 2 == 0 { 1.0 } else { -1.0 }]).collect();
        let wide = HeldoutScore::from_predictions(&vec![[1.0, 0.0]; 50], &wide_labels, mean);
        assert_eq!((calm.skill, wide.skill), (0.0, 1.0));
        let all = HeldoutScore::across_parts(&[
            calm,
            wide,
            HeldoutScore::from_predictions(&[], &[], mean),
        ]);
        assert_eq!(all.samples, 150);
        assert!((all.skill - 0.5).abs() < 1e-12, "{all:?}");
        let pooled_mse = (calm.mse * 100.0 + wide.mse * 50.0) / 150.0;
        assert!((all.mse - pooled_mse).abs() < 1e-12);
        assert_eq!(all.turn_frames, 50 + 50);
        // The wide part's straight predictions agree with none of its turns.
        assert!((all.turn_sign_agreement - 0.5).abs() < 1e-12, "calm 1.0, wide 0.0: {all:?}");
    }

    #[test]
    fn an_empty_set_scores_nan_not_zero() {
        let s = HeldoutScore::from_predictions(&[], &[], [0.0, 0.0]);
        assert_eq!(s.samples, 0);
        assert!(s.skill.is_nan() && s.turn_sign_agreement.is_nan());
    }

    #[test]
    fn predictions_come_back_one_per_frame_in_order() {
        let side = 32;
        let n = 300;
        let set = SampleSet {
            side,
            images: (0..n * 3 * side * side).map(|k| (k % 253) as u8).collect(),
            labels: vec![[0.0; 2]; n],
            episode: vec![0; n],
            ..Default::default()
        };
        tch::manual_seed(3);
        let policy = Policy::new(crate::nets::Arch::Paper, side as i64, Device::Cpu);
        let all = predict(&policy, &set).unwrap();
        assert_eq!(all.len(), n);
        // Frame 270 alone gives what it got inside the second chunk of 256.
        let one = SampleSet {
            side,
            images: set.image(270).to_vec(),
            labels: vec![[0.0; 2]],
            episode: vec![0],
            ..Default::default()
        };
        let single = predict(&policy, &one).unwrap();
        assert!(
            (single[0][0] - all[270][0]).abs() < 1e-5 && (single[0][1] - all[270][1]).abs() < 1e-5
        );
    }
}
