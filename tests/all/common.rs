//! Shared helpers of the integration tests: the binary, the reference data, the Python clients.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn mbrl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mbrl"))
}

/// The flags of a smoke test's deliberately short fit (a few epochs on a few dozen steps),
/// which is not meant to pass the health check (`metrics::health`): checked once and kept,
/// so that its numbers are the first attempt's, as before the check.
pub const SHORT_FIT: [&str; 3] = ["--fit-attempts", "1", "--keep-unhealthy"];

/// Runs `mbrl` with `args`; returns (success, stdout, stderr).
pub fn run(args: &[&str]) -> (bool, String, String) {
    let out = mbrl().args(args).output().expect("spawn mbrl");
    unpack(out)
}

fn unpack(out: Output) -> (bool, String, String) {
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs `mbrl` and asserts success.
pub fn ok(args: &[&str]) -> String {
    let (success, stdout, stderr) = run(args);
    assert!(success, "mbrl {args:?} failed:\n{stdout}\n{stderr}");
    stdout
}

/// A line of a long run's progress on a redirected stderr (`mbrl::progress`): `mbrl …: …,
/// 12s elapsed[, ~1m left]`.
pub fn is_progress_line(line: &str) -> bool {
    line.starts_with("mbrl ") && (line.ends_with(" elapsed") || line.ends_with(" left"))
}

/// `stderr` without the progress lines a run that got far enough printed before it failed
/// or stopped: what is left is its error.
pub fn without_progress(stderr: &str) -> String {
    let kept: Vec<&str> = stderr.lines().filter(|l| !is_progress_line(l)).collect();
    kept.join("\n")
}

/// Runs `mbrl`, asserts a clean failure: non-zero exit, one `error:` line naming `needle`
/// (after any progress lines a run that got far enough printed).
pub fn fails_with(args: &[&str], needle: &str) -> String {
    let (success, stdout, stderr) = run(args);
    assert!(!success, "mbrl {args:?} should fail:\n{stdout}");
    let stderr = without_progress(&stderr);
    let stderr = stderr.trim_end();
    assert!(
        !stderr.contains("panicked") && !stderr.contains("internal error"),
        "panic: {stderr}"
    );
    assert_eq!(
        stderr.lines().count(),
        1,
        "error must be one line:\n{stderr}"
    );
    assert!(
        stderr.contains(needle),
        "error should mention {needle:?}:\n{stderr}"
    );
    stderr.to_string()
}

pub fn reference_data() -> PathBuf {
    let dir = std::env::var_os("MBRL_REFERENCE_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/reference-data"));
    assert!(
        dir.join("acrobot/random/X_train.csv").exists(),
        "reference data not found at {} (set MBRL_REFERENCE_DATA)",
        dir.display()
    );
    dir
}

pub fn reference_csv(system: &str, set: &str) -> PathBuf {
    reference_data().join(system).join(set).join("X_train.csv")
}

/// The project virtualenv's Python (set by the Makefile); the external clients live there.
pub fn python(script: &str, args: &[&str]) -> String {
    let python = std::env::var("MBRL_PYTHON").expect(
        "MBRL_PYTHON is not set: run the tests through `make test`, which sets up the virtualenv",
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(script);
    let out = Command::new(python)
        .arg(&script)
        .args(args)
        .output()
        .expect("spawn python");
    let (success, stdout, stderr) = unpack(out);
    assert!(
        success,
        "{} {args:?} failed:\n{stdout}\n{stderr}",
        script.display()
    );
    stdout
}

pub fn schemas_dir() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("schemas")
        .display()
        .to_string()
}

pub fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Runs the `rerun` CLI of the project virtualenv (next to MBRL_PYTHON); returns stdout+stderr.
pub fn rerun_cli(args: &[&str]) -> String {
    let python = std::env::var("MBRL_PYTHON").expect("MBRL_PYTHON (run through make test)");
    let rerun = Path::new(&python).with_file_name("rerun");
    let out = Command::new(&rerun)
        .args(args)
        .output()
        .expect("spawn rerun");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "rerun {args:?} failed:\n{text}");
    text
}

/// Mean over dimensions of 1 − MSE/variance of the one-step mean prediction.
pub fn one_step_r2(m: &dyn mbrl::model::SystemModel, test: &mbrl::model::Transitions) -> f64 {
    let pred = m.predict_mean(&test.observations, &test.actions).unwrap();
    let d = test.observation_dim;
    (0..d)
        .map(|j| {
            let truth: Vec<f64> = (0..test.len()).map(|i| test.next[i * d + j]).collect();
            let mean = truth.iter().sum::<f64>() / truth.len() as f64;
            let var = truth.iter().map(|v| (v - mean).powi(2)).sum::<f64>();
            let sse: f64 = (0..test.len())
                .map(|i| (pred[i * d + j] - truth[i]).powi(2))
                .sum();
            1.0 - sse / var
        })
        .sum::<f64>()
        / d as f64
}

/// SHA-256 of a file's bytes, hex.
pub fn sha(path: &Path) -> String {
    use sha2::{Digest, Sha256};
    format!("{:x}", Sha256::digest(std::fs::read(path).unwrap()))
}

/// Every file under `dir` (recursively), by path relative to it → full path.
pub fn files(dir: &Path) -> std::collections::BTreeMap<PathBuf, PathBuf> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(dir).unwrap().to_path_buf(), p);
            }
        }
    }
    out
}

/// A count from the environment variable `name` (for longer local runs), else `default`.
pub fn env_count(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The log spec of `tests/python/write_pendulum_log.py`'s logs (tests/logs.rs, the fuzzer).
pub const PENDULUM_LOG_SPEC: &str = include_str!("../data/pendulum_log.toml");
