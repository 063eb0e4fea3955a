//! `mbrl bench`: each benchmark prints its figures beside its peer's, measured in one run
//! (`bench train`, `bench plan` against the PyTorch peers in `bench/`, `bench loop`); the
//! tests check what is printed, not how fast it is.

use std::path::Path;

use crate::common::{self, fails_with, ok, s};

/// As the binary does at start-up (the test binary's constructor already did).
fn pin() {
    mbrl::determinism::pin_cpu_kernels();
}

/// The JSON lines a bench command printed.
fn json_lines(out: &str) -> Vec<serde_json::Value> {
    out.trim()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn bench_train_prints_both_sides_as_one_json_line() {
    pin();
    let csv = common::reference_csv("acrobot", "linear");
    let peer_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("bench");
    let python = std::env::var("MBRL_PYTHON").expect("MBRL_PYTHON (run through make test)");
    let started = std::time::Instant::now();
    let out = common::ok(&[
        "bench",
        "train",
        "--epochs",
        "1",
        "--csv",
        csv.to_str().unwrap(),
        "--python",
        &python,
        "--peer-dir",
        peer_dir.to_str().unwrap(),
    ]);
    assert_eq!(out.trim().lines().count(), 1, "{out}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let (mbrl, peer) = (v["mbrl_s"].as_f64().unwrap(), v["peer_s"].as_f64().unwrap());
    // Timed from outside: the process ran the autograd, libtorch-only and fused epochs and
    // the peer's epoch one after another, so their reported times fit inside its wall-clock time.
    let wall = started.elapsed().as_secs_f64();
    let autograd = v["mbrl_autograd_s"].as_f64().unwrap();
    let libtorch_only = v["mbrl_libtorch_only_s"].as_f64().unwrap();
    assert!(mbrl > 0.0 && peer > 0.0 && autograd > 0.0 && libtorch_only > 0.0);
    assert!(
        mbrl + autograd + libtorch_only + peer < wall,
        "{mbrl} + {autograd} + {libtorch_only} + {peer} ≥ {wall} s"
    );
    assert_eq!(v["device"], "cpu");
    assert!(v["mbrl_best_val_loss"].as_f64().unwrap().is_finite());
}

#[test]
fn bench_loop_prints_one_line_per_size() {
    pin();
    let out = common::ok(&[
        "bench", "loop", "--sizes", "100,300", "--steps", "20", "--set", "epochs=2",
    ]);
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 2, "{out}");
    for (v, n) in lines.iter().zip([100, 300]) {
        assert_eq!(v["transitions"], n);
        assert_eq!(v["train_epochs_run"], 2);
        assert_eq!(v["planner"], "rs:100");
        let (train, plan, epoch) = (
            v["train_s"].as_f64().unwrap(),
            v["plan_s"].as_f64().unwrap(),
            v["epoch_s"].as_f64().unwrap(),
        );
        assert!(train > 0.0 && plan > 0.0 && (epoch - train - plan).abs() < 1e-9);
        assert!(v["mean_reward"].as_f64().unwrap().is_finite());
        assert_eq!(v["workers"], 1);
    }
    // Two workers: the same fit and the same planned episode, to the bit.
    let two = json_lines(&common::ok(&[
        "--workers",
        "2",
        "bench",
        "loop",
        "--sizes",
        "100,300",
        "--steps",
        "20",
        "--set",
        "epochs=2",
    ]));
    for (one, two) in lines.iter().zip(&two) {
        assert_eq!(two["workers"], 2);
        for key in ["best_val_loss", "mean_reward", "train_epochs_run"] {
            assert_eq!(one[key], two[key], "{key}");
        }
    }
    common::fails_with(&["bench", "loop", "--sizes", "0"], "at least 1");
}

#[test]
fn bench_loop_prints_the_warm_start_beside_the_from_scratch_fit() {
    pin();
    let out = common::ok(&[
        "bench",
        "loop",
        "--sizes",
        "100",
        "--steps",
        "20",
        "--set",
        "epochs=3",
        "--warm-start",
        "2",
    ]);
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 2, "{out}");
    assert_eq!(lines[0]["protocol"], "from_scratch");
    assert_eq!(lines[0]["train_epochs_run"], 3);
    assert_eq!(lines[1]["protocol"], "warm_start");
    assert_eq!(lines[1]["train_epochs_run"], 2);
    assert_eq!(lines[1]["transitions"], 100);
    common::fails_with(
        &[
            "bench",
            "loop",
            "--sizes",
            "20",
            "--steps",
            "20",
            "--warm-start",
            "2",
        ],
        "every size above --steps",
    );
}

#[test]
fn bench_plan_times_icem_and_mppi_beside_their_pytorch_peers() {
    let csv = common::reference_csv("acrobot", "linear");
    let peer_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench");
    let python = std::env::var("MBRL_PYTHON").expect("MBRL_PYTHON (run through make test)");
    for (planner, what) in [
        ("icem:100", "icem_planning_step_darmdn10"),
        ("mppi:100", "mppi_planning_step_darmdn10"),
    ] {
        let started = std::time::Instant::now();
        let out = ok(&[
            "bench",
            "plan",
            "--planner",
            planner,
            "--repeats",
            "2",
            "--csv",
            s(&csv),
            "--python",
            &python,
            "--peer-dir",
            s(&peer_dir),
        ]);
        let wall = started.elapsed().as_secs_f64();
        assert_eq!(out.trim().lines().count(), 1, "{out}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(v["planner"], planner);
        // The peer ran the same planner, not its random shooting.
        assert_eq!(v["peer_what"], what);
        let (mbrl, peer) = (v["mbrl_s"].as_f64().unwrap(), v["peer_s"].as_f64().unwrap());
        assert!(
            mbrl > 0.0 && peer > 0.0 && 2.0 * (mbrl + peer) < wall,
            "{v} in {wall} s"
        );
        for side in ["mbrl_action", "peer_action"] {
            assert!(v[side].as_u64().unwrap() < 3, "{v}");
        }
    }
    fails_with(
        &["bench", "plan", "--planner", "cem:100", "--csv", s(&csv)],
        "the PyTorch peer implements",
    );
}

/// The offline A/B on a real (tiny) loop run: the run's own model replans the loop's
/// episodes to the recorded reward, bit for bit (also through the warm start's chain, on a
/// warm-started run), the summary's cells are what polars and the closed-form t quantile
/// give from the episode table, a second call continues instead of refitting, and a
/// changed candidate is refused.
#[test]
fn bench_loop_ab_replays_the_loop_and_pairs_the_candidates() {
    pin();
    let dir = common::tmp();
    let (run, warm_run) = (dir.path().join("run"), dir.path().join("warm"));
    let loop_args = |out: &Path| -> Vec<String> {
        [
            "loop",
            "--system",
            "acrobot",
            "--model",
            "darmdn:2",
            "--set",
            "epochs=3",
            "--planner",
            "rs:10",
            "--epochs",
            "4",
            "--steps",
            "25",
            "--seeds",
            "0..1",
        ]
        .iter()
        .map(|a| a.to_string())
        .chain(common::SHORT_FIT.iter().map(|a| a.to_string()))
        .chain(["--out".to_string(), s(out).to_string()])
        .collect()
    };
    let args = loop_args(&run);
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let mut warm_args = loop_args(&warm_run);
    warm_args.extend(["--warm-start", "2", "--warm-start-from", "3"].map(String::from));
    ok(&warm_args.iter().map(String::as_str).collect::<Vec<_>>());

    let ab = dir.path().join("ab");
    let ab_args = |run: &Path, out: &Path, third: &str| -> Vec<String> {
        [
            "bench",
            "loop-ab",
            s(run),
            "--epochs",
            "2,4",
            "--episodes",
            "3",
            "--fits",
            "2",
            "--candidate",
            "run=darmdn:2 epochs=3",
            "--candidate",
            "wide=darmdn:2 epochs=3 width=20",
            "--candidate",
            third,
            "--out",
            s(out),
        ]
        .iter()
        .map(|a| a.to_string())
        .collect()
    };
    let warm = "warm=darmdn:2 epochs=3 warm_start=2 warm_start_from=3";
    let first = ab_args(&run, &ab, warm);
    let out = ok(&first.iter().map(String::as_str).collect::<Vec<_>>());
    let fits: Vec<serde_json::Value> = out
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(fits.len(), 12, "{out}");
    let recorded = mbrl::mbrl_loop::read_epoch_rows(&run.join("seed_0/epochs.parquet")).unwrap();
    for f in &fits {
        let epoch = f["epoch"].as_u64().unwrap() as usize;
        // Fit 0 (the loop's fit seed) replans the loop's episode; the others do not.
        let want = (f["fit"] == 0).then_some(recorded[epoch - 1].mean_reward);
        assert_eq!(f["recorded_reward"].as_f64(), want, "{f}");
        assert_eq!(f["episodes"], 3);
        if f["candidate"] == "run" && f["fit"] == 0 {
            // The run's own model, fitted again from the run's data: the loop's episode again.
            assert_eq!(f["loop_episode_reward"], f["recorded_reward"], "{f}");
        }
    }
    // The summary's cells, against polars and the closed-form t quantile (CIs over the two
    // fits: 1 degree of freedom).
    let summary = std::fs::read_to_string(ab.join("summary.md")).unwrap();
    let cells: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&common::python(
        "loop_ab_cells.py",
        &[s(&ab.join("episodes.parquet")), "run"],
    ))
    .unwrap();
    assert_eq!(cells.len(), 6);
    for (key, cell) in &cells {
        let (candidate, epoch) = key.split_once('|').unwrap();
        let row = summary
            .lines()
            .find(|l| {
                l.starts_with(&format!("| {epoch} | ")) && l.contains(&format!("| {candidate} |"))
            })
            .unwrap_or_else(|| panic!("no row {key} in\n{summary}"));
        assert!(
            row.contains(cell["mean"].as_str().unwrap()),
            "{key}: {row} vs {cell}"
        );
        if let Some(p) = cell.get("paired") {
            assert!(row.contains(p.as_str().unwrap()), "{key}: {row} vs {cell}");
        }
    }
    // Continued, not refitted: no fit line, the same summary.
    let again = ok(&first.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!again.lines().any(|l| l.starts_with('{')), "{again}");
    assert_eq!(
        std::fs::read_to_string(ab.join("summary.md")).unwrap(),
        summary
    );
    let changed = ab_args(
        &run,
        &ab,
        "warm=darmdn:2 epochs=3 warm_start=3 warm_start_from=3",
    );
    fails_with(
        &changed.iter().map(String::as_str).collect::<Vec<_>>(),
        "candidate 'warm' was measured as",
    );
    // On a warm-started run the warm candidate's chain is the run's own: its episodes again.
    let warm_ab = dir.path().join("warm_ab");
    let out = ok(&ab_args(&warm_run, &warm_ab, warm)
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    let warm_fits: Vec<serde_json::Value> = out
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .filter(|f: &serde_json::Value| f["candidate"] == "warm")
        .collect();
    assert_eq!(warm_fits.len(), 4);
    for f in warm_fits.iter().filter(|f| f["fit"] == 0) {
        assert_eq!(f["loop_episode_reward"], f["recorded_reward"], "{f}");
    }
    fails_with(
        &["bench", "loop-ab", s(&run), "--epochs", "9"],
        "epoch 9 is not a trained epoch",
    );
    fails_with(
        &[
            "bench",
            "loop-ab",
            s(&run),
            "--candidate",
            "x=darmdn:2 bogus=1",
        ],
        "no key 'bogus'",
    );
}
