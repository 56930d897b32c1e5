//! A short `ms3l bench latency` checks the harness itself: the real set (simulator, inference,
//! base driver on the Create 2 emulator) runs, every frame of the window is counted as measured,
//! dropped or unmatched, each frame's stages add up to its end-to-end time, and the report files
//! are written — for the shared-memory set and for the copying one (camera frames through Unix
//! sockets).

use std::process::Command;

#[test]
fn a_short_latency_run_counts_every_frame_and_its_stages_add_up_over_both_transports() {
    let out = std::env::temp_dir().join(format!("ms3l-bench-latency-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(env!("CARGO_BIN_EXE_ms3l"))
        .args(["bench", "latency", "--json", "--frames", "60", "--warmup", "15"])
        .args([
            "--variants",
            "idle,copying",
            "--floor-samples",
            "300",
            "--width",
            "96",
            "--height",
            "72",
        ])
        .arg("--out")
        .arg(&out)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    let report: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let floor = report["floor_p99_us"].as_f64().unwrap();
    assert!(floor > 0.0 && floor < 10_000.0, "{report}");
    let sleeping = report["sleeping_floor_p99_us"].as_f64().unwrap();
    assert!(sleeping > 0.0 && sleeping < 100_000.0, "{report}");
    for (i, name) in ["idle", "copying"].into_iter().enumerate() {
        let v = &report["variants"][i];
        assert_eq!(v["name"], name);
        let n = |k: &str| v[k].as_u64().unwrap();
        assert_eq!(n("frames") + n("unmatched") + n("dropped"), 60, "{v}");
        assert!(n("frames") >= 50, "{v}");
        let e2e = v["e2e_us"]["p50"].as_f64().unwrap();
        let inference = v["inference_us"]["p50"].as_f64().unwrap();
        assert!(e2e > inference && inference > 0.0, "{v}");
        // Each frame: the stages add up to its end to end (to the CSV's rounding).
        let csv = std::fs::read_to_string(out.join(format!("frames-{name}.csv"))).unwrap();
        let mut rows = 0;
        for line in csv.lines().skip(1) {
            let f: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            let sum: f64 = f[..7].iter().sum();
            assert!((sum - f[7]).abs() < 0.01, "{line}");
            assert!(f.iter().all(|x| x.is_finite()) && f[7] > 0.0, "{line}");
            rows += 1;
        }
        assert_eq!(rows as u64, n("frames"));
        assert!(out.join(format!("latency-{name}.png")).is_file());
    }
    // The copying set's frames did cross the sockets (it has no camera topic in shared memory,
    // so every decision above came from a frame read out of one).
    let log = std::fs::read_to_string(out.join("copying/launch.log")).unwrap();
    assert!(log.contains("camera frames over Unix sockets"), "{log}");
    let ratio = &report["copying_over_idle"];
    assert!(ratio["overhead_p50"].as_f64().unwrap() > 0.0, "{report}");
    assert!(out.join("latency.md").is_file());
    let _ = std::fs::remove_dir_all(&out);
}
