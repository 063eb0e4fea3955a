//! Bad input of every kind gives one clear error line naming the file, never a panic.

use crate::common;

use std::path::{Path, PathBuf};

use common::{fails_with, ok, python, s, tmp};
use mbrl::trace::{self, ReadMode};

fn recorded(dir: &Path, episodes: &str) -> PathBuf {
    let out = dir.join("good");
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        episodes,
        "--steps",
        "300",
        "--seed",
        "1",
        "--out",
        s(&out),
    ]);
    out
}

#[test]
fn truncated_mcap_is_an_error_and_its_complete_episodes_are_recoverable() {
    let dir = tmp();
    let good = recorded(dir.path(), "8").with_extension("mcap");
    let full = trace::read_trace(&good, ReadMode::Strict).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cut_path = dir.path().join("cut.mcap");
    let mut recovered_counts = vec![];
    for fraction in [0.2, 0.5, 0.8, 0.97] {
        let cut = (bytes.len() as f64 * fraction) as usize;
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        fails_with(&["info", s(&cut_path)], "cut.mcap");
        fails_with(&["replay", s(&cut_path)], "truncated");
        let t = trace::read_trace(&cut_path, ReadMode::Recover).unwrap();
        assert_eq!(
            t.episodes[..],
            full.episodes[..t.episodes.len()],
            "recovered prefix differs"
        );
        recovered_counts.push(t.episodes.len());
        ok(&["info", s(&cut_path), "--recover"]);
    }
    assert!(
        recovered_counts.windows(2).all(|w| w[0] <= w[1]),
        "{recovered_counts:?}"
    );
    assert!(
        *recovered_counts.last().unwrap() >= 6,
        "{recovered_counts:?}"
    );
    assert!(recovered_counts[0] < 8);
}

/// Starts a long recording into `out` and waits until its temporary MCAP
/// (`NAME.mcap.<pid>.partial`) holds `bytes`; returns the running writer and that file.
fn writer_under_way(out: &Path, seed: &str, bytes: u64) -> (std::process::Child, PathBuf) {
    let child = common::mbrl()
        .args([
            "record",
            "--system",
            "acrobot",
            "--episodes",
            "100000",
            "--steps",
            "200",
        ])
        .args(["--seed", seed, "--out", s(out)])
        .spawn()
        .unwrap();
    let name = out.file_name().unwrap().to_str().unwrap();
    let partial = out.with_file_name(format!("{name}.mcap.{}.partial", child.id()));
    let started = std::time::Instant::now();
    while std::fs::metadata(&partial).map(|m| m.len()).unwrap_or(0) < bytes {
        assert!(started.elapsed().as_secs() < 60, "writer produced nothing");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    (child, partial)
}

#[test]
fn killed_writer_leaves_a_readable_prefix() {
    let dir = tmp();
    let out = dir.path().join("killed");
    let (mut child, partial) = writer_under_way(&out, "3", 200_000);
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(
        !dir.path().join("killed.mcap").exists(),
        "unfinished file must not look finished"
    );
    fails_with(&["info", s(&partial)], "--recover");
    let t = trace::read_trace(&partial, ReadMode::Recover).unwrap();
    assert!(!t.episodes.is_empty());
    for (i, e) in t.episodes.iter().enumerate() {
        assert_eq!(e.index as usize, i);
        assert_eq!(e.steps(), 200);
    }
    let replay = ok(&["replay", s(&partial), "--recover"]);
    assert!(replay.contains("ok: within tolerance"), "{replay}");
}

#[test]
fn corrupt_and_foreign_mcap_files_are_rejected() {
    let dir = tmp();
    let good = recorded(dir.path(), "2").with_extension("mcap");
    let mut bytes = std::fs::read(&good).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 64] {
        *b ^= 0x5a;
    }
    let corrupt = dir.path().join("corrupt.mcap");
    std::fs::write(&corrupt, &bytes).unwrap();
    fails_with(&["info", s(&corrupt)], "corrupt.mcap");

    let not_mcap = dir.path().join("text.mcap");
    std::fs::write(&not_mcap, "hello").unwrap();
    fails_with(&["info", s(&not_mcap)], "not an MCAP file");

    let foreign = dir.path().join("foreign.mcap");
    python("make_bad_files.py", &["foreign-mcap", s(&foreign)]);
    fails_with(&["replay", s(&foreign)], "not an mbrl trace");
}

#[test]
fn parquet_with_wrong_columns_or_values_is_rejected() {
    let dir = tmp();
    let good = recorded(dir.path(), "2").with_extension("parquet");
    let cases = [
        ("drop", "theta_2", "missing [\"theta_2\"]"),
        ("extra", "bonus", "unexpected [\"bonus\"]"),
        (
            "rename",
            "reward",
            "missing [\"reward\"], unexpected [\"reward_x\"]",
        ),
        ("nan", "theta_dot_1", "theta_dot_1 is NaN"),
        ("empty-episode", "-", "episode 0 has no steps"),
    ];
    for (mode, column, needle) in cases {
        let bad = dir.path().join(format!("{mode}.parquet"));
        python(
            "make_bad_files.py",
            &["parquet", s(&good), s(&bad), mode, column],
        );
        let err = fails_with(&["info", s(&bad)], needle);
        assert!(err.contains(&format!("{mode}.parquet")), "{err}");
    }
    let garbage = dir.path().join("garbage.parquet");
    std::fs::write(&garbage, b"PAR1 not really").unwrap();
    fails_with(&["info", s(&garbage)], "garbage.parquet");
}

#[test]
fn bad_csv_inputs_are_rejected_with_the_line() {
    let dir = tmp();
    let csv = common::reference_csv("acrobot", "random");
    let text = std::fs::read_to_string(&csv).unwrap();
    let write = |name: &str, content: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, content).unwrap();
        p
    };
    let out = dir.path().join("out");
    let import = |p: &Path, system: &str, needle: &str| {
        fails_with(
            &["import", s(p), "--system", system, "--out", s(&out)],
            needle,
        )
    };
    // NaN and inf values
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let fields: Vec<&str> = text.lines().nth(5).unwrap().split(',').collect();
    let nan_line = format!("{},NaN,{}", fields[0], fields[2..].join(","));
    lines[5] = nan_line;
    let err = import(&write("nan.csv", &lines.join("\n")), "acrobot", "line 6");
    assert!(err.contains("nan.csv") && err.contains("theta_1"), "{err}");
    let inf_line = format!("{},{},inf,{}", fields[0], fields[1], fields[3..].join(","));
    lines[5] = inf_line;
    import(&write("inf.csv", &lines.join("\n")), "acrobot", "is inf");
    // Missing, extra and misnamed columns
    import(
        &write("missing.csv", &text.replacen("theta_dot_2,", "", 1)),
        "acrobot",
        "missing [\"theta_dot_2\"]",
    );
    let extra = text.replacen("epoch_id", "epoch_id,bonus", 1);
    import(
        &write("extra.csv", &extra),
        "acrobot",
        "unexpected [\"bonus\"]",
    );
    let renamed = text.replacen("theta_dot_2", "omega_2", 1);
    import(
        &write("renamed.csv", &renamed),
        "acrobot",
        "missing [\"theta_dot_2\"], unexpected [\"omega_2\"]",
    );
    // Wrong system
    let err = import(
        &csv,
        "acrobot_sincos",
        "columns are those of system 'acrobot'",
    );
    assert!(err.contains("X_train.csv"), "{err}");
    // An episode with no steps: a restart row that is already the final row
    let empty = "fake_ts,theta_1,theta_2,theta_dot_1,theta_dot_2,torque,reward,restart,epoch_id\n\
                 t,0.1,0.2,0.3,0.4,,,1.0,0.0\n";
    import(&write("empty.csv", empty), "acrobot", "has no steps");
    import(
        &write("header_only.csv", "fake_ts,theta_1\n"),
        "acrobot",
        "missing",
    );
    import(&write("nothing.csv", ""), "acrobot", "empty file");
    // A file cut inside an episode
    let cut: String = text.lines().take(300).map(|l| format!("{l}\n")).collect();
    import(&write("cut.csv", &cut), "acrobot", "ends inside an episode");
    fails_with(
        &[
            "import",
            "/no/such.csv",
            "--system",
            "acrobot",
            "--out",
            s(&out),
        ],
        "/no/such.csv",
    );
}

#[test]
fn bad_arguments_are_clear_errors() {
    let dir = tmp();
    let out = dir.path().join("x");
    fails_with(
        &[
            "record",
            "--system",
            "acrobot",
            "--policy",
            "greedy",
            "--out",
            s(&out),
        ],
        "unknown policy 'greedy'",
    );
    let (success, _, stderr) = common::run(&["record", "--system", "segway", "--out", s(&out)]);
    assert!(
        !success && stderr.contains("unknown system 'segway'"),
        "{stderr}"
    );
    let (success, _, stderr) = common::run(&["record", "--bogus"]);
    assert!(
        !success && stderr.contains("--bogus") && !stderr.contains("panicked"),
        "{stderr}"
    );
    fails_with(
        &[
            "record",
            "--system",
            "acrobot",
            "--steps",
            "0",
            "--out",
            s(&out),
        ],
        "0 is not in 1..=1000000",
    );
    fails_with(&["info", "/no/such/trace.parquet"], "no such trace file");
    fails_with(
        &["info", s(&common::reference_csv("acrobot", "random"))],
        "mbrl import",
    );
    fails_with(&["--threads", "0", "info", "x"], "--threads");
}

/// Sizes that would exhaust memory or run for ever are refused with one line naming the
/// flag or key, the value and the range, before anything is trained or allocated.
#[test]
fn sizes_beyond_sane_bounds_are_refused_before_anything_runs() {
    let dir = tmp();
    let good = recorded(dir.path(), "2");
    let (trace, model) = (good.with_extension("parquet"), dir.path().join("m"));
    let (t, m) = (s(&trace), s(&model));
    fails_with(
        &[
            "train",
            "--model",
            "darmdn:99999999999",
            "--trace",
            t,
            "--out",
            m,
        ],
        "components after ':' must be a positive integer up to 100",
    );
    fails_with(
        &[
            "train",
            "--model",
            "dmdn",
            "--trace",
            t,
            "--out",
            m,
            "--set",
            "epochs=-3",
        ],
        "--set 'epochs=-3': epochs must be a whole number in 1..=100000, got -3",
    );
    fails_with(
        &[
            "train",
            "--model",
            "darmdn:3",
            "--trace",
            t,
            "--out",
            m,
            "--set",
            "width=1e9",
        ],
        "width must be a whole number in 1..=10000, got 1e9",
    );
    fails_with(
        &[
            "train",
            "--model",
            "gp",
            "--trace",
            t,
            "--out",
            m,
            "--set",
            "inducing=50000",
        ],
        "inducing must be a whole number in 1..=20000",
    );
    let eval_dir = dir.path().join("eval");
    let out = s(&eval_dir);
    fails_with(
        &[
            "eval",
            "--models",
            "arlin",
            "--train",
            t,
            "--out",
            out,
            "--horizon",
            "5000",
        ],
        "5000 is not in 1..=1000",
    );
    fails_with(
        &[
            "record",
            "--system",
            "acrobot",
            "--episodes",
            "4000000000",
            "--out",
            m,
        ],
        "is not in 1..=100000",
    );
    // Each flag within its range, their product not: refused with the estimate, nothing
    // written; raising --max-memory is the way out.
    let err = fails_with(
        &[
            "eval",
            "--models",
            "arlin",
            "--train",
            t,
            "--out",
            out,
            "--starts",
            "100000",
            "--futures",
            "10000",
            "--horizon",
            "1000",
        ],
        "over --max-memory 8.0 GiB",
    );
    // 2 × 1e5 × 1e4 × 1001 × (4 × 8 + 24) bytes ≈ 104,412 GiB.
    assert!(err.contains("about 104412"), "{err}");
    assert!(
        !dir.path().join("eval").exists(),
        "nothing is written for a refused request"
    );
}

#[test]
fn a_failed_run_keeps_the_previous_trace() {
    let dir = tmp();
    let good = recorded(dir.path(), "2");
    let before = std::fs::read(good.with_extension("mcap")).unwrap();
    let before_parquet = std::fs::read(good.with_extension("parquet")).unwrap();
    // Importing a bad file to the same name must not touch the existing trace.
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "fake_ts,theta_1\n").unwrap();
    fails_with(
        &["import", s(&bad), "--system", "acrobot", "--out", s(&good)],
        "bad.csv",
    );
    assert_eq!(std::fs::read(good.with_extension("mcap")).unwrap(), before);
    // A run over the same name killed half way (SIGKILL, after its MCAP has grown): the
    // writers work on temporary files of their own, so both files of the previous trace
    // survive, byte for byte, and a second writer started meanwhile is refused.
    let (mut child, _) = writer_under_way(&good, "4", 100_000);
    fails_with(
        &[
            "record",
            "--system",
            "acrobot",
            "--episodes",
            "1",
            "--out",
            s(&good),
        ],
        &format!("another mbrl process (pid {}) is writing it", child.id()),
    );
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(std::fs::read(good.with_extension("mcap")).unwrap(), before);
    assert_eq!(
        std::fs::read(good.with_extension("parquet")).unwrap(),
        before_parquet
    );
    assert!(trace::read_trace(&good.with_extension("parquet"), ReadMode::Strict).is_ok());
    // The lock died with its holder: the next run succeeds and replaces both files.
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--episodes",
        "1",
        "--steps",
        "5",
        "--out",
        s(&good),
    ]);
    assert_ne!(std::fs::read(good.with_extension("mcap")).unwrap(), before);
}

/// Outputs are written through symlinks (the link stays), `-` is standard output, and a path
/// that is a folder is refused without being touched.
#[test]
fn outputs_follow_symlinks_and_refuse_what_is_not_a_file() {
    let dir = tmp();
    let good = recorded(dir.path(), "1");
    let mcap = good.with_extension("mcap");
    let real = dir.path().join("real.csv");
    let link = dir.path().join("link.csv");
    std::fs::write(&real, "old").unwrap();
    std::os::unix::fs::symlink(&real, &link).unwrap();
    ok(&["export", s(&mcap), "--csv", s(&link)]);
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    let written = std::fs::read_to_string(&real).unwrap();
    assert_eq!(written.lines().count(), 302, "a header and 301 rows");
    let stdout = ok(&["export", s(&mcap), "--csv", "-"]);
    assert_eq!(stdout, written, "`-` streams the same CSV");
    // A stream that already exists is written to as a stream: /dev/stdout (a symlink into
    // /proc, which a rename as root would have replaced) and a FIFO.
    let through_dev = ok(&["export", s(&mcap), "--csv", "/dev/stdout"]);
    assert_eq!(through_dev, written);
    assert!(std::fs::symlink_metadata("/dev/stdout")
        .unwrap()
        .file_type()
        .is_symlink());
    let fifo = dir.path().join("fifo.csv");
    let c = std::ffi::CString::new(s(&fifo)).unwrap();
    // SAFETY: mkfifo with a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    ok(&["export", s(&mcap), "--csv", s(&fifo)]);
    assert_eq!(reader.join().unwrap(), written);
    // Outputs that are files to keep (a recording) are refused on a device.
    fails_with(
        &["render", "trace", s(&mcap), "--out", "/dev/null"],
        "not a regular file",
    );
    let folder = dir.path().join("folder.csv");
    std::fs::create_dir(&folder).unwrap();
    fails_with(
        &["export", s(&mcap), "--csv", s(&folder)],
        "not a regular file",
    );
    assert!(folder.is_dir());
}

/// A fit that could never fit in memory is refused with the estimate before anything is
/// allocated or written, in train, eval and loop alike; `--max-memory` raises the budget.
#[test]
fn fits_beyond_the_memory_budget_are_refused_with_the_estimate() {
    let dir = tmp();
    let t = recorded(dir.path(), "2");
    let t = s(&t);
    let out = dir.path().join("m");
    let huge = [
        "--model",
        "darmdn:10",
        "--set",
        "width=10000",
        "--set",
        "layers=63",
    ];
    let started = std::time::Instant::now();
    let mut args = vec!["train", "--trace", t, "--out", s(&out)];
    args.extend(huge);
    let err = fails_with(&args, "over --max-memory 8.0 GiB");
    // The documented bound, by hand: raw Acrobot has 4 observed + 1 action inputs and
    // 4 × 10 × 3 mixture outputs; parameters i·w + (L − 1)·w² + w·heads, each with its
    // gradient and two Adam moments in f32; a minibatch of 50 keeps w·L·3 activations; the
    // data is n × (i + o) f64.
    let transitions = 2 * 300;
    let (i, o, w, l, heads, batch) = (5u64, 4u64, 10_000u64, 63u64, 120u64, 50u64);
    let params = i * w + (l - 1) * w * w + w * heads;
    let bytes = params * 16 + batch * w * l * 3 * 4 + transitions * (i + o) * 8;
    let gib = bytes as f64 / (1u64 << 30) as f64;
    assert!(
        err.contains(&format!("about {gib:.1} GiB")),
        "{err} (expected {gib:.1})"
    );
    assert!(
        started.elapsed().as_secs() < 20,
        "refused before allocating"
    );
    assert!(!out.with_extension("json").exists());
    // An exact GP's n² kernels count per output dimension; a small budget refuses it too.
    let ev = dir.path().join("ev");
    fails_with(
        &[
            "eval",
            "--train",
            t,
            "--models",
            "gp",
            "--set",
            "sparse_above=20000",
            "--out",
            s(&ev),
            "--max-memory",
            "0.001",
            "--starts",
            "1",
            "--futures",
            "1",
        ],
        "fitting gp (2 model(s) on 600 transitions) would take about",
    );
    assert!(!ev.exists());
    fails_with(
        &[
            "loop",
            "--system",
            "acrobot",
            "--model",
            "darmdn:10",
            "--set",
            "width=10000",
            "--set",
            "layers=63",
            "--out",
            s(&dir.path().join("run")),
        ],
        "over --max-memory 8.0 GiB",
    );
    assert!(!dir.path().join("run").exists());
}

/// A key that names a choice lists its choices, in one line.
#[test]
fn a_bad_choice_names_the_choices() {
    let dir = tmp();
    let t = recorded(dir.path(), "1");
    fails_with(
        &[
            "train",
            "--trace",
            s(&t),
            "--model",
            "darmdn:1",
            "--set",
            "plateau_rule=pytorch",
            "--out",
            s(&dir.path().join("m")),
        ],
        "--set 'plateau_rule=pytorch': plateau_rule must be one of sign_aware, torch, got pytorch",
    );
}

/// A user's `ATEN_CPU_CAPABILITY` naming kernels the CPU lacks (a faster setting copied from an
/// AVX-512 machine) is one clear line and exit status 1, not libtorch's illegal instruction
/// (signal 4, no message); where the CPU has the set, the same command trains. What the CPU
/// has is read from /proc/cpuinfo, not from mbrl.
#[test]
fn kernels_the_cpu_lacks_are_refused_in_one_line() {
    let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap();
    let flags: std::collections::BTreeSet<&str> = flags
        .lines()
        .find(|l| l.starts_with("flags"))
        .map(|l| l.split_whitespace().collect())
        .unwrap_or_default();
    let has = |set: &[&str]| set.iter().all(|f| flags.contains(f));
    let dir = tmp();
    let trace = dir.path().join("t");
    ok(&[
        "record",
        "--system",
        "pendulum",
        "--episodes",
        "2",
        "--steps",
        "30",
        "--out",
        s(&trace),
    ]);
    for (capability, needs) in [
        (
            "avx512",
            &["avx512f", "avx512vl", "avx512bw", "avx512dq", "fma"][..],
        ),
        ("avx2", &["avx2", "fma"][..]),
    ] {
        let model = dir.path().join(format!("m_{capability}"));
        let out = common::mbrl()
            .args([
                "train",
                "--model",
                "dmdn:1",
                "--set",
                "epochs=1",
                "--trace",
                s(&trace.with_extension("parquet")),
                "--out",
                s(&model),
            ])
            .args(common::SHORT_FIT)
            .env("ATEN_CPU_CAPABILITY", capability)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        if has(needs) {
            assert!(out.status.success(), "{capability}: {stderr}");
            assert!(model.with_extension("safetensors").exists());
        } else {
            assert_eq!(out.status.code(), Some(1), "{capability}: {stderr}");
            assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
            assert!(
                stderr.contains(&format!("ATEN_CPU_CAPABILITY={capability}"))
                    && stderr.contains("this CPU does not have"),
                "{stderr}"
            );
            assert!(!model.with_extension("safetensors").exists());
        }
    }
}
