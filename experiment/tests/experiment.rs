//! `ms3l experiment` end to end on the `tiny` preset: every phase runs, the report, figures, CSV
//! and JSON exist and agree with the stored steps, an interrupted run resumes from its last
//! finished step reusing the stored outputs, and no self-supervised sample carries a human label.

// Test code: a failed unwrap is a failed test, with its location.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use ms3l_experiment::report::Results;
use ms3l_experiment::{Event, ExperimentError, ExperimentOptions, StepOutput, plan, run};
use ms3l_formats::dataset::SampleSet;
use ms3l_formats::sample::LabelSource;
use ms3l_policy::profile::Profile;

fn options(out: &Path, stop_after: Option<usize>) -> ExperimentOptions {
    let mut profile = Profile::builtin("tiny").unwrap();
    profile.experiment.train_seed_per_iteration = true;
    ExperimentOptions {
        preset: "tiny".into(),
        profile,
        out: out.to_path_buf(),
        seeds: 1,
        device: ms3l_learn::device::DeviceChoice::Cpu,
        stop_after,
        pretrain_only: false,
    }
}

fn step_files(out: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = vec![];
    let mut dirs = vec![out.join("steps")];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else {
                let bytes = std::fs::read(&p).unwrap();
                files.push((p, bytes));
            }
        }
    }
    files.sort();
    files
}

fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    (info.width, info.height)
}

#[test]
fn the_tiny_experiment_runs_resumes_and_reports() {
    let out = std::env::temp_dir().join(format!("ms3l-experiment-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let opts = options(&out, Some(9));
    let steps = plan(&opts.profile.experiment, opts.profile.control.beta, 0);
    assert_eq!(steps.len(), 81, "{steps:?}");

    // Interrupted after 9 steps.
    let mut names = vec![];
    let err = run(&opts, &mut |e| {
        if let Event::Step { name, reused, .. } = e {
            names.push((name.to_string(), reused));
        }
    })
    .unwrap_err();
    assert!(matches!(err, ExperimentError::Interrupted { steps: 9 }), "{err}");
    let stored = step_files(&out);
    assert_eq!(stored.len(), 9);
    assert!(names.iter().all(|(_, reused)| !reused));

    // Resumed: the 9 stored steps are reused as they are, the rest run.
    let mut reused = vec![];
    let outcome = run(&options(&out, None), &mut |e| {
        if let Event::Step { name, reused: r, .. } = e {
            reused.push((name.to_string(), r));
        }
    })
    .unwrap();
    assert_eq!(outcome.steps.len(), 81);
    assert_eq!(outcome.fresh, 81 - 9);
    assert_eq!(reused.iter().filter(|r| r.1).count(), 9);
    assert!(reused[..9].iter().all(|r| r.1) && reused[9..].iter().all(|r| !r.1));
    assert_eq!(reused.iter().map(|r| r.0.clone()).collect::<Vec<_>>(), steps);
    let after = step_files(&out);
    assert_eq!(after.len(), 81);
    for (path, bytes) in &stored {
        let now = after.iter().find(|(p, _)| p == path).unwrap();
        assert_eq!(&now.1, bytes, "{} changed on resume", path.display());
    }
    let log = std::fs::read_to_string(out.join("steps.log")).unwrap();
    assert_eq!(log.lines().filter(|l| l.contains(" reused ")).count(), 9);

    // The report and what it is made of.
    for f in [
        "report.md",
        "results.json",
        "config.json",
        "table1.csv",
        "recording.csv",
        "losses.csv",
        "per_iteration.csv",
        "beta.csv",
        "comparison.csv",
        "heldout.csv",
        "teacher.csv",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    for f in [
        "fig4a_losses.png",
        "fig4b_collision.png",
        "fig5_omega.png",
        "fig6_beta_samples.png",
        "fig7_comparison.png",
        "beta.png",
        "p_record.png",
    ] {
        let (w, h) = png_size(&out.join(f));
        assert!(w >= 300 && h >= 100, "{f}: {w}×{h}");
    }
    let results: Results =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let recorded = |name: &str| match outcome.get(name) {
        Some(StepOutput::Episodes(e)) => e.recorded as f64,
        other => panic!("{name}: {other:?}"),
    };
    assert_eq!(results.table1.ms3l[0], recorded("seed-0/collect-dn0"));
    for i in 1..=4 {
        assert_eq!(results.table1.ms3l[i], recorded(&format!("seed-0/ms3l/iter-{i}")));
        assert_eq!(results.table1.dagger[i], recorded(&format!("seed-0/dagger/iter-{i}")));
        // DAgger keeps every frame; the operator labels them all.
        assert_eq!(results.table1.dagger[i], 60.0);
    }
    assert_eq!(results.table1.ms3l_total, results.table1.ms3l.iter().sum::<f64>());
    assert!(
        (results.table1.ratio - results.table1.dagger_total / results.table1.ms3l_total).abs()
            < 1e-12
    );
    assert_eq!(results.comparison.len(), 12);
    // MS3L, DAgger and the three control lines, iterations 0–4; one seed, so one sample each.
    assert_eq!(results.per_iteration.len(), 25);
    assert!(results.per_iteration.iter().all(|e| e.seed_distances.len() == 1));
    for e in results.per_iteration.iter().chain(&results.comparison) {
        let mean = e.distances.iter().sum::<f64>() / e.distances.len() as f64;
        assert!((e.seed_distances[0] - mean).abs() < 1e-9 && e.distance_m.n == 1, "{e:?}");
    }
    assert_eq!(results.beta_study.len(), 3);
    assert!(results.comparison.iter().all(|e| e.trials == 2));
    assert!(!results.claims.is_empty());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let row = results.table1.ms3l.iter().map(|x| format!("{x:.0}")).collect::<Vec<_>>().join(" | ");
    assert!(md.contains(&format!("| MS3L here | {row} |")), "{md}");
    for c in &results.claims {
        assert!(md.contains(&c.claim), "claim {:?} not in the report", c.claim);
    }
    let csv = std::fs::read_to_string(out.join("table1.csv")).unwrap();
    let line1: Vec<&str> = csv.lines().nth(2).unwrap().split(',').collect();
    assert_eq!(line1[0], "1");
    assert_eq!(line1[1].parse::<f64>().unwrap(), results.table1.ms3l[1]);
    assert_eq!(line1[3], "351");
    let comparison = std::fs::read_to_string(out.join("comparison.csv")).unwrap();
    assert_eq!(comparison.lines().count(), 13);

    // The held-out set: recorded once, before pre-training, in its own folders; every training
    // scored on each part and on all of it, and the report's rows are the stored scores.
    assert_eq!(
        &steps[2..5],
        ["seed-0/heldout-seen", "seed-0/heldout-reversed", "seed-0/heldout-unseen"]
    );
    let heldout_frames = |part: &str| match outcome.get(&format!("seed-0/heldout-{part}")) {
        Some(StepOutput::Episodes(e)) => {
            assert_eq!(e.dataset, PathBuf::from(format!("seed-0/heldout/{part}")));
            e.recorded as usize
        }
        other => panic!("{part}: {other:?}"),
    };
    let recorded: Vec<usize> = ["seen", "reversed", "unseen"].map(heldout_frames).to_vec();
    assert!(recorded.iter().all(|&n| n > 0), "held-out frames {recorded:?}");
    // Scored are the recorded frames less the operator's idle ones (each episode starts with
    // some: the operator has not reacted yet).
    let frames: Vec<usize> = ["seen", "reversed", "unseen"]
        .map(|part| {
            let mut set =
                SampleSet::load(&[out.join(format!("seed-0/heldout/{part}"))], 16).unwrap();
            assert!(set.drop_idle() > 0, "{part}: no idle start");
            set.len()
        })
        .to_vec();
    assert!(frames.iter().zip(&recorded).all(|(f, r)| f < r && *f > 0), "{frames:?}");
    if let Some(StepOutput::Episodes(e)) = outcome.get("seed-0/heldout-unseen") {
        assert!(e.episodes.iter().all(|ep| ep.scene == "atrium"));
    }
    let trainings: Vec<_> = outcome
        .steps
        .iter()
        .filter_map(|s| match &s.output {
            StepOutput::Train(t) => Some((s.name.clone(), t)),
            _ => None,
        })
        .collect();
    assert_eq!(trainings.len(), results.losses.len());
    for (name, t) in &trainings {
        let parts: Vec<&str> = t.heldout.iter().map(|h| h.part.as_str()).collect();
        assert_eq!(parts, ["seen", "reversed", "unseen", "all"], "{name}");
        for (h, n) in t.heldout.iter().zip(frames.iter().chain([&frames.iter().sum()])) {
            assert_eq!(h.score.samples, *n, "{name} {}", h.part);
            assert!(h.score.skill.is_finite() && h.score.skill > 0.0, "{name}: {:?}", h.score);
        }
    }
    assert_eq!(results.heldout.len(), 4 * trainings.len());
    for row in &results.heldout {
        let step = if row.iteration == 0 {
            "seed-0/ms3l/train-0".to_string()
        } else {
            format!("seed-0/{}/train-{}", row.line, row.iteration)
        };
        let (_, t) = trainings.iter().find(|(n, _)| *n == step).unwrap();
        let stored = t.heldout.iter().find(|h| h.part == row.part).unwrap();
        assert_eq!(stored.score.skill.to_bits(), row.score.skill.to_bits(), "{step}");
    }
    let pretrained = &results.losses[0];
    let all0 = trainings[0].1.heldout.iter().find(|h| h.part == "all").unwrap().score;
    assert_eq!(pretrained.heldout_skill, all0.skill);
    assert!(md.contains("## The held-out set"));
    let heldout_csv = std::fs::read_to_string(out.join("heldout.csv")).unwrap();
    assert_eq!(heldout_csv.lines().count(), 1 + results.heldout.len());

    // The control lines. No new data: no episodes, every retraining on D_n⁰ alone.
    let nav_samples = |step: &str| match outcome.get(step) {
        Some(StepOutput::Train(t)) => t.nav_samples,
        other => panic!("{step}: {other:?}"),
    };
    let demo = nav_samples("seed-0/ms3l/train-0");
    for i in 1..=4 {
        assert!(outcome.get(&format!("seed-0/no-new-data/iter-{i}")).is_none());
        assert_eq!(nav_samples(&format!("seed-0/no-new-data/train-{i}")), demo);
    }
    // Each iteration draws its own training seed, the same in every line: no-new-data's
    // retraining is another draw on D_n⁰, not a copy of the pre-trained net.
    let train_seed = |line: &str, model: u32| {
        let path = out.join(format!("seed-0/{line}/models/model-{model:04}/report.json"));
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        report["config"]["seed"].as_u64().unwrap()
    };
    assert_eq!(train_seed("ms3l", 1), 0);
    for i in 1..=4u32 {
        assert_eq!(train_seed("ms3l", i + 1), u64::from(i));
        assert_eq!(train_seed("no-new-data", i + 1), u64::from(i));
    }
    let weights = |line: &str, model: u32| {
        std::fs::read(out.join(format!("seed-0/{line}/models/model-{model:04}/nav.safetensors")))
            .unwrap()
    };
    assert_ne!(weights("no-new-data", 2), weights("ms3l", 1));
    // Random subset: as many frames per scene as MS3L recorded there, short only by frames the
    // net did not drive (a drawn frame passes to the next it drives), all labelled by π_s.
    let episodes = |step: &str| match outcome.get(step) {
        Some(StepOutput::Episodes(e)) => e.clone(),
        other => panic!("{step}: {other:?}"),
    };
    let mut random_total = 0;
    for i in 1..=4 {
        let ms3l = episodes(&format!("seed-0/ms3l/iter-{i}"));
        let random = episodes(&format!("seed-0/random-subset/iter-{i}"));
        for (m, r) in ms3l.episodes.iter().zip(&random.episodes) {
            let not_nav = r.result.frames - r.result.executed.get("nav").copied().unwrap_or(0);
            assert!(r.result.recorded <= m.result.recorded, "iteration {i}: {r:?}");
            assert!(r.result.recorded + not_nav >= m.result.recorded, "iteration {i}: {r:?}");
        }
        random_total += random.recorded;
        let dir = out.join(format!("seed-0/random-subset/datasets/dn-{i:04}"));
        if let Ok(set) = SampleSet::load(std::slice::from_ref(&dir), 32) {
            assert!(set.sources.iter().all(|s| *s == LabelSource::Sensor));
        }
        assert_eq!(
            nav_samples(&format!("seed-0/random-subset/train-{i}")) as u64,
            demo as u64
                + (1..=i)
                    .map(|j| episodes(&format!("seed-0/random-subset/iter-{j}")).recorded)
                    .sum::<u64>()
        );
    }
    assert!(random_total > 0, "the random subset recorded nothing");
    assert!(md.contains("no-new-data") && md.contains("random-subset"));
    assert!(results.claims.iter().any(|c| c.here.contains("random-subset")));

    // Head-selected, operator-labelled: its first iteration drives MS3L's net on MS3L's seeds,
    // so the head keeps the same frames; every label is the operator's.
    let (ms3l, head) = (episodes("seed-0/ms3l/iter-1"), episodes("seed-0/head-operator/iter-1"));
    assert_eq!(head.recorded, ms3l.recorded);
    for i in 1..=4 {
        let dir = out.join(format!("seed-0/head-operator/datasets/dn-{i:04}"));
        if let Ok(set) = SampleSet::load(std::slice::from_ref(&dir), 32) {
            assert!(set.sources.iter().all(|s| *s == LabelSource::Human), "iteration {i}");
        }
    }
    assert!(md.contains("head-operator"));
    assert!(results.claims.iter().any(|c| c.here.contains("head-operator")));

    // The teacher: every frame MS3L's net drove in its iterations, split by what was kept.
    let ms3l_kept: u64 = (1..=4)
        .map(|i| {
            let e = episodes(&format!("seed-0/ms3l/iter-{i}"));
            e.recorded - e.stats.crash_frames
        })
        .sum();
    let all = results.teacher.iter().find(|t| t.line == "ms3l" && t.state == "all").unwrap();
    assert_eq!(all.kept.frames, ms3l_kept);
    assert!(all.dropped.frames > 0 && all.kept.planner_turns <= all.kept.frames);
    let teacher_csv = std::fs::read_to_string(out.join("teacher.csv")).unwrap();
    assert_eq!(teacher_csv.lines().count(), 1 + results.teacher.len());

    // The recording rule's threshold was fixed when the head was trained: its rank table is in
    // the checkpoint the iteration ran with.
    let sidecar = out.join("seed-0/ms3l/models").read_dir().unwrap().next().unwrap().unwrap();
    let meta =
        ms3l_learn::checkpoint::read_meta(&sidecar.path().join("record.safetensors")).unwrap();
    assert!(meta.record_ranks.len() > 10, "{meta:?}");

    // The report names the code that ran it.
    assert_eq!(results.commits.len(), 1, "{:?}", results.commits);
    assert!(md.contains(&format!("Ran on commit {}", results.commits[0])));

    // No human label in a self-supervised dataset; DAgger's are all the operator's.
    let side = 32;
    for i in 1..=4 {
        let ss = out.join(format!("seed-0/ms3l/datasets/dn-{i:04}"));
        match SampleSet::load(std::slice::from_ref(&ss), side) {
            Ok(set) => {
                assert!(set.sources.iter().all(|s| *s == LabelSource::Sensor));
                assert!(set.human.iter().all(Option::is_none), "a human label in {}", ss.display());
            }
            // π_θr kept nothing in this iteration.
            Err(ms3l_formats::dataset::DatasetError::Empty(_)) => {
                assert_eq!(results.table1.ms3l[i], 0.0)
            }
            Err(e) => panic!("{}: {e}", ss.display()),
        }
        let dagger = out.join(format!("seed-0/dagger/datasets/dn-{i:04}"));
        let set = SampleSet::load(std::slice::from_ref(&dagger), side).unwrap();
        assert!(set.sources.iter().all(|s| *s == LabelSource::Human));
    }

    // A folder stored before a setting existed resumes when the setting has its default: the
    // stored config without `protocol` and `start_poses`, as an older run wrote it.
    let config_path = out.join("config.json");
    let mut config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&config_path).unwrap()).unwrap();
    let experiment = config["settings"]["experiment"].as_object_mut().unwrap();
    assert!(experiment.remove("protocol").is_some() && experiment.remove("start_poses").is_some());
    std::fs::write(&config_path, serde_json::to_string_pretty(&config).unwrap()).unwrap();

    // Run again: nothing to do, the same numbers.
    let before = std::fs::read_to_string(out.join("results.json")).unwrap();
    let again = run(&options(&out, None), &mut |_| {}).unwrap();
    assert_eq!(again.fresh, 0);
    let after = std::fs::read_to_string(out.join("results.json")).unwrap();
    assert!(before == after, "results.json changed on a rerun that reused every step");

    // Pre-training only: the steps up to π_θn⁰'s evaluation, and a report of what ran.
    let pre = out.with_extension("pretrain");
    let _ = std::fs::remove_dir_all(&pre);
    // It runs under a protocol version, with start poses spread both ways round the routes.
    let mut pre_options = ExperimentOptions { pretrain_only: true, ..options(&pre, None) };
    pre_options.profile.experiment.protocol = Some("test-1".into());
    pre_options.profile.experiment.start_poses = 1;
    let only = run(&pre_options, &mut |_| {}).unwrap();
    let names: Vec<&str> = only.steps.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, steps[..ms3l_experiment::pretrain_steps(&steps)].to_vec());
    assert_eq!(names.last(), Some(&"seed-0/ms3l/eval-0"));
    // What did not run is null in the JSON (NaN).
    let pre_results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(pre.join("results.json")).unwrap()).unwrap();
    assert!(pre_results["losses"][0]["heldout_skill"].as_f64().is_some_and(f64::is_finite));
    assert!(pre_results["table1"]["ms3l"][1].is_null());
    assert_eq!(pre_results["config"]["protocol"], "test-1");
    assert_eq!(pre_results["config"]["start_poses"], 1);
    let report = std::fs::read_to_string(pre.join("report.md")).unwrap();
    assert!(report.contains("version test-1 of the pre-registered protocol"), "{report}");
    assert!(report.contains("2 start poses, 1 each way"), "{report}");
    std::fs::remove_dir_all(&pre).unwrap();

    // Another run's settings in the same folder are refused, naming what differs.
    let mut other = options(&out, None);
    other.profile.experiment.iteration_s = 3.0;
    let err = run(&other, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("experiment.iteration_s"), "{err}");
    std::fs::remove_dir_all(&out).unwrap();
}
