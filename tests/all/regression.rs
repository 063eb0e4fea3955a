//! Behaviour pinned across refactors: the same commands with the same seeds give the numbers
//! recorded with the binary from before the change, bit for bit — trace content hashes,
//! trained weights, planner scores, a short loop and a short evaluation. The simulator's
//! numbers date from main at 3a817eb; the learned models' were re-recorded with main at
//! 93d40cf once the CPU kernels were pinned to AVX2 (`mbrl::determinism`), which makes them
//! the same on every x86-64 machine with AVX2 (the first recording was an AVX-512 machine's).

use crate::common;

use common::{ok, s, tmp};

fn content_hash(path: &std::path::Path) -> String {
    let out = ok(&["info", s(path)]);
    out.lines()
        .find_map(|l| l.strip_prefix("content_hash").map(|h| h.trim().to_string()))
        .expect("info prints the content hash")
}

fn weights(sidecar: &std::path::Path) -> String {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sidecar).unwrap()).unwrap();
    v["weights_sha256"].as_str().unwrap().to_string()
}

#[test]
fn acrobot_numbers_are_those_recorded_before_the_refactor() {
    let dir = tmp();
    let p = |name: &str| dir.path().join(name);
    for (system, name, hash) in [
        (
            "acrobot",
            "raw",
            "11c1684ed0d6fdf0c71475fdf602bf439e09d23b5c5b1c780f0697686bd10253",
        ),
        (
            "acrobot_sincos",
            "sincos",
            "d2e4fb949624bff60047568aa3f06ce6beebfc047b930465c7595773e69afbd3",
        ),
    ] {
        ok(&[
            "record",
            "--system",
            system,
            "--policy",
            "random",
            "--episodes",
            "3",
            "--steps",
            "100",
            "--seed",
            "0",
            "--out",
            s(&p(name)),
        ]);
        assert_eq!(
            content_hash(&p(&format!("{name}.parquet"))),
            hash,
            "{system}"
        );
        assert_eq!(content_hash(&p(&format!("{name}.mcap"))), hash, "{system}");
    }
    let csv = common::reference_csv("acrobot", "linear");
    ok(&[
        "import",
        s(&csv),
        "--system",
        "acrobot",
        "--policy",
        "linear",
        "--out",
        s(&p("linear")),
    ]);
    let linear = p("linear.parquet");
    assert_eq!(
        content_hash(&linear),
        "c5541c72c9a2e381df4237ad14a9c90f15d66a690f83ad7eaae8eb2ab35dd774"
    );
    ok(&[
        "train",
        "--model",
        "darmdn:10",
        "--trace",
        s(&linear),
        "--out",
        s(&p("m")),
        "--set",
        "epochs=3",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--seed",
        "1",
    ]);
    assert_eq!(
        weights(&p("m.json")),
        "fcea9c771444acbbb4eec7f77934e0e9ae42b282204015efd9bc88673af14283"
    );
    for (planner, mean) in [
        ("true-rs:100", 0.30351545836918314),
        ("true-cem:100", 0.32725564569586235),
    ] {
        let out = ok(&[
            "optimum",
            "--system",
            "acrobot",
            "--planner",
            planner,
            "--episodes",
            "2",
            "--steps",
            "50",
            "--seed",
            "3",
        ]);
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(v["mean_reward"].as_f64().unwrap(), mean, "{planner}");
    }
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--policy",
        "rs:50",
        "--model",
        s(&p("m")),
        "--episodes",
        "1",
        "--steps",
        "30",
        "--seed",
        "2",
        "--out",
        s(&p("planned")),
    ]);
    assert_eq!(
        content_hash(&p("planned.parquet")),
        "28252ef50909e097b636ec2321ec460a1d6e6c1c9e6cc34e8fb873c09f2eeab2"
    );
    ok(&[
        "loop",
        "--system",
        "acrobot",
        "--model",
        "darmdn:10",
        "--set",
        "epochs=3",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--planner",
        "rs:50",
        "--epochs",
        "3",
        "--steps",
        "40",
        "--seeds",
        "0",
        "--out",
        s(&p("loop")),
    ]);
    let rows = mbrl::mbrl_loop::read_epoch_rows(&p("loop/epochs.parquet")).unwrap();
    let mr: Vec<f64> = rows.iter().map(|r| r.mean_reward).collect();
    assert_eq!(
        mr,
        [
            0.02312040758135105,
            0.026643880344999114,
            0.010498981344413332
        ]
    );
    assert_eq!(
        weights(&p("loop/seed_0/models/epoch_003.json")),
        "cbb88b693b7d344245c4f0b4149d42d95da20f6810fde1cc73e46a51e436eb82"
    );
    ok(&[
        "eval",
        "--models",
        "arlin,darmdn:10",
        "--train",
        s(&linear),
        "--out",
        s(&p("eval")),
        "--folds",
        "2",
        "--set",
        "epochs=3",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--starts",
        "5",
        "--futures",
        "5",
    ]);
    let summary: serde_json::Value = serde_json::from_str(&common::python(
        "check_metrics.py",
        &[s(&p("eval/metrics.parquet"))],
    ))
    .unwrap();
    // Means over the two folds of the recorded per-fold values (valid split, all dimensions).
    for (cell, folds) in [
        ("arlin/r2", [0.7052010121072185, 0.6667361241868739]),
        ("arlin/lr", [2.7296162603468375, 2.597975225465088]),
        ("darmdn:10/r2", [0.820007849384824, 0.8324275009006727]),
        ("darmdn:10/lr", [6.1433225068343225, 6.3418808777018185]),
        ("darmdn:10/r2_L", [-0.3168620269069594, -0.7183478026262495]),
    ] {
        let mean = summary["cells"][cell]["mean"].as_f64().unwrap();
        let expected = (folds[0] + folds[1]) / 2.0;
        assert!(
            (mean - expected).abs() <= 1e-15 * expected.abs(),
            "{cell}: {mean} vs {expected}"
        );
    }
}
