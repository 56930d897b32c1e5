//! Training behaviour on small synthetic sets: the navigation net can fit a tiny dataset, the
//! recording head learns ε better than chance, warm start and checkpoints carry the weights.

use ms3l_formats::dataset::SampleSet;
use ms3l_formats::sample::LabelSource;
use ms3l_learn::nets::Arch;
use ms3l_learn::policy::Policy;
use ms3l_learn::train::{self, Hooks, TrainConfig};
use ms3l_policy::profile::Profile;
use tch::{Device, Kind, Tensor};

const SIDE: usize = 32;

/// Two kinds of image: a bright left half (kind 0) or a bright right half (kind 1), with noise.
fn image(kind: usize, noise_seed: u64) -> Vec<u8> {
    let mut s = noise_seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut out = vec![0u8; 3 * SIDE * SIDE];
    for c in 0..3 {
        for y in 0..SIDE {
            for x in 0..SIDE {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let noise = ((s >> 59) as i32) - 16;
                let bright = (x < SIDE / 2) == (kind == 0);
                let base = if bright { 200 } else { 50 } + c as i32 * 10;
                out[c * SIDE * SIDE + y * SIDE + x] = (base + noise).clamp(0, 255) as u8;
            }
        }
    }
    out
}

/// `episodes` episodes of `per` frames, kinds alternating per frame; labels from `label(kind)`.
fn set(
    episodes: usize,
    per: usize,
    seed: u64,
    label: impl Fn(usize) -> ([f32; 2], LabelSource),
) -> SampleSet {
    let mut s = SampleSet { side: SIDE, ..Default::default() };
    for e in 0..episodes {
        s.episodes.push(format!("synthetic/{e}"));
        for f in 0..per {
            let kind = (e + f) % 2;
            s.images.extend(image(kind, seed * 1_000_003 + (e * per + f) as u64));
            let (l, source) = label(kind);
            s.labels.push(l);
            s.sources.push(source);
            s.human.push((source == LabelSource::Human).then_some(l));
            s.sensor.push(l);
            s.episode.push(e as u32);
        }
    }
    s
}

fn flat_labels(s: &SampleSet) -> &[f32] {
    s.labels.as_flattened()
}

/// libtorch's random generator is process-wide: tests that seed it take turns.
static TORCH: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn torch_turn() -> std::sync::MutexGuard<'static, ()> {
    TORCH.lock().unwrap_or_else(|e| e.into_inner())
}

fn config() -> TrainConfig {
    TrainConfig {
        input: SIDE as i64,
        epochs: 80,
        record_epochs: 60,
        batch: 16,
        nav_lr: 5e-4,
        record_lr: 1e-3,
        val_fraction: 0.0,
        patience: None,
        forward_weight: 0.0,
        augment_fraction: 0.0,
        seed: 11,
        ..Profile::builtin("code").unwrap().train
    }
}

fn turn_label(kind: usize) -> ([f32; 2], LabelSource) {
    (if kind == 0 { [0.8, 0.6] } else { [0.3, -0.7] }, LabelSource::Human)
}

#[test]
fn the_navigation_net_overfits_a_tiny_dataset() {
    let _turn = torch_turn();
    tch::set_num_threads(1);
    let data = set(4, 8, 1, turn_label);
    tch::manual_seed(5);
    let mut policy = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
    let nav = train::train_nav(&mut policy, &data, &config(), &mut Hooks::default()).unwrap();
    let stats = nav.stats;
    assert_eq!((nav.train_samples, nav.val_samples), (32, 0));
    let first = stats[0].train_loss;
    let last = stats.last().unwrap().train_loss;
    // Labels have variance ≈ 0.19 per component; fitting means far below that.
    assert!(first > 0.05, "starts untrained: {first}");
    assert!(last < first / 10.0, "training loss (with dropout) fell: first {first}, last {last}");
    // The fit itself, without dropout: labels have variance ≈ 0.19 per component.
    let x = Tensor::from_slice(&data.images)
        .view([32, 3, SIDE as i64, SIDE as i64])
        .to_kind(Kind::Float)
        / 255.0;
    let y = Tensor::from_slice(flat_labels(&data)).view([32, 2]);
    let mse = f64::try_from(policy.act(&x).0.mse_loss(&y, tch::Reduction::Mean)).unwrap();
    assert!(mse < 0.005, "did not fit: eval MSE {mse}");
    // And the fitted net turns the right way on images it has not seen.
    let fresh = set(1, 2, 99, turn_label);
    let x = Tensor::from_slice(&fresh.images)
        .view([2, 3, SIDE as i64, SIDE as i64])
        .to_kind(Kind::Float)
        / 255.0;
    let (a, _) = policy.act(&x);
    let a: Vec<f32> = Vec::try_from(a.view([-1])).unwrap();
    assert!(a[1] > 0.3 && a[3] < -0.3, "{a:?}");
}

#[test]
fn the_recording_head_learns_epsilon_better_than_chance() {
    let _turn = torch_turn();
    tch::set_num_threads(1);
    // The navigation net learns "go straight" on both kinds.
    let straight = |_: usize| ([0.6, 0.0], LabelSource::Human);
    let nav_data = set(4, 8, 2, straight);
    tch::manual_seed(6);
    let mut policy = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
    // τ well above what the fitted net misses by, so ε is exactly "the sensor policy disagrees".
    let cfg = TrainConfig { tau: 0.05, ..config() };
    train::train_nav(&mut policy, &nav_data, &cfg, &mut Hooks::default()).unwrap();
    // The sensor policy agrees on kind 0 and wants a hard turn on kind 1: ε = kind.
    let disagree =
        |kind: usize| (if kind == 0 { [0.6, 0.0] } else { [0.2, 0.9] }, LabelSource::Sensor);
    let record_data = set(6, 10, 3, disagree);
    let stats = train::train_record(&mut policy, &record_data, &cfg, &mut Hooks::default())
        .unwrap()
        .network
        .stats;
    assert!(stats.last().unwrap().train_loss < stats[0].train_loss);

    // Judge on fresh images: balanced, so chance is 50 %.
    let test = set(4, 10, 4, disagree);
    let (feats, eps, tau) = train::record_targets(&policy, &test, &cfg.deviation(), None).unwrap();
    assert_eq!(tau, 0.05);
    let eps_rate = f64::try_from(eps.mean(Kind::Float)).unwrap();
    assert!((eps_rate - 0.5).abs() < 1e-9, "ε is the kind: {eps_rate}");
    // τ as a quantile: ε marks the share of frames the net follows worst, here the top 20 % of
    // the 40 frames by e (all of them disagreeing frames), whatever τ the profile names.
    let (_, eps_q, tau_q) =
        train::record_targets(&policy, &test, &cfg.deviation(), Some(0.8)).unwrap();
    let rate_q = f64::try_from(eps_q.mean(Kind::Float)).unwrap();
    assert!((rate_q - 0.2).abs() <= 0.05, "quantile ε rate {rate_q} (τ {tau_q})");
    assert!(tau_q > 0.05, "the disagreeing frames' e is far above 0.05: τ {tau_q}");
    let both =
        f64::try_from(eps_q.logical_and(&eps).to_kind(Kind::Float).sum(Kind::Float)).unwrap();
    assert_eq!(both, f64::try_from(eps_q.sum(Kind::Float)).unwrap(), "only disagreeing frames");
    let p = tch::no_grad(|| policy.head.probability(&feats));
    let acc = f64::try_from(
        p.gt(0.5).to_kind(Kind::Float).eq_tensor(&eps).to_kind(Kind::Float).mean(Kind::Float),
    )
    .unwrap();
    assert!(acc >= 0.5 + 0.3, "accuracy {acc} vs chance 0.5");
}

#[test]
fn training_reports_validation_and_status_and_is_seeded() {
    let _turn = torch_turn();
    tch::set_num_threads(1);
    let data = set(6, 40, 7, turn_label);
    let cfg = TrainConfig {
        epochs: 2,
        record_epochs: 2,
        val_fraction: 0.1,
        augment_fraction: 0.3,
        forward_weight: 0.4,
        ..config()
    };
    let run = || {
        let mut statuses = Vec::new();
        let mut cb = |s: &ms3l_schemas::TrainerStatus| statuses.push(*s);
        tch::manual_seed(21);
        let mut policy = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
        let report = train::train(
            &mut policy,
            &data,
            &data,
            &cfg,
            &mut Hooks { iteration: 3, status: Some(&mut cb), stop: None },
        )
        .unwrap();
        (report, statuses)
    };
    let (report, statuses) = run();
    // 240 samples in blocks of ≤ 30 frames per episode: 12 blocks, 10 % rounded up = 2 held out.
    assert_eq!(report.nav_val_samples, 60);
    assert_eq!(report.nav_train_samples, 180);
    assert_eq!(report.nav.len(), 2);
    assert!(report.nav.iter().all(|e| e.val_loss.is_finite()));
    assert!(report.record.last().unwrap().val_accuracy.is_some());
    assert!(statuses.iter().all(|s| s.iteration == 3));
    let last = statuses.last().unwrap();
    assert_eq!(last.phase().unwrap(), ms3l_schemas::TrainerPhase::TrainingRecord);
    assert!((last.progress - 1.0).abs() < 1e-6);
    let (again, _) = run();
    assert_eq!(report.nav[1].train_loss, again.nav[1].train_loss, "same seed, same run");
}

#[test]
fn warm_start_and_checkpoints_carry_the_weights() {
    let _turn = torch_turn();
    tch::set_num_threads(1);
    let data = set(2, 8, 8, turn_label);
    tch::manual_seed(9);
    let mut policy = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
    let cfg = TrainConfig { epochs: 5, record_epochs: 2, ..config() };
    let report = train::train(&mut policy, &data, &data, &cfg, &mut Hooks::default()).unwrap();
    let dir = std::env::temp_dir().join(format!("ms3l-warm-{}", std::process::id()));
    let meta = ms3l_learn::checkpoint::CheckpointMeta {
        format: ms3l_learn::checkpoint::FORMAT_VERSION,
        network: String::new(),
        architecture: Arch::Code,
        preset: "code".into(),
        input_size: SIDE as i64,
        iteration: 0,
        datasets: vec!["synthetic".into()],
        validation_losses: Default::default(),
        record_ranks: vec![],
    };
    policy.save(&dir, &meta).unwrap();
    let (loaded, m) = Policy::load(&dir, Device::Cpu).unwrap();
    assert_eq!(m.input_size, SIDE as i64);
    let x = Tensor::from_slice(&data.images[..3 * SIDE * SIDE])
        .view([1, 3, SIDE as i64, SIDE as i64])
        .to_kind(Kind::Float)
        / 255.0;
    let (a, p) = policy.act(&x);
    let (b, q) = loaded.act(&x);
    assert!(a.allclose(&b, 0.0, 0.0, false) && p.allclose(&q, 0.0, 0.0, false));
    // Warm start: one more epoch from the loaded weights begins where the last run ended.
    let mut warm = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
    warm.load_weights(&dir).unwrap();
    let stats = train::train_nav(
        &mut warm,
        &data,
        &TrainConfig { epochs: 1, ..cfg.clone() },
        &mut Hooks::default(),
    )
    .unwrap()
    .stats;
    let cold_first = report.nav[0].train_loss;
    assert!(
        stats[0].train_loss < cold_first,
        "warm {} vs cold {}",
        stats[0].train_loss,
        cold_first
    );
    // A warm start that more training only makes worse (a learning rate far too high) ends
    // with the weights it started from: early stopping counts them as epoch 0.
    let mut spoilt = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
    spoilt.load_weights(&dir).unwrap();
    let harsh = TrainConfig {
        epochs: 2,
        nav_lr: 10.0,
        val_fraction: 0.5,
        patience: Some(4),
        warm_start: true,
        ..cfg.clone()
    };
    let trained = train::train_nav(&mut spoilt, &data, &harsh, &mut Hooks::default()).unwrap();
    let kept: Vec<u32> = trained.stats.iter().filter(|e| e.kept).map(|e| e.epoch).collect();
    assert_eq!(kept, [0], "the start is kept: {:?}", trained.stats);
    let (c, _) = spoilt.act(&x);
    assert!(c.allclose(&a, 0.0, 0.0, false), "the warm start's weights are back");
    // A head from another run next to this net is refused, and the caller keeps its policy.
    let sidecar = dir.join("record.json");
    let text =
        std::fs::read_to_string(&sidecar).unwrap().replace("\"iteration\": 0", "\"iteration\": 3");
    std::fs::write(&sidecar, text).unwrap();
    let e = Policy::load(&dir, Device::Cpu).unwrap_err().to_string();
    assert!(e.contains("not from the run"), "{e}");
    assert!(warm.load_weights(&dir).is_err());
    // Saving again replaces the folder whole.
    policy.save(&dir, &meta).unwrap();
    assert!(Policy::load(&dir, Device::Cpu).is_ok());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_stop_request_ends_training_after_the_current_batch_and_bad_data_is_an_error() {
    use std::sync::atomic::{AtomicBool, Ordering};
    let _turn = torch_turn();
    tch::set_num_threads(1);
    let data = set(4, 40, 11, turn_label);
    let cfg = TrainConfig { epochs: 3, batch: 16, ..config() };
    let stop = AtomicBool::new(false);
    let mut batches = 0;
    let mut cb = |_: &ms3l_schemas::TrainerStatus| {
        batches += 1;
        if batches == 3 {
            stop.store(true, Ordering::Relaxed);
        }
    };
    let mut policy = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
    let mut hooks = Hooks { iteration: 0, status: Some(&mut cb), stop: Some(&stop) };
    let e = train::train(&mut policy, &data, &data, &cfg, &mut hooks).unwrap_err();
    assert!(matches!(e, train::TrainError::Stopped), "{e}");
    assert_eq!(batches, 3, "no batch after the request");
    // Images of another side than the networks' input: an error, not an abort inside libtorch.
    let mut wrong = Policy::new(Arch::Code, 2 * SIDE as i64, Device::Cpu);
    let e = train::train_nav(&mut wrong, &data, &cfg, &mut Hooks::default()).unwrap_err();
    assert!(e.to_string().contains("the networks take"), "{e}");
}

/// Writes `frames` operator frames of the two kinds into a dataset folder (HWC images, as the
/// recorder stores them), labelled by `turn_label`.
fn write_part(dir: &std::path::Path, frames: usize, seed: u64) {
    use ms3l_formats::dataset::{DatasetWriter, EpisodeMeta, Frame};
    use ms3l_formats::sample::SampleRecord;
    let mut ds = DatasetWriter::open(dir).unwrap();
    let mut ep = ds.begin(EpisodeMeta { mode: "teleop".into(), ..Default::default() }).unwrap();
    for f in 0..frames {
        let kind = f % 2;
        let chw = image(kind, seed * 1_000_003 + f as u64);
        let n = SIDE * SIDE;
        let hwc: Vec<u8> = (0..n * 3).map(|k| chw[(k % 3) * n + k / 3]).collect();
        let (label, source) = turn_label(kind);
        let record = SampleRecord {
            frame_seq: f as u64,
            stamp_ns: 1_000_000_000 + f as u64 * 33_333_333,
            mode: "teleop".into(),
            label,
            label_source: source,
            human: Some(label),
            human_from: None,
            sensor: [1.0, 0.0],
            sensor_state: "DepthForward".into(),
            sensor_reason: "Clear".into(),
            nav: None,
            executed: label,
            executed_source: "human".into(),
            p_record: None,
            deviation: None,
            sonar_m: [None, None],
        };
        let frame = Frame {
            image: &hwc,
            image_size: (SIDE as u32, SIDE as u32),
            depth: None,
            record: &record,
        };
        ep.write(&frame).unwrap();
    }
    ds.finish(ep).unwrap();
}

#[test]
fn a_heldout_set_scores_each_part_with_an_episode_and_all_of_them() {
    let _turn = torch_turn();
    tch::set_num_threads(1);
    let root = std::env::temp_dir().join(format!("ms3l-heldout-set-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (seen, missing) = (root.join("seen"), root.join("missing"));
    write_part(&seen, 24, 3);
    let set = ms3l_learn::heldout::HeldoutSet::new(vec![
        ("seen".into(), seen.clone()),
        ("unseen".into(), missing.clone()),
    ]);
    // A net trained on the two kinds beats the mean label on frames it never saw.
    let data = set_of_turns();
    tch::manual_seed(5);
    let mut policy = Policy::new(Arch::Code, SIDE as i64, Device::Cpu);
    train::train_nav(&mut policy, &data, &config(), &mut Hooks::default()).unwrap();
    let mean = ms3l_learn::heldout::mean_label(&data);
    let scores = set.score(&policy, mean).unwrap();
    let names: Vec<&str> = scores.iter().map(|p| p.part.as_str()).collect();
    assert_eq!(names, ["seen", ms3l_learn::heldout::ALL_PARTS], "the empty part is skipped");
    let direct = SampleSet::load(std::slice::from_ref(&seen), SIDE).unwrap();
    let expected = ms3l_learn::heldout::score(&policy, &direct, mean).unwrap();
    assert_eq!(scores[0].score, expected);
    assert_eq!(scores[0].score.samples, 24);
    assert!(scores[0].score.skill < 0.5, "{:?}", scores[0].score);
    assert_eq!(scores[1].score.skill, scores[0].score.skill);
    // A part whose episodes are gone is skipped, not an error.
    std::fs::remove_dir_all(&seen).unwrap();
    assert!(set.score(&policy, mean).unwrap().is_empty());
    std::fs::remove_dir_all(&root).unwrap();
}

fn set_of_turns() -> SampleSet {
    set(6, 8, 9, turn_label)
}
