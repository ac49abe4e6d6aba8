//! The `graspline` binary as a user runs it.

use std::process::Command;

const GRASPLINE: &str = env!("CARGO_BIN_EXE_graspline");

/// Runs `graspline args`, asserts it succeeded and parses its stdout.
fn json_of(args: &[&str]) -> serde_json::Value {
    let out = Command::new(GRASPLINE)
        .args(args)
        .output()
        .expect("run graspline");
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

#[test]
fn bench_bus_json_has_one_row_per_transport_and_message() {
    let json = json_of(&[
        "bench",
        "bus",
        "--json",
        "--samples",
        "50",
        "--burst",
        "200",
        "--warmup",
        "10",
    ]);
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
    let json = json_of(&["sim", "calibrate", "--json", "--n", "1000", "--seed", "1"]);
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

#[test]
fn eval_lowering_json_scores_every_method_clean_and_noisy() {
    let json = json_of(&["eval", "lowering", "--json", "--patches", "24"]);
    assert_eq!(json["patches"], 24);
    let rows = json["results"].as_array().expect("results array");
    assert_eq!(rows.len(), 8, "4 methods x clean/noisy");
    for method in ["gde3", "nsga2", "nsga3", "exact"] {
        for noisy in [false, true] {
            let r = rows
                .iter()
                .find(|r| r["method"] == method && r["noisy"] == noisy)
                .unwrap_or_else(|| panic!("no row {method} {noisy}"));
            let n: u64 = ["tp", "fp", "fn", "tn"]
                .iter()
                .map(|k| r[k].as_u64().unwrap())
                .sum();
            assert_eq!(n, 24, "{r}");
            assert!(r["median_ms"].as_f64().unwrap() > 0.0, "{r}");
            assert!(r["mcc"].as_f64().unwrap().abs() <= 1.0, "{r}");
        }
    }
    // The twin searches the truth's angles at every t (the truth only at
    // 0.5 mm steps): whatever the truth finds, it finds.
    let twin = rows
        .iter()
        .find(|r| r["method"] == "exact" && r["noisy"] == false)
        .unwrap();
    assert_eq!(twin["fn"], 0, "{twin}");
}

#[test]
fn eval_lowering_with_a_missing_model_fails_naming_the_file() {
    let out = Command::new(GRASPLINE)
        .args([
            "eval",
            "lowering",
            "--model",
            "/nonexistent/elm.safetensors",
        ])
        .output()
        .expect("run graspline");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/elm.safetensors") && err.lines().count() == 1,
        "{err}"
    );
}
