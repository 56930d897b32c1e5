//! The `ms3l` binary as a user runs it: no environment variables set.

use std::process::Command;

fn ms3l() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ms3l"));
    // What a user's shell would have: no LD_LIBRARY_PATH, no LIBTORCH settings, no venv.
    cmd.env_clear().env("PATH", "/usr/bin:/bin");
    cmd
}

#[test]
fn bench_ipc_json_has_every_cell_and_field() {
    let out = ms3l()
        .args(["bench", "ipc", "--json", "--samples", "200", "--warmup", "20", "--no-pin"])
        .args(["--payloads", "64,49152"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    let results = v["results"].as_array().expect("results array");
    assert_eq!(results.len(), 2 * 2 * 2);
    for r in results {
        assert!(matches!(r["transport"].as_str(), Some("iceoryx2" | "uds")), "{r}");
        assert!(matches!(r["wake"].as_str(), Some("event" | "poll")), "{r}");
        assert!(matches!(r["payload_bytes"].as_u64(), Some(64 | 49152)), "{r}");
        assert_eq!(r["samples"].as_u64(), Some(200));
        for k in ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"] {
            assert!(r[k].as_f64().is_some_and(|x| x > 0.0), "{k} in {r}");
        }
    }
}

#[test]
fn bench_ipc_table_reports_ratios_and_targets() {
    let out = ms3l()
        .args(["bench", "ipc", "--samples", "200", "--warmup", "20", "--no-pin", "--wake", "event"])
        // The stereo-pair payload of the transport targets (docs/benchmarks.md) and the 64 B wake-up its p99 is compared with.
        .args(["--payloads", "64,1516032"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("p50 ratio uds / iceoryx2"), "{text}");
    assert!(text.contains("p99"), "{text}");
    // The verdict lines name both targets (their outcome depends on the machine, not checked here).
    assert_eq!(
        text.lines().filter(|l| l.starts_with("PASS") || l.starts_with("MISS")).count(),
        2,
        "{text}"
    );
    assert!(text.contains("× uds event p99 at 64 B"), "{text}");
}

#[test]
fn doctor_runs_every_check_without_environment() {
    let out = ms3l().arg("doctor").output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    for name in [
        "shared memory",
        "iceoryx2",
        "libtorch",
        "cuda",
        "opencv",
        "serial ports",
        "real-time priority",
    ] {
        assert!(text.contains(name), "missing {name} in\n{text}");
    }
    // libtorch loads through the RUNPATH alone.
    assert!(text.lines().any(|l| l.contains("libtorch") && l.starts_with("[ok")), "{text}");
}

#[test]
fn peer_without_settings_explains_itself() {
    let out = ms3l().args(["bench", "ipc-peer"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("MS3L_BENCH_PEER"));
}

fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[1..4], b"PNG", "{}", path.display());
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

#[test]
fn sim_snapshot_writes_the_four_images() {
    let out = std::env::temp_dir().join(format!("ms3l-snap-{}", std::process::id()));
    let status = ms3l()
        .args(["sim", "snapshot", "--scene", "classroom", "--seed", "3", "--steps", "5"])
        .args(["--width", "320", "--height", "180", "--out"])
        .arg(&out)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    for name in ["left.png", "right.png", "depth.png"] {
        assert_eq!(png_size(&out.join(name)), (320, 180), "{name}");
    }
    let (w, h) = png_size(&out.join("map.png"));
    assert!(w > 200 && h > 200, "map {w}×{h}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn sim_bench_json_and_expert_metrics() {
    let out = ms3l().args(["sim", "bench", "--json", "--steps", "10"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 6);
    for r in results {
        assert!(matches!(r["width"].as_u64(), Some(672 | 128)), "{r}");
        assert!(matches!(r["depth_mode"].as_str(), Some("model" | "sgbm")), "{r}");
        assert!(r["steps_per_s"].as_f64().is_some_and(|x| x > 0.0), "{r}");
    }
    let out = ms3l()
        .args(["sim", "episode", "--scene", "hallway", "--seconds", "20", "--width", "128"])
        .args(["--height", "96"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let m: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(m["travelled_m"].as_f64().unwrap() > 5.0, "{m}");
    assert_eq!(m["collisions"].as_u64(), Some(0), "{m}");
}

#[test]
fn a_bad_scene_is_reported_with_file_and_line() {
    let dir = std::env::temp_dir().join(format!("ms3l-badscene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(
        &path,
        "name = \"bad\"\n[[walls]]\npoints = [[0, 0], [1, 0]]\nmaterial = \"marble\"\n",
    )
    .unwrap();
    let out = ms3l()
        .args(["sim", "snapshot", "--out"])
        .arg(&dir)
        .arg("--scene")
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:4:") && err.contains("marble"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn temp(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("ms3l-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run_ok(cmd: &mut Command) -> serde_json::Value {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let last = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
    serde_json::from_str(&last).unwrap_or_else(|e| panic!("{e}: {last}"))
}

/// Record an expert episode, train on it, drive with the result: the learning path end to end.
#[test]
fn record_train_and_drive_with_the_trained_networks() {
    let (data, model) = (temp("data"), temp("model"));
    let ep = run_ok(
        ms3l()
            .args(["sim", "episode", "--mode", "teleop", "--seconds", "8", "--seed", "2"])
            .args(["--width", "128", "--height", "96", "--record"])
            .arg(&data),
    );
    assert_eq!(ep["recorded"].as_u64(), Some(240), "{ep}");
    assert!(data.join("index.json").exists() && data.join("episode-0000.mcap").exists());

    let report = run_ok(
        ms3l()
            .args(["train", "--preset", "quick", "--epochs", "2", "--record-epochs", "2"])
            .args(["--input", "32", "--threads", "2", "--json", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(&model),
    );
    assert_eq!(report["nav"].as_array().unwrap().len(), 2, "{report}");
    // `quick` leaves out the operator's idle start (sticks centred before it reacts).
    let idle = report["nav_idle_dropped"].as_u64().unwrap();
    assert!((1..40).contains(&idle), "{report}");
    assert_eq!(
        report["nav_train_samples"].as_u64().unwrap()
            + report["nav_val_samples"].as_u64().unwrap()
            + idle,
        240
    );
    for f in ["nav.safetensors", "nav.json", "record.safetensors", "record.json", "report.json"] {
        assert!(model.join(f).exists(), "{f} missing");
    }
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("nav.json")).unwrap()).unwrap();
    assert_eq!(sidecar["input_size"].as_i64(), Some(32));
    assert_eq!(sidecar["preset"].as_str(), Some("quick"));

    // The networks drive (autonomous) and self-supervised MS3L records with sensor labels.
    let auto = run_ok(
        ms3l()
            .args(["sim", "episode", "--mode", "autonomous", "--seconds", "2", "--width", "128"])
            .args(["--height", "96", "--model"])
            .arg(&model),
    );
    assert!(auto["executed"]["nav"].as_u64().unwrap() > 0, "{auto}");
    let ss_data = temp("ss");
    let ss = run_ok(
        ms3l()
            .args(["sim", "episode", "--mode", "self_supervised", "--seconds", "2", "--beta", "0"])
            .args(["--width", "128", "--height", "96", "--model"])
            .arg(&model)
            .arg("--record")
            .arg(&ss_data),
    );
    // β = 0 keeps every frame the networks drive (recovery frames are never kept).
    assert_eq!(ss["recorded"].as_u64(), ss["executed"]["nav"].as_u64(), "{ss}");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ss_data.join("index.json")).unwrap())
            .unwrap();
    assert!(index["episodes"][0]["labels"]["sensor"].as_u64().unwrap() > 0, "{index}");

    // Warm start from the checkpoint; a checkpoint of another input size is refused clearly.
    let warm = temp("warm");
    let out = ms3l()
        .args([
            "train",
            "--preset",
            "quick",
            "--epochs",
            "1",
            "--record-epochs",
            "1",
            "--input",
            "64",
        ])
        .arg("--data")
        .arg(&data)
        .arg("--init")
        .arg(&model)
        .arg("--out")
        .arg(&warm)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nav.safetensors") && err.contains("32"), "{err}");
    for d in [data, model, ss_data, warm] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn network_modes_without_a_model_and_bad_datasets_are_refused() {
    let out =
        ms3l().args(["sim", "episode", "--mode", "autonomous", "--seconds", "1"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--model"));
    let empty = temp("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out =
        ms3l().args(["train", "--out", "/tmp/unused", "--data"]).arg(&empty).output().unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("no samples"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A profile file of one's own: a misspelt key is reported with the file and line.
    let profile = empty.join("mine.toml");
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../profiles/quick.toml"))
            .unwrap()
            .replace("record_lr", "recording_lr");
    std::fs::write(&profile, text).unwrap();
    let out = ms3l()
        .args(["train", "--out", "/tmp/unused", "--data"])
        .arg(&empty)
        .arg("--preset")
        .arg(&profile)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("mine.toml: line 9") && err.contains("recording_lr"), "{err}");
    let _ = std::fs::remove_dir_all(empty);
}

/// The benchmark against PyTorch eager runs and reports both sides (its numbers are in the README;
/// here the input is tiny so the check is about the plumbing, not the speed).
#[test]
fn bench_inference_and_training_json_against_pytorch() {
    for what in ["inference", "training"] {
        let v = run_ok(
            ms3l()
                .args([
                    "bench",
                    what,
                    "--json",
                    "--input",
                    "32",
                    "--batch",
                    "1,4",
                    "--threads",
                    "1",
                ])
                .args(["--seconds", "0", "--min-iters", "3", "--warmup", "1", "--rounds", "1"]),
        );
        let results = v["results"].as_array().unwrap();
        assert_eq!(results.len(), 4, "{v}");
        for r in results {
            assert_eq!(r["what"].as_str(), Some(what));
            assert!(matches!(r["arch"].as_str(), Some("code" | "paper")), "{r}");
            assert!(matches!(r["batch"].as_i64(), Some(1 | 4)), "{r}");
            let (rust, torch, ratio) = (
                r["rust_ms"].as_f64().unwrap(),
                r["torch_ms"].as_f64().unwrap(),
                r["ratio"].as_f64().unwrap(),
            );
            assert!(rust > 0.0 && torch > 0.0, "{r}");
            assert!((ratio - rust / torch).abs() < 1e-9, "{r}");
            assert_eq!(r["iters"].as_u64(), Some(3));
            assert!(r["rust_min_ms"].as_f64().unwrap() <= rust, "{r}");
        }
    }
}
