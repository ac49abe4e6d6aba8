//! The `graspline` binary as a user runs it.

use std::process::Command;

const GRASPLINE: &str = env!("CARGO_BIN_EXE_graspline");

#[test]
fn bench_bus_json_has_one_row_per_transport_and_message() {
    let out = Command::new(GRASPLINE)
        .args([
            "bench",
            "bus",
            "--json",
            "--samples",
            "50",
            "--burst",
            "200",
            "--warmup",
            "10",
        ])
        .output()
        .expect("run graspline");
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let rows = json["results"].as_array().expect("results array");
    let mut seen: Vec<(String, String)> = rows
        .iter()
        .map(|r| {
            for key in ["p50_us", "p99_us", "msgs_per_s"] {
                let v = r[key]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{key} missing in {r}"));
                assert!(v > 0.0 && v.is_finite(), "{key} = {v}");
            }
            assert!(r["p99_us"].as_f64() >= r["p50_us"].as_f64(), "{r}");
            (
                r["transport"].as_str().unwrap().into(),
                r["message"].as_str().unwrap().into(),
            )
        })
        .collect();
    seen.sort();
    let expected: Vec<(String, String)> = [
        ("iceoryx2", "image"),
        ("iceoryx2", "reason"),
        ("zenoh", "image"),
        ("zenoh", "reason"),
    ]
    .iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    assert_eq!(seen, expected);
}

#[test]
fn bad_arguments_exit_non_zero_with_one_line() {
    let out = Command::new(GRASPLINE)
        .args(["bench", "bus", "--samples", "0"])
        .output()
        .expect("run graspline");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        stderr.trim(),
        "graspline: --samples and --burst must be at least 1"
    );

    let out = Command::new(GRASPLINE)
        .args(["peers", "--root", "Not Valid"])
        .output()
        .expect("run graspline");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("--root"), "{stderr}");
}

#[test]
fn sim_calibrate_json_gives_every_outcome_at_least_15_percent() {
    let out = Command::new(GRASPLINE)
        .args(["sim", "calibrate", "--json", "--n", "1000", "--seed", "1"])
        .output()
        .expect("run graspline");
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(json["n"], 1000);
    let split = &json["split"];
    let mut total = 0.0;
    for key in ["collision", "pushed_out", "slipped", "success"] {
        let share = split[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key} missing in {split}"));
        assert!(share >= 0.15, "{key} = {share}: {split}");
        total += share;
    }
    assert!((total - 1.0).abs() < 1e-9, "{split}");
}
