//! Sweeps run by the local backend: the same numbers as the loop runs they stand for,
//! resumable task by task, and bad sweep files refused before anything is written.

use crate::common;

use std::path::{Path, PathBuf};

use common::{fails_with, ok, python, s, tmp};

const SWEEP: &str = r#"
systems = ["acrobot", "acrobot_sincos"]
models = ["darmdn:10", "darnn_det"]
planners = ["rs:20"]
seeds = [3, 4]
epochs = 4
steps = 30
fit_attempts = 1
keep_unhealthy = true
[set."darmdn:10"]
epochs = 2
width = 20
[set.darnn_det]
epochs = 2
[paper.acrobot."darmdn:10"]
rmar = 0.5
rmar_ci = 0.01
mrcp = 1234
source = "a made-up test value"
"#;

fn write_sweep(dir: &Path, text: &str) -> String {
    let path = dir.join("tiny.toml");
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

fn rewards(out: &Path) -> serde_json::Value {
    serde_json::from_str(&python("check_sweep.py", &[s(out)])).unwrap()
}

#[test]
fn a_local_sweep_gives_the_loop_runs_numbers_and_resumes_task_by_task() {
    let dir = tmp();
    let file = write_sweep(dir.path(), SWEEP);
    let out = dir.path().join("sweep");
    let o = s(&out);
    // A dry run writes nothing and knows no cost yet.
    let plan = ok(&["sweep", &file, "--out", o, "--dry-run"]);
    assert!(plan.contains("8 tasks"), "{plan}");
    assert!(
        plan.contains("no measured epoch of this cell yet"),
        "{plan}"
    );
    assert!(!out.exists());
    // A sweep not started yet has a table that says so.
    let dry = dir.path().join("unstarted");
    std::fs::create_dir_all(&dry).unwrap();
    std::fs::copy(&file, dry.join("sweep.toml")).unwrap();
    let none = ok(&["report", "sweep", s(&dry)]);
    assert!(
        none.contains("No cell of this sweep has a complete epoch yet"),
        "{none}"
    );
    assert!(
        none.contains("Not started: acrobot__darmdn-10__rs-20"),
        "{none}"
    );
    let said = ok(&["sweep", &file, "--out", o, "--jobs", "2"]);
    assert!(
        said.contains("8 tasks completed, 0 already done, 0 failed"),
        "{said}"
    );
    let swept = rewards(&out);
    // Each cell equals the `mbrl loop` run it stands for, epoch for epoch.
    for (system, model, set) in [
        ("acrobot", "darmdn:10", vec!["epochs=2", "width=20"]),
        ("acrobot_sincos", "darnn_det", vec!["epochs=2"]),
    ] {
        let direct = dir.path().join(format!("direct_{system}_{model}"));
        let mut args = vec![
            "loop",
            "--system",
            system,
            "--model",
            model,
            "--planner",
            "rs:20",
            "--epochs",
            "4",
            "--steps",
            "30",
            "--seeds",
            "3,4",
            "--out",
            s(&direct),
        ];
        // The sweep file's short fits, kept as they are (`common::SHORT_FIT`).
        args.extend(common::SHORT_FIT);
        for o in &set {
            args.extend(["--set", o]);
        }
        ok(&args);
        let cell = format!("{system}__{}__rs-20", model.replace(':', "-"));
        let expected = rewards_of_run(&direct);
        assert_eq!(swept[&cell], expected, "{cell}");
        assert_eq!(swept[&cell]["3"].as_array().unwrap().len(), 4);
    }
    let status = ok(&["sweep", "status", o]);
    assert_eq!(status.matches("| 4 of 4 | done |").count(), 8, "{status}");
    // Running it again does nothing; a dry run now estimates from the measured epochs.
    let again = ok(&["sweep", &file, "--out", o]);
    assert!(
        again.contains("0 tasks completed, 8 already done"),
        "{again}"
    );
    let plan = ok(&["sweep", &file, "--out", o, "--dry-run"]);
    assert!(plan.contains("| 4 of 4 | 0 | done |"), "{plan}");
    // A task that lost its last epochs (a killed or cancelled run) is found and completed
    // with nothing lost or duplicated.
    let cell = out.join("acrobot__darnn_det__rs-20");
    let seed = cell.join("seed_4");
    let trace =
        mbrl::trace::read_trace(&seed.join("trace.mcap"), mbrl::trace::ReadMode::Strict).unwrap();
    let mut cut = trace.clone();
    cut.episodes.truncate(2);
    mbrl::trace::write_trace(&cut, &seed.join("trace")).unwrap();
    let rows = mbrl::mbrl_loop::read_epoch_rows(&seed.join("epochs.parquet")).unwrap();
    mbrl::mbrl_loop::write_epoch_rows(&rows[..2], &seed.join("epochs.parquet")).unwrap();
    let status = ok(&["sweep", "status", o]);
    assert!(
        status.contains("| acrobot__darnn_det__rs-20 | 4 | 2 of 4 | stopped |"),
        "{status}"
    );
    let plan = ok(&["sweep", &file, "--out", o, "--dry-run"]);
    assert!(
        plan.contains("this task's 2 measured epochs (CPU time)"),
        "{plan}"
    );
    let again = ok(&["sweep", &file, "--out", o]);
    assert!(
        again.contains("1 tasks completed, 7 already done"),
        "{again}"
    );
    assert_eq!(rewards(&out), swept);
    // Table 3 of the sweep: every cell, its seeds and epochs, from the folders alone.
    let table = ok(&["report", "sweep", o]);
    for cell in [
        "| acrobot | darmdn:10 | rs:20 | 2 | 4 |",
        "| acrobot_sincos | darnn_det | rs:20 | 2 | 4 |",
    ] {
        assert!(table.contains(cell), "{cell}\n{table}");
    }
    assert!(out.join("table3.md").exists());
    // The sweep file's published values sit beside the cell they name, and only that one.
    let beside = table
        .split("## Beside the published values")
        .nth(1)
        .expect("a table beside the published values");
    let row = beside
        .lines()
        .find(|l| l.starts_with("| acrobot | darmdn:10 | 2 | 4 |"))
        .unwrap_or_else(|| panic!("{table}"));
    assert!(row.contains("| 500 ± 10 |"), "{row}");
    assert!(row.contains("| 1234 | a made-up test value |"), "{row}");
    assert!(!beside.contains("darnn_det"), "{beside}");
    let curves: serde_json::Value = serde_json::from_str(&python(
        "check_sweep.py",
        &["--curves", s(&out.join("table3.curves.parquet"))],
    ))
    .unwrap();
    assert_eq!(curves.as_object().unwrap().len(), 4, "{curves}");
    assert_eq!(
        curves["acrobot/darmdn:10/rs:20"],
        serde_json::json!([1, 2, 3, 4])
    );
    // Another sweep file cannot take over the folder.
    let other = write_sweep(dir.path(), &SWEEP.replace("epochs = 4", "epochs = 5"));
    fails_with(&["sweep", &other, "--out", o], "holds another sweep");
}

/// {seed: [mean_reward per epoch]} of a plain loop run, read by the same Python client.
fn rewards_of_run(run: &Path) -> serde_json::Value {
    let out = python("check_sweep.py", &["--run", s(run)]);
    serde_json::from_str(&out).unwrap()
}

#[test]
fn a_bad_sweep_file_is_refused_before_anything_is_written() {
    let dir = tmp();
    let out = dir.path().join("never");
    for (from, to, why) in [
        (
            "\"darnn_det\"]",
            "\"darnn_det\", \"warp:3\"]",
            "unknown model 'warp:3'",
        ),
        ("seeds = [3, 4]", "seeds = []", "'seeds' is empty"),
        (
            "planners = [\"rs:20\"]",
            "planners = [\"true-rs:20\"]",
            "plans with its learned model",
        ),
        (
            "steps = 30",
            "steps = 30\nwarm_start = 5",
            "--warm-start needs a model trained by gradient steps",
        ),
    ] {
        let mut text = SWEEP.replace(from, to);
        if why.contains("warm-start") {
            text = text
                .replace("\"darnn_det\"]", "\"arlin\"]")
                .replace("[set.darnn_det]\nepochs = 2\n", "");
        }
        let file = write_sweep(dir.path(), &text);
        let e = fails_with(&["sweep", &file, "--out", s(&out)], why);
        assert!(e.contains("tiny.toml"), "{e}");
        assert!(!out.exists(), "{to}: wrote {}", out.display());
    }
    fails_with(
        &["sweep", "status", s(&dir.path().join("nothing"))],
        "not a sweep folder",
    );
}

/// Whether the test cluster of `make slurm-up` is reachable. When it is not, the Slurm tests
/// say so on stderr, loudly, and do nothing: `make test` starts the cluster first, so this
/// happens only where it cannot (not root, no package).
fn slurm_ready(test: &str) -> bool {
    let up = std::env::var_os("SLURM_CONF").is_some()
        && std::process::Command::new("sinfo")
            .args(["-h", "-o", "%T"])
            .output()
            .is_ok_and(|o| {
                let states = String::from_utf8_lossy(&o.stdout);
                o.status.success()
                    && ["idle", "mixed", "allocated"]
                        .iter()
                        .any(|s| states.contains(s))
            });
    if !up {
        eprintln!(
            "\n!!!!!!!! {test}: NOT RUN — no Slurm cluster (SLURM_CONF unset or sinfo failed). \
             `make test` starts one with scripts/slurm-cluster.sh up (as root). !!!!!!!!\n"
        );
    }
    up
}

fn submissions(out: &Path) -> Vec<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(out.join("slurm/submissions.json")).unwrap())
        .unwrap()
}

/// The last lines of every log the sweep's tasks wrote (Slurm's `%A_%a.out`, the local
/// pool's `seed_S.log`), for a failure message: what a task said when it failed.
fn task_logs(out: &Path) -> String {
    let mut logs: Vec<PathBuf> = vec![];
    let mut folders = vec![out.to_path_buf()];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                folders.push(path);
            } else if path.extension().is_some_and(|e| e == "out" || e == "log") {
                logs.push(path);
            }
        }
    }
    logs.sort();
    logs.iter()
        .map(|p| {
            let text = std::fs::read_to_string(p).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            let tail = lines[lines.len().saturating_sub(15)..].join("\n");
            format!("--- {}:\n{tail}", p.display())
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Polls `sweep status` until `done` holds for its text (or fails after `limit_s`).
fn wait_status(out: &Path, limit_s: u64, done: impl Fn(&str) -> bool) -> String {
    let started = std::time::Instant::now();
    loop {
        let status = ok(&["sweep", "status", s(out)]);
        if done(&status) {
            eprintln!("[{:.1} s] {status}", started.elapsed().as_secs_f64());
            return status;
        }
        assert!(
            started.elapsed().as_secs() < limit_s,
            "gave up waiting after {limit_s} s:\n{status}\n{}",
            task_logs(out)
        );
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
}

fn scontrol(args: &[&str]) -> String {
    let o = std::process::Command::new("scontrol")
        .args(args)
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn a_slurm_array_gives_the_local_numbers_and_survives_cancel_and_requeue() {
    if !slurm_ready("a_slurm_array_gives_the_local_numbers_and_survives_cancel_and_requeue") {
        return;
    }
    let dir = tmp();
    // One system: four tasks, long enough (30 epochs, 20 training epochs each) to be stopped
    // half-way; one array task at a time, so that each can be caught running.
    let text = SWEEP
        .replace(
            "systems = [\"acrobot\", \"acrobot_sincos\"]",
            "systems = [\"acrobot\"]",
        )
        .replace("epochs = 4", "epochs = 30")
        .replace("epochs = 2", "epochs = 20");
    let file = write_sweep(dir.path(), &text);
    let local = dir.path().join("local");
    ok(&["sweep", &file, "--out", s(&local), "--jobs", "2"]);
    let out = dir.path().join("slurm");
    let o = s(&out);
    let said = ok(&[
        "sweep",
        &file,
        "--out",
        o,
        "--backend",
        "slurm",
        "--mem",
        "400M",
        "--requeue",
        "--max-parallel",
        "1",
    ]);
    assert!(said.contains("submitted 4 tasks as job array"), "{said}");
    let script = std::fs::read_to_string(out.join("slurm/sweep.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --mem=400M") && script.contains("#SBATCH --requeue"));
    let job = submissions(&out)[0]["job_id"].as_str().unwrap().to_string();
    // Task 0 gets Slurm's warning signal half-way (the signal a time limit sends), task 1 is
    // cancelled half-way.
    let running_with_epochs = |task: usize, status: &str| {
        status.lines().any(|l| {
            l.starts_with(&format!("| {task} |"))
                && l.contains("running (pid")
                && l.split('|')
                    .nth(4)
                    .and_then(|e| e.trim().split(' ').next()?.parse::<usize>().ok())
                    .is_some_and(|e| e >= 2)
        })
    };
    wait_status(&out, 300, |st| running_with_epochs(0, st));
    // Not waited for: once the step has gone and the task requeues itself, scancel keeps
    // retrying ("Job can not be altered now") for a while. The signal was delivered, which
    // the task's log shows below.
    let mut warn = std::process::Command::new("scancel")
        .args(["--signal=TERM", &format!("{job}_0")])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Once task 0 has stopped, the warning is delivered: end scancel's retries, or a late
    // retry signals the task again when it restarts (seen under load: the restarted task
    // failed half-way).
    wait_status(&out, 300, |st| {
        st.lines()
            .any(|l| l.starts_with("| 0 |") && l.contains("| stopped |"))
    });
    let _ = warn.kill();
    let _ = warn.wait();
    wait_status(&out, 300, |st| running_with_epochs(1, st));
    assert!(std::process::Command::new("scancel")
        .arg(format!("{job}_1"))
        .status()
        .unwrap()
        .success());
    let status = wait_status(&out, 300, |st| {
        st.lines()
            .any(|l| l.starts_with("| 1 |") && l.contains("| CANCELLED |"))
    });
    assert!(status.contains("| stopped |"), "{status}");
    // The warned task was requeued by its script; while it waits out Slurm's requeue delay
    // (BeginTime, ~2 minutes), ask Slurm to start it now.
    let start_now = |st: &str| {
        if st
            .lines()
            .any(|l| l.starts_with("| 0 |") && l.contains("PENDING"))
        {
            scontrol(&["update", &format!("JobId={job}_0"), "StartTime=now"]);
        }
    };
    // Everything but the cancelled task finishes; resubmit takes exactly that one.
    let status = wait_status(&out, 600, |st| {
        start_now(st);
        st.matches("| done |").count() == 3 && !st.contains("RUNNING") && !st.contains("PENDING")
    });
    assert!(
        status
            .lines()
            .any(|l| l.starts_with("| 1 |") && l.contains("stopped") && l.contains("CANCELLED")),
        "{status}"
    );
    let again = ok(&["sweep", "resubmit", o, "--mem", "400M"]);
    assert!(
        again.contains("resubmitted 1 tasks") && again.contains("[1]"),
        "{again}"
    );
    let status = wait_status(&out, 600, |st| st.matches("| done |").count() == 4);
    assert!(status.contains("| COMPLETED |"), "{status}");
    assert!(ok(&["sweep", "resubmit", o]).contains("nothing to resubmit"));
    // Nothing lost or duplicated: the same epochs as the local backend, bit for bit.
    assert_eq!(rewards(&out), rewards(&local));
    let log = std::fs::read_to_string(out.join(format!("slurm/{job}_0.out"))).unwrap();
    assert!(log.contains("requeueing"), "{log}");
}

/// The shipped Table 3 sweep stays a valid sweep: both systems × 14 models × 3 seeds, with
/// the one published row it quotes.
#[test]
fn the_shipped_table3_sweep_is_valid() {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps/table3.toml");
    let dir = tmp();
    let out = dir.path().join("table3");
    let plan = ok(&["sweep", s(&file), "--out", s(&out), "--dry-run"]);
    assert!(plan.contains("84 tasks"), "{plan}");
    assert!(plan.contains("acrobot_sincos__pets_det__rs-100"), "{plan}");
    assert!(!out.exists());
    let sweep = mbrl::sweep::Sweep::read(&file, u64::MAX).unwrap();
    let v = sweep.file.paper_values("acrobot", "darmdn:10").unwrap();
    assert_eq!((v.rmar, v.mrcp), (Some(0.963), Some(1680.0)));
}
