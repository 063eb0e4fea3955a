//! Outputs under faults: SIGINT/SIGTERM stops, a full disk, and SIGKILL at seeded random
//! points of every writing command. Outputs are checked with the file formats' own crates
//! (mcap, parquet, serde_json, tch's safetensors reader), not with mbrl's readers alone.

use crate::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use common::{files, ok, s, sha, tmp};
use rand::{Rng, SeedableRng};

fn is_lock(rel: &Path) -> bool {
    let name = rel.file_name().unwrap().to_string_lossy();
    name.starts_with('.') && name.ends_with(".lock")
}

fn is_partial(rel: &Path) -> bool {
    rel.to_string_lossy().ends_with(".partial")
}

/// A finished file, checked by its format's own reader.
fn assert_valid(path: &Path) {
    let name = path.to_string_lossy().into_owned();
    let bytes = std::fs::read(path).unwrap();
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "mcap" => {
            for m in mcap::MessageStream::new(&bytes).unwrap_or_else(|e| panic!("{name}: {e}")) {
                m.unwrap_or_else(|e| panic!("{name}: {e}"));
            }
            assert!(
                mcap::Summary::read(&bytes).unwrap().is_some(),
                "{name}: no summary"
            );
        }
        "parquet" => {
            let file = std::fs::File::open(path).unwrap();
            let reader =
                parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
                    .unwrap_or_else(|e| panic!("{name}: {e}"))
                    .build()
                    .unwrap();
            for batch in reader {
                batch.unwrap_or_else(|e| panic!("{name}: {e}"));
            }
        }
        "json" => {
            serde_json::from_slice::<serde_json::Value>(&bytes)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        "safetensors" => {
            tch::Tensor::read_safetensors(path).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        "csv" | "md" => {
            let text = String::from_utf8(bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(text.ends_with('\n'), "{name}: cut short");
        }
        "svg" => {
            let text = String::from_utf8(bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(text.trim_end().ends_with("</svg>"), "{name}: cut short");
        }
        "rrd" => {
            common::rerun_cli(&["rrd", "verify", &name]);
        }
        other => panic!("{name}: unexpected output kind .{other}"),
    }
}

/// Seconds from spawn to exit of a command that does nothing but start.
fn startup_seconds() -> f64 {
    let started = Instant::now();
    ok(&["systems"]);
    started.elapsed().as_secs_f64()
}

fn spawn(dir: &Path, args: &[String]) -> Child {
    common::mbrl()
        .current_dir(dir)
        .env("SOURCE_DATE_EPOCH", "1")
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

fn run_in(dir: &Path, args: &[String]) -> f64 {
    let started = Instant::now();
    let out = common::mbrl()
        .current_dir(dir)
        .env("SOURCE_DATE_EPOCH", "1")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "mbrl {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    started.elapsed().as_secs_f64()
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|a| a.to_string()).collect()
}

/// One writing command of the fault-injection suite.
struct Case {
    name: &'static str,
    /// The command, run in the case's folder.
    args: Vec<String>,
    /// How a run after a kill continues (the loop resumes; others run again).
    again: Vec<String>,
    /// Outputs whose bytes the same seed must reproduce exactly.
    deterministic: &'static [&'static str],
    /// A folder the command fills from scratch: removed when a run completes, so that the
    /// next kills hit a run under way again.
    restart: Option<&'static str>,
}

/// Copies the shared inputs into a fresh folder for one case.
fn case_folder(inputs: &Path) -> tempfile::TempDir {
    let dir = tmp();
    for (rel, path) in files(inputs) {
        let to = dir.path().join(&rel);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(path, to).unwrap();
    }
    dir
}

struct Tally {
    kills: usize,
    finished_before_kill: usize,
    files_checked: usize,
}

fn check_leftovers(
    dir: &Path,
    inputs: &Path,
    allowed_outputs: &BTreeMap<PathBuf, String>,
    after_final: bool,
) {
    for (rel, path) in files(dir) {
        if allowed_outputs.contains_key(&rel) || is_lock(&rel) || inputs.join(&rel).exists() {
            continue;
        }
        assert!(is_partial(&rel), "{}: unexpected file", rel.display());
        if after_final {
            // The next writer removes a killed writer's temporary files, except a trace
            // MCAP that still holds complete episodes to recover.
            let trace = mbrl::trace::read_trace(&path, mbrl::trace::ReadMode::Recover)
                .unwrap_or_else(|e| panic!("{}: left behind and unreadable: {e:#}", rel.display()));
            assert!(
                !trace.episodes.is_empty(),
                "{}: left behind with nothing to recover",
                rel.display()
            );
        }
    }
}

/// Runs `case` once to completion (the reference), then `points` times killed with SIGKILL
/// at seeded random moments. After every kill, each output that existed before the killed
/// run is still there, complete and valid (byte-identical where the seed fixes the bytes),
/// and nothing else is left but locks and temporary files. A last run must succeed,
/// reproduce the deterministic outputs and leave no temporary file without episodes.
fn inject(case: &Case, inputs: &Path, points: usize, seed: u64, startup: f64) -> Tally {
    let dir = case_folder(inputs);
    let reference_dir = case_folder(inputs);
    let full = run_in(reference_dir.path(), &case.args);
    let reference: BTreeMap<PathBuf, String> = files(reference_dir.path())
        .into_iter()
        .filter(|(rel, _)| !is_lock(rel) && !inputs.join(rel).exists())
        .map(|(rel, path)| (rel, sha(&path)))
        .collect();
    assert!(!reference.is_empty(), "{}: wrote nothing", case.name);
    let deterministic = |rel: &Path| {
        case.deterministic
            .iter()
            .any(|d| rel.to_string_lossy().ends_with(d))
    };
    run_in(dir.path(), &case.args);
    let again = if case.again.is_empty() {
        &case.args
    } else {
        &case.again
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut tally = Tally {
        kills: 0,
        finished_before_kill: 0,
        files_checked: 0,
    };
    let mut seen: BTreeMap<PathBuf, String> = BTreeMap::new();
    let mut args = again.clone();
    for _ in 0..points {
        let before: Vec<PathBuf> = reference
            .keys()
            .filter(|rel| dir.path().join(rel).exists())
            .cloned()
            .collect();
        let delay = rng.random_range(startup.min(full * 0.5)..full * 1.1);
        let mut child = spawn(dir.path(), &args);
        std::thread::sleep(Duration::from_secs_f64(delay));
        let finished = child.try_wait().unwrap();
        if finished.is_none() {
            child.kill().unwrap();
            tally.kills += 1;
        } else {
            tally.finished_before_kill += 1;
        }
        let status = child.wait().unwrap();
        if finished.is_some() {
            assert!(
                status.success(),
                "{}: a run that was not killed failed",
                case.name
            );
        }
        for rel in &before {
            assert!(
                dir.path().join(rel).exists(),
                "{}: {} disappeared",
                case.name,
                rel.display()
            );
        }
        for (rel, want) in &reference {
            let path = dir.path().join(rel);
            if !path.exists() {
                continue;
            }
            let hash = sha(&path);
            // A growing output (the loop's trace) matches the reference only once complete.
            if deterministic(rel) && (case.restart.is_none() || finished.is_some()) {
                assert_eq!(&hash, want, "{}: {} changed", case.name, rel.display());
            }
            if seen.get(rel) != Some(&hash) {
                assert_valid(&path);
                tally.files_checked += 1;
                seen.insert(rel.clone(), hash);
            }
        }
        check_leftovers(dir.path(), inputs, &reference, false);
        args = again.clone();
        if let (Some(folder), Some(_)) = (case.restart, finished) {
            std::fs::remove_dir_all(dir.path().join(folder)).unwrap();
            seen.retain(|rel, _| !rel.starts_with(folder));
            args = case.args.clone();
        }
    }
    // The run after the kills completes and reproduces the reference.
    run_in(dir.path(), &args);
    for (rel, want) in &reference {
        let path = dir.path().join(rel);
        assert!(
            path.exists(),
            "{}: {} missing after the last run",
            case.name,
            rel.display()
        );
        if deterministic(rel) {
            assert_eq!(
                &sha(&path),
                want,
                "{}: {} differs",
                case.name,
                rel.display()
            );
        }
        assert_valid(&path);
    }
    check_leftovers(dir.path(), inputs, &reference, true);
    tally
}

#[test]
fn sigkill_at_random_points_of_every_writing_command_loses_nothing() {
    let points = common::env_count("MBRL_FAULT_POINTS", 15);
    let inputs = tmp();
    let i = inputs.path();
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        "6",
        "--steps",
        "200",
        "--seed",
        "4",
        "--out",
        s(&i.join("input")),
    ]);
    ok(&[
        "export",
        s(&i.join("input.parquet")),
        "--csv",
        s(&i.join("input.csv")),
    ]);
    ok(&[
        "eval",
        "--train",
        s(&i.join("input.mcap")),
        "--models",
        "arlin",
        "--folds",
        "2",
        "--starts",
        "10",
        "--futures",
        "2",
        "--out",
        s(&i.join("scored")),
    ]);
    ok(&[
        "loop",
        "--system",
        "acrobot",
        "--model",
        "arlin",
        "--planner",
        "rs:10",
        "--epochs",
        "3",
        "--steps",
        "50",
        "--seeds",
        "0",
        "--out",
        s(&i.join("finished_run")),
    ]);
    for f in files(i).keys().filter(|f| is_lock(f)) {
        std::fs::remove_file(i.join(f)).unwrap();
    }
    let cases = [
        Case {
            name: "record",
            args: strings(&[
                "record",
                "--system",
                "acrobot",
                "--episodes",
                "8",
                "--steps",
                "200",
                "--out",
                "rec",
            ]),
            again: vec![],
            deterministic: &["rec.mcap", "rec.parquet"],
            restart: None,
        },
        Case {
            name: "import",
            args: strings(&["import", "input.csv", "--system", "acrobot", "--out", "imp"]),
            again: vec![],
            deterministic: &["imp.mcap", "imp.parquet"],
            restart: None,
        },
        Case {
            name: "export",
            args: strings(&["export", "input.mcap", "--csv", "out.csv"]),
            again: vec![],
            deterministic: &["out.csv"],
            restart: None,
        },
        Case {
            name: "train",
            args: strings(&[
                "train",
                "--trace",
                "input.mcap",
                "--model",
                "darmdn_det:1",
                "--set",
                "epochs=40",
                "--out",
                "model",
            ]),
            again: vec![],
            deterministic: &["model.safetensors"],
            restart: None,
        },
        Case {
            name: "eval",
            args: strings(&[
                "eval",
                "--train",
                "input.mcap",
                "--models",
                "arlin,darmdn_det:1",
                "--set",
                "epochs=20",
                "--folds",
                "2",
                "--starts",
                "20",
                "--futures",
                "5",
                "--out",
                "ev",
            ]),
            again: vec![],
            deterministic: &["futures.mcap"],
            restart: None,
        },
        Case {
            name: "report static",
            args: strings(&["report", "static", "scored", "--out", "scored/t.md"]),
            again: vec![],
            deterministic: &[],
            restart: None,
        },
        Case {
            name: "report loop",
            args: strings(&["report", "loop", "finished_run", "--out", "rep/loop.md"]),
            again: vec![],
            deterministic: &[],
            restart: None,
        },
        Case {
            name: "render",
            args: strings(&["render", "trace", "input.mcap", "--out", "input.rrd"]),
            again: vec![],
            deterministic: &[],
            restart: None,
        },
        Case {
            name: "loop",
            args: strings(&[
                "loop",
                "--system",
                "acrobot",
                "--model",
                "darmdn_det:1",
                "--set",
                "epochs=20",
                "--planner",
                "rs:20",
                "--epochs",
                "4",
                "--steps",
                "100",
                "--seeds",
                "0",
                "--out",
                "runs/l",
            ]),
            again: strings(&["loop", "--resume", "runs/l"]),
            deterministic: &["trace.mcap", "trace.parquet"],
            restart: Some("runs"),
        },
    ];
    let startup = startup_seconds();
    let mut lines = vec![];
    for (k, case) in cases.iter().enumerate() {
        let t = inject(case, i, points, 0xfa17 + k as u64, startup);
        lines.push(format!(
            "{}: {} kills, {} runs finished first, {} file versions checked",
            case.name, t.kills, t.finished_before_kill, t.files_checked
        ));
    }
    // The figures for the closing note (cargo test -- --nocapture).
    println!(
        "fault injection, {points} points per command:\n{}",
        lines.join("\n")
    );
}

/// Unmounts a test's file system when the test ends, however it ends.
struct Mounted(PathBuf);

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// A small tmpfs fills up mid-write: one clear line, a non-zero exit, and the earlier
/// outputs of the same names intact. Mounting needs root (as the CI runs); elsewhere the
/// test says it was skipped.
#[test]
fn a_full_disk_is_a_clear_error_and_earlier_outputs_stay() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: mounting a small tmpfs needs root");
        return;
    }
    let dir = tmp();
    let small = dir.path().join("small");
    std::fs::create_dir(&small).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=400k", "tmpfs", s(&small)])
        .status()
        .unwrap();
    assert!(mounted.success(), "cannot mount a tmpfs as root");
    let _unmount = Mounted(small.clone());
    let out = small.join("t");
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        "2",
        "--steps",
        "100",
        "--out",
        s(&out),
    ]);
    let csv = small.join("t.csv");
    ok(&["export", s(&out.with_extension("mcap")), "--csv", s(&csv)]);
    let kept = |p: &Path| {
        (
            sha(&p.with_extension("mcap")),
            sha(&p.with_extension("parquet")),
        )
    };
    let before = (kept(&out), sha(&csv));
    let line = common::fails_with(
        &[
            "record",
            "--system",
            "acrobot",
            "--episodes",
            "200",
            "--steps",
            "200",
            "--out",
            s(&out),
        ],
        "No space left on device",
    );
    assert!(
        line.contains("t.mcap") && line.contains("--recover"),
        "{line}"
    );
    // The partial recording holds what fitted; removing it frees the disk again.
    for p in files(&small).values().filter(|p| is_partial(p)) {
        assert!(!mbrl::trace::read_trace(p, mbrl::trace::ReadMode::Recover)
            .unwrap()
            .episodes
            .is_empty());
        std::fs::remove_file(p).unwrap();
    }
    // A big CSV of the same name as an earlier one.
    let big = dir.path().join("big");
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        "20",
        "--steps",
        "200",
        "--out",
        s(&big),
    ]);
    common::fails_with(
        &["export", s(&big.with_extension("mcap")), "--csv", s(&csv)],
        "No space left on device",
    );
    assert_eq!(before, (kept(&out), sha(&csv)));
    assert!(
        files(&small).keys().all(|f| !is_partial(f)),
        "{:?}",
        files(&small)
    );
}
