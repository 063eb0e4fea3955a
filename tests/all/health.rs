//! Fits that fail say so: the health check of `train`, `eval` and `loop`, its retries from
//! derived seeds, `--keep-unhealthy`, and the records they leave (sidecar, metric table,
//! epochs.parquet), read back with polars and checked against numpy's least squares.

use crate::common;

use common::{fails_with, ok, python, s, tmp};

/// A net whose learning rate is far below one f32 ulp of any weight: Adam cannot move it, so
/// every attempt keeps its random initialisation — a fit that cannot be made healthy, however
/// often it is retried.
const FROZEN: [&str; 6] = [
    "--set",
    "lr=1e-30",
    "--set",
    "min_lr=1e-31",
    "--set",
    "epochs=2",
];

fn pendulum_trace(dir: &std::path::Path) -> std::path::PathBuf {
    let base = dir.join("pendulum");
    ok(&[
        "record",
        "--system",
        "pendulum",
        "--policy",
        "random",
        "--episodes",
        "4",
        "--steps",
        "60",
        "--seed",
        "1",
        "--out",
        s(&base),
    ]);
    base.with_extension("parquet")
}

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_fit_that_cannot_train_fails_in_one_line_and_writes_nothing_unless_kept() {
    let dir = tmp();
    let trace = pendulum_trace(dir.path());
    let out = dir.path().join("frozen");
    let mut args = vec![
        "train",
        "--model",
        "darmdn:3",
        "--trace",
        s(&trace),
        "--out",
        s(&out),
    ];
    args.extend(FROZEN);
    let line = fails_with(&args, "darmdn:3 failed its health check after 3 attempt(s)");
    assert!(line.contains("below ARLin's"), "{line}");
    assert!(line.contains(s(&trace)), "names the trace: {line}");
    assert!(!out.with_extension("json").exists() && !out.with_extension("safetensors").exists());

    // Kept on request: written, marked, every attempt recorded with its own seed.
    args.push("--keep-unhealthy");
    let (success, _, stderr) = common::run(&args);
    assert!(success, "{stderr}");
    assert!(
        stderr.contains("retried 2 time(s), kept unhealthy"),
        "{stderr}"
    );
    let health = &json(&out.with_extension("json"))["training"]["health"];
    assert_eq!(health["kept_unhealthy"], true);
    let attempts = health["attempts"].as_array().unwrap();
    assert_eq!(attempts.len(), 3);
    let seeds: std::collections::BTreeSet<u64> = attempts
        .iter()
        .map(|a| a["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds.len(), 3, "each retry draws its own seed: {seeds:?}");
    assert!(
        seeds.contains(&0),
        "the first attempt is the fit's own seed"
    );
    // ARLin's R2 on the fit's rows, as numpy's least squares computes it.
    let numpy = python(
        "check_health.py",
        &[
            "baseline",
            s(&trace),
            "cos_theta,sin_theta,theta_dot",
            "torque",
        ],
    );
    let numpy: serde_json::Value = serde_json::from_str(numpy.trim()).unwrap();
    for a in attempts {
        assert!(
            a["failed"].as_str().unwrap().contains("below ARLin's"),
            "{a}"
        );
        assert_eq!(a["rows"], numpy["rows"]);
        let (ours, theirs) = (
            a["baseline_r2"].as_f64().unwrap(),
            numpy["r2"].as_f64().unwrap(),
        );
        assert!(
            (ours - theirs).abs() < 1e-9,
            "ARLin R2 {ours} vs numpy {theirs}"
        );
        assert!(a["r2"].as_f64().unwrap() < theirs - 0.25);
    }
    // The same run retries the same way.
    let again = dir.path().join("again");
    let mut args_again = args.clone();
    args_again[6] = s(&again);
    ok(&args_again);
    assert_eq!(
        json(&again.with_extension("json"))["weights_sha256"],
        json(&out.with_extension("json"))["weights_sha256"]
    );
}

#[test]
fn a_healthy_fit_is_checked_once_and_keeps_its_numbers() {
    let dir = tmp();
    let trace = pendulum_trace(dir.path());
    let out = dir.path().join("healthy");
    ok(&[
        "train",
        "--model",
        "pets",
        "--trace",
        s(&trace),
        "--out",
        s(&out),
        "--set",
        "epochs=3",
        "--seed",
        "5",
    ]);
    let sidecar = json(&out.with_extension("json"));
    let health = &sidecar["training"]["health"];
    assert_eq!(health["kept_unhealthy"], false);
    let attempts = health["attempts"].as_array().unwrap();
    assert_eq!(attempts.len(), 1);
    assert!(attempts[0]["failed"].is_null());
    assert_eq!(sidecar["training"]["seed"], 5);
    // One attempt allowed: the same model, bit for bit.
    let once = dir.path().join("once");
    ok(&[
        "train",
        "--model",
        "pets",
        "--trace",
        s(&trace),
        "--out",
        s(&once),
        "--set",
        "epochs=3",
        "--seed",
        "5",
        "--fit-attempts",
        "1",
    ]);
    assert_eq!(
        json(&once.with_extension("json"))["weights_sha256"],
        sidecar["weights_sha256"]
    );
}

#[test]
fn eval_fails_naming_the_fold_or_records_kept_unhealthy_folds_in_its_table() {
    let dir = tmp();
    let trace = pendulum_trace(dir.path());
    let out = dir.path().join("eval");
    let mut args = vec![
        "eval",
        "--models",
        "darmdn:3",
        "--train",
        s(&trace),
        "--out",
        s(&out),
        "--folds",
        "2",
        "--starts",
        "3",
        "--futures",
        "2",
    ];
    args.extend(FROZEN);
    fails_with(&args, "fold 0: darmdn:3 failed its health check");
    assert!(!out.join("metrics.parquet").exists());

    args.push("--keep-unhealthy");
    ok(&args);
    let table = python(
        "check_health.py",
        &["table", s(&out.join("metrics.parquet"))],
    );
    let table: serde_json::Value = serde_json::from_str(table.trim()).unwrap();
    let rows = table["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "two rows per fold: {rows:?}");
    for r in rows {
        assert_eq!(
            (r["split"].as_str(), r["dimension"].as_str()),
            (Some("train"), Some("all"))
        );
        let expected = if r["metric"] == "fit_retries" {
            2.0
        } else {
            1.0
        };
        assert_eq!(r["value"].as_f64(), Some(expected), "{r}");
        let note = r["note"].as_str().unwrap();
        assert!(
            note.contains("attempt 1 (seed") && note.contains("attempt 3"),
            "{note}"
        );
    }
    let report = dir.path().join("table.md");
    ok(&["report", "static", s(&out), "--out", s(&report)]);
    let text = std::fs::read_to_string(&report).unwrap();
    let row = text
        .lines()
        .find(|l| l.starts_with("| darmdn:3 |"))
        .unwrap();
    assert!(row.ends_with("| 2/2 (2 unhealthy) |"), "{row}");
}

#[test]
fn a_loop_epoch_whose_fit_fails_stops_before_planning_or_plans_marked() {
    let dir = tmp();
    let run = dir.path().join("run");
    let mut args = vec![
        "loop",
        "--system",
        "pendulum",
        "--model",
        "darmdn:3",
        "--planner",
        "rs:8",
        "--epochs",
        "3",
        "--steps",
        "30",
        "--seeds",
        "0",
        "--out",
        s(&run),
    ];
    args.extend(FROZEN);
    let (success, _, stderr) = common::run(&args);
    assert!(!success);
    assert!(
        stderr.contains("epoch 2: darmdn:3 failed its health check"),
        "{stderr}"
    );
    // Epoch 1 (random) is kept; no model of epoch 2 was written or planned with.
    assert!(!run.join("seed_0/models/epoch_002.json").exists());
    let rows = mbrl::mbrl_loop::read_epoch_rows(&run.join("seed_0/epochs.parquet")).unwrap();
    assert_eq!(rows.len(), 1);

    let kept = dir.path().join("kept");
    args[14] = s(&kept);
    args.push("--keep-unhealthy");
    ok(&args);
    let epochs = python(
        "check_health.py",
        &["epochs", s(&kept.join("seed_0/epochs.parquet"))],
    );
    let epochs: serde_json::Value = serde_json::from_str(epochs.trim()).unwrap();
    assert_eq!(epochs["fit_retries"], serde_json::json!([null, 2, 2]));
    assert_eq!(
        epochs["fit_unhealthy"],
        serde_json::json!([null, true, true])
    );
    let report = ok(&["report", "loop", s(&kept), "--out", "-"]);
    assert!(report.contains("| 2 (2 unhealthy) |"), "{report}");
}
