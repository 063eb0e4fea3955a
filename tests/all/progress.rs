//! What a run prints where no terminal is attached (stderr redirected to a file, a CI or
//! Slurm log): one plain line per unit of work with the elapsed time and an estimate of
//! what is left, at most one every `MBRL_PROGRESS_INTERVAL` seconds, the last unit always.

use std::path::Path;

use crate::common::{self, s, tmp, SHORT_FIT};

/// Runs `mbrl args` with stderr redirected (a pipe is no terminal) and the progress interval
/// `interval`; returns stderr's lines that start with `label`.
fn progress_lines(args: &[&str], interval: &str, label: &str) -> Vec<String> {
    let out = common::mbrl()
        .args(args)
        .env("MBRL_PROGRESS_INTERVAL", interval)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{args:?}: {stderr}");
    stderr
        .lines()
        .filter(|l| l.starts_with(label))
        .map(String::from)
        .collect()
}

fn record(dir: &Path) -> String {
    let base = dir.join("random");
    common::ok(&[
        "record",
        "--system",
        "pendulum",
        "--policy",
        "random",
        "--episodes",
        "4",
        "--steps",
        "50",
        "--seed",
        "0",
        "--out",
        s(&base),
    ]);
    s(&base.with_extension("parquet")).to_string()
}

#[test]
fn redirected_runs_print_one_plain_line_per_unit_of_work() {
    let dir = tmp();
    let trace = record(dir.path());
    let model = dir.path().join("m");
    let mut train = vec![
        "train",
        "--model",
        "darmdn:2",
        "--trace",
        &trace,
        "--set",
        "epochs=6",
        "--seed",
        "1",
        "--out",
        s(&model),
    ];
    train.extend(SHORT_FIT);
    // Every epoch, numbered, with its losses, the time so far and, until the last, what is left.
    let lines = progress_lines(&train, "0", "mbrl train darmdn:2: ");
    assert_eq!(lines.len(), 6, "{lines:#?}");
    for (i, line) in lines.iter().enumerate() {
        assert!(
            line.contains(&format!("epochs {}/6 (train ", i + 1)),
            "{line}"
        );
        assert!(
            line.contains(" val ") && line.contains(" elapsed"),
            "{line}"
        );
        assert_eq!(line.contains(" left"), i < 5, "{line}");
    }
    // At the default interval (5 s) a fit shorter than that says nothing: a short command's
    // stderr is as it was.
    assert_eq!(progress_lines(&train, "5", "mbrl "), Vec::<String>::new());

    // The loop: a line per epoch and seed, with the epoch's reward as epochs.parquet has it.
    let run = dir.path().join("run");
    let mut looped = vec![
        "loop",
        "--system",
        "pendulum",
        "--model",
        "darmdn:2",
        "--set",
        "epochs=3",
        "--planner",
        "rs:10",
        "--epochs",
        "3",
        "--steps",
        "20",
        "--seeds",
        "0..2",
        "--out",
        s(&run),
    ];
    looped.extend(SHORT_FIT);
    let lines = progress_lines(&looped, "0", "mbrl loop ");
    assert_eq!(lines.len(), 6, "{lines:#?}");
    for seed in 0..2u64 {
        let rows =
            mbrl::mbrl_loop::read_epoch_rows(&run.join(format!("seed_{seed}/epochs.parquet")))
                .unwrap();
        for r in &rows {
            let want = format!(
                "mbrl loop {} seed {seed}: epochs {}/3 (MR {:.3}), ",
                s(&run),
                r.epoch,
                r.mean_reward
            );
            assert!(
                lines.iter().any(|l| l.starts_with(&want)),
                "{want} not in {lines:#?}"
            );
        }
    }
    // With seeds in parallel, the parent says each seed's end.
    let parallel = dir.path().join("parallel");
    let mut jobs: Vec<&str> = looped.clone();
    let at = jobs.iter().position(|a| *a == s(&run)).unwrap();
    jobs[at] = s(&parallel);
    jobs.extend(["--jobs", "2"]);
    let lines = progress_lines(&jobs, "0", "mbrl loop ");
    assert_eq!(lines.len(), 2, "{lines:#?}");
    assert!(lines[1].contains("seeds done 2/2 (seed "), "{lines:#?}");

    // eval: the folds' fit by epochs, then one line per scored fold.
    let ev = dir.path().join("ev");
    let mut eval = vec![
        "eval",
        "--models",
        "darmdn:2",
        "--train",
        &trace,
        "--folds",
        "2",
        "--set",
        "epochs=3",
        "--starts",
        "5",
        "--futures",
        "2",
        "--out",
        s(&ev),
    ];
    eval.extend(SHORT_FIT);
    let lines = progress_lines(&eval, "0", "mbrl eval darmdn:2");
    let scored: Vec<&String> = lines
        .iter()
        .filter(|l| l.contains("folds scored"))
        .collect();
    assert_eq!(scored.len(), 2, "{lines:#?}");
    assert!(
        scored[1].contains("folds scored 2/2 (fold 1)"),
        "{lines:#?}"
    );
    assert_eq!(
        lines
            .iter()
            .filter(|l| l.contains(": fitting 2 folds: epochs "))
            .count(),
        3
    );
}
