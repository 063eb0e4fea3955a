//! SIGINT and SIGTERM: every long-running command stops at its next safe point, exits with
//! the shell's `128 + signal` and one line, leaves completed outputs as they were and removes
//! its temporary files (a recording keeps its `.partial` MCAP for `--recover`); the loop
//! stops so that `--resume` continues exactly. A closed stdout ends quietly with status 0.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::{ok, s, sha, tmp};
use mbrl::trace::{self, ReadMode};

const SIGINT: i32 = 2;
const SIGTERM: i32 = 15;

fn spawn(args: &[&str]) -> Child {
    common::mbrl()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until `ready` holds, the command still running.
fn wait_until(child: &mut Child, what: &str, ready: impl Fn() -> bool) {
    let started = Instant::now();
    while !ready() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "finished before {what}: make the command longer"
        );
        assert!(started.elapsed().as_secs() < 120, "never reached {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends `signal`, and checks the exit status and the single error line; returns the line.
fn stop(mut child: Child, signal: i32) -> String {
    assert!(child.try_wait().unwrap().is_none(), "already finished");
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as i32, signal);
    }
    let out = child.wait_with_output().unwrap();
    let stderr = common::without_progress(&String::from_utf8_lossy(&out.stderr))
        .trim_end()
        .to_string();
    assert_eq!(out.status.code(), Some(128 + signal), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line:\n{stderr}");
    let name = if signal == SIGINT {
        "SIGINT"
    } else {
        "SIGTERM"
    };
    assert!(
        stderr.contains(&format!("interrupted by {name}")),
        "{stderr}"
    );
    stderr
}

/// Files named `*.partial` anywhere under `dir`.
fn partials(dir: &Path) -> Vec<PathBuf> {
    common::files(dir)
        .into_values()
        .filter(|p| p.to_string_lossy().ends_with(".partial"))
        .collect()
}

fn record(out: &Path, episodes: &str, steps: &str) {
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        episodes,
        "--steps",
        steps,
        "--out",
        s(out),
    ]);
}

#[test]
fn record_stops_between_steps_and_keeps_its_episodes_for_recover() {
    let dir = tmp();
    let out = dir.path().join("rec");
    record(&out, "3", "100");
    let before = (
        sha(&out.with_extension("mcap")),
        sha(&out.with_extension("parquet")),
    );
    let mut child = spawn(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        "100000",
        "--steps",
        "200",
        "--seed",
        "9",
        "--out",
        s(&out),
    ]);
    let partial = dir.path().join(format!("rec.mcap.{}.partial", child.id()));
    wait_until(&mut child, "two episodes", || {
        std::fs::metadata(&partial).is_ok_and(|m| m.len() > 40_000)
    });
    let line = stop(child, SIGINT);
    assert!(
        line.contains("--recover") && line.contains(".partial"),
        "{line}"
    );
    assert_eq!(
        before,
        (
            sha(&out.with_extension("mcap")),
            sha(&out.with_extension("parquet"))
        ),
        "the finished trace of the same name is untouched"
    );
    let kept = trace::read_trace(&partial, ReadMode::Recover).unwrap();
    assert!(!kept.episodes.is_empty());
    assert_eq!(partials(dir.path()), vec![partial]);
}

#[test]
fn train_and_eval_stop_between_epochs_and_keep_the_previous_outputs() {
    let dir = tmp();
    let data = dir.path().join("data");
    record(&data, "4", "100");
    let data = data.with_extension("mcap");
    let model = dir.path().join("model");
    let train = |epochs: &str| {
        vec![
            "train".to_string(),
            "--trace".into(),
            s(&data).into(),
            "--model".into(),
            "darmdn_det:1".into(),
            "--set".into(),
            format!("epochs={epochs}"),
            "--out".into(),
            s(&model).into(),
        ]
    };
    let args = train("5");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let weights = model.with_extension("safetensors");
    let sidecar = model.with_extension("json");
    let before = (sha(&weights), sha(&sidecar));
    let args = train("100000");
    let child = spawn(&args.iter().map(String::as_str).collect::<Vec<_>>());
    // Training has begun once the process has been running past its start-up for a while
    // (`stop` checks that it is still running).
    std::thread::sleep(Duration::from_millis(2500));
    stop(child, SIGTERM);
    assert_eq!(before, (sha(&weights), sha(&sidecar)));
    assert!(
        partials(dir.path()).is_empty(),
        "{:?}",
        partials(dir.path())
    );

    let ev = dir.path().join("ev");
    let eval = |epochs: &str| {
        vec![
            "eval".to_string(),
            "--train".into(),
            s(&data).into(),
            "--models".into(),
            "darmdn_det:1".into(),
            "--set".into(),
            format!("epochs={epochs}"),
            "--folds".into(),
            "2".into(),
            "--starts".into(),
            "5".into(),
            "--futures".into(),
            "2".into(),
            "--out".into(),
            s(&ev).into(),
        ]
    };
    let args = eval("5");
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let outputs = ["metrics.parquet", "calibration.parquet", "futures.mcap"].map(|f| ev.join(f));
    let before: Vec<String> = outputs.iter().map(|p| sha(p)).collect();
    let args = eval("100000");
    let child = spawn(&args.iter().map(String::as_str).collect::<Vec<_>>());
    std::thread::sleep(Duration::from_millis(2500));
    stop(child, SIGINT);
    let after: Vec<String> = outputs.iter().map(|p| sha(p)).collect();
    assert_eq!(before, after);
    assert!(
        partials(dir.path()).is_empty(),
        "{:?}",
        partials(dir.path())
    );
}

#[test]
fn render_stops_between_episodes_and_keeps_the_previous_recording() {
    let dir = tmp();
    let data = dir.path().join("data");
    record(&data, "400", "500");
    let rrd = dir.path().join("data.rrd");
    ok(&[
        "render",
        "trace",
        s(&data.with_extension("mcap")),
        "--episodes",
        "1",
        "--out",
        s(&rrd),
    ]);
    let before = sha(&rrd);
    let mut child = spawn(&[
        "render",
        "trace",
        s(&data.with_extension("mcap")),
        "--out",
        s(&rrd),
    ]);
    let partial = dir.path().join(format!("data.rrd.{}.partial", child.id()));
    wait_until(&mut child, "drawing", || partial.exists());
    stop(child, SIGTERM);
    assert_eq!(before, sha(&rrd));
    assert!(
        partials(dir.path()).is_empty(),
        "{:?}",
        partials(dir.path())
    );
    common::rerun_cli(&["rrd", "verify", s(&rrd)]);
}

fn loop_args<'a>(out: &'a str, seeds: &'a str) -> Vec<&'a str> {
    vec![
        "loop",
        "--system",
        "acrobot",
        "--model",
        "darmdn_det:1",
        "--set",
        "epochs=30",
        "--planner",
        "rs:50",
        "--epochs",
        "6",
        "--steps",
        "100",
        "--seeds",
        seeds,
        "--out",
        out,
    ]
}

/// (epoch, MR, validation loss) per epoch of a seed, read with the parquet crate.
fn epoch_results(seed_dir: &Path) -> Vec<(i64, f64, Option<f64>)> {
    use arrow::array::{Array, Float64Array, Int64Array};
    let file = std::fs::File::open(seed_dir.join("epochs.parquet")).unwrap();
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap()
        .build()
        .unwrap();
    let mut out = vec![];
    for batch in reader {
        let b = batch.unwrap();
        let col = |n: &str| b.column(b.schema().index_of(n).unwrap()).clone();
        let epoch = col("epoch");
        let epoch = epoch.as_any().downcast_ref::<Int64Array>().unwrap();
        let mr = col("mean_reward");
        let mr = mr.as_any().downcast_ref::<Float64Array>().unwrap();
        let val = col("val_loss");
        let val = val.as_any().downcast_ref::<Float64Array>().unwrap();
        for i in 0..b.num_rows() {
            out.push((
                epoch.value(i),
                mr.value(i),
                (!val.is_null(i)).then(|| val.value(i)),
            ));
        }
    }
    out
}

#[test]
fn a_stopped_loop_resumes_exactly_as_an_uninterrupted_one() {
    let dir = tmp();
    let whole = dir.path().join("whole");
    ok(&loop_args(s(&whole), "0"));
    let cut = dir.path().join("cut");
    let mut child = spawn(&loop_args(s(&cut), "0"));
    let seed = cut.join("seed_0");
    wait_until(&mut child, "epoch 2", || {
        mbrl::trace::recorded_hash(&seed.join("trace.parquet")).is_some()
            && seed.join("models/epoch_002.json").exists()
    });
    let line = stop(child, SIGTERM);
    assert!(
        line.contains(&format!("mbrl loop --resume {}", s(&cut))),
        "{line}"
    );
    let kept = trace::read_trace(&seed.join("trace.mcap"), ReadMode::Strict).unwrap();
    assert!(kept.episodes.len() < 6, "stopped too late to test resuming");
    assert!(
        partials(dir.path()).is_empty(),
        "{:?}",
        partials(dir.path())
    );
    ok(&["loop", "--resume", s(&cut)]);
    for f in ["trace.mcap", "trace.parquet"] {
        let episodes = |d: &Path| {
            trace::read_trace(&d.join(f), ReadMode::Strict)
                .unwrap()
                .episodes
        };
        assert_eq!(episodes(&whole.join("seed_0")), episodes(&seed), "{f}");
    }
    assert_eq!(epoch_results(&whole.join("seed_0")), epoch_results(&seed));
}

#[test]
fn a_stopped_loop_of_several_seeds_stops_its_seed_processes() {
    let dir = tmp();
    let run = dir.path().join("run");
    let mut args = loop_args(s(&run), "0,1");
    args.extend(["--jobs", "2"]);
    let mut child = spawn(&args);
    let seeds = [run.join("seed_0"), run.join("seed_1")];
    wait_until(&mut child, "both seeds' first epoch", || {
        seeds.iter().all(|d| d.join("trace.mcap").exists())
    });
    // As a terminal's Ctrl-C: the parent gets SIGINT and forwards SIGTERM to its seeds.
    stop(child, SIGINT);
    for d in &seeds {
        assert_eq!(
            mbrl::output::Lock::holder(&d.join("seed")),
            None,
            "{}: a seed process outlived the run",
            d.display()
        );
    }
    ok(&["loop", "--resume", s(&run)]);
    for d in &seeds {
        assert_eq!(epoch_results(d).len(), 6, "{}", d.display());
    }
}

/// `| head -1` on commands that print: a closed stdout is the reader's choice.
#[test]
fn a_closed_stdout_ends_info_export_and_reports_quietly() {
    let dir = tmp();
    let data = dir.path().join("data");
    record(&data, "3", "200");
    let mcap = data.with_extension("mcap");
    let ev = dir.path().join("ev");
    ok(&[
        "eval",
        "--train",
        s(&mcap),
        "--models",
        "arlin",
        "--folds",
        "3",
        "--starts",
        "5",
        "--futures",
        "2",
        "--out",
        s(&ev),
    ]);
    for args in [
        vec!["systems"],
        vec!["info", s(&mcap)],
        vec!["export", s(&mcap), "--csv", "-"],
        vec!["report", "static", s(&ev), "--out", "-"],
    ] {
        let mut child = common::mbrl()
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{args:?}: {:?} {stderr}", out.status);
        assert!(stderr.is_empty(), "{args:?}: {stderr}");
    }
}

/// A rebuild while a long loop runs replaces its binary on disk: the seeds started later
/// must still be this binary's, not fail to start (or start another program).
#[test]
fn a_loop_whose_binary_is_replaced_mid_run_still_starts_its_later_seeds() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tmp();
    let binary = dir.path().join("mbrl-copy");
    std::fs::copy(env!("CARGO_BIN_EXE_mbrl"), &binary).unwrap();
    let run = dir.path().join("run");
    let mut args = loop_args(s(&run), "0,1,2");
    args.extend(["--jobs", "2"]);
    let child = std::process::Command::new(&binary)
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // As cargo does: the old file removed, a new one at its path (here one that is not mbrl).
    std::fs::remove_file(&binary).unwrap();
    std::fs::write(
        &binary,
        "#!/bin/sh\necho 'not the running mbrl' >&2\nexit 3\n",
    )
    .unwrap();
    std::fs::set_permissions(&binary, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for seed in 0..3 {
        assert_eq!(
            epoch_results(&run.join(format!("seed_{seed}"))).len(),
            6,
            "seed {seed}"
        );
    }
}
