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
        .args(["--payloads", "1516032"])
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
