//! Traces end to end through the CLI, checked with the Python `mcap`, polars and pyarrow.

use crate::common;

use std::path::Path;

use common::{ok, python, s, tmp};
use mbrl::trace::{self, ReadMode};

fn record(dir: &Path, name: &str, system: &str, seed: &str) -> std::path::PathBuf {
    let out = dir.join(name);
    ok(&[
        "record",
        "--system",
        system,
        "--policy",
        "random",
        "--episodes",
        "3",
        "--steps",
        "40",
        "--seed",
        seed,
        "--out",
        s(&out),
    ]);
    out
}

#[test]
fn recorded_trace_is_valid_for_python_mcap_and_jsonschema() {
    let dir = tmp();
    for system in ["acrobot", "acrobot_sincos"] {
        let base = record(dir.path(), system, system, "5");
        let mcap = base.with_extension("mcap");
        let summary: serde_json::Value = serde_json::from_str(&python(
            "check_mcap.py",
            &[s(&mcap), &common::schemas_dir()],
        ))
        .unwrap();
        assert_eq!(summary["episodes"], 3);
        assert_eq!(summary["step_messages"], 3 * 41);
        assert_eq!(summary["topics"][format!("/{system}/episode")], 3);
        assert_eq!(summary["messages"], 3 * 41 + 3);
        assert_eq!(summary["statistics_message_count"], 3 * 41 + 3);
        let run = &summary["metadata"]["mbrl.run"];
        assert_eq!(run["system"], system);
        assert_eq!(run["seed"], "5");
        assert_eq!(run["episode_length"], "40");
        let hash = &summary["metadata"]["mbrl.run_end"]["content_hash"];
        assert_eq!(hash.as_str().unwrap().len(), 64);
    }
}

#[test]
fn parquet_equals_mcap_for_polars_and_pyarrow() {
    let dir = tmp();
    for system in ["acrobot", "acrobot_sincos"] {
        let base = record(dir.path(), system, system, "9");
        let out = python(
            "compare_parquet_mcap.py",
            &[
                s(&base.with_extension("mcap")),
                s(&base.with_extension("parquet")),
            ],
        );
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(v["rows"], 3 * 41);
        assert_eq!(v["metadata"]["mbrl.system"], system);
        assert_eq!(v["metadata"]["mbrl.policy"], "random");
        // Both readers of mbrl agree too, and with the content hash.
        let a = trace::read_trace(&base.with_extension("mcap"), ReadMode::Strict).unwrap();
        let b = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
        assert_eq!(a, b);
        assert_eq!(v["metadata"]["mbrl.content_hash"], a.content_hash());
    }
}

#[test]
fn same_seed_gives_bit_identical_files() {
    let dir = tmp();
    let run = |name: &str, seed: &str| {
        let out = dir.path().join(name);
        let status = common::mbrl()
            .env("SOURCE_DATE_EPOCH", "1700000000")
            .args([
                "record",
                "--system",
                "acrobot",
                "--episodes",
                "4",
                "--steps",
                "60",
            ])
            .args(["--seed", seed, "--out", s(&out)])
            .status()
            .unwrap();
        assert!(status.success());
        (
            std::fs::read(out.with_extension("mcap")).unwrap(),
            std::fs::read(out.with_extension("parquet")).unwrap(),
        )
    };
    let a = run("a", "3");
    let b = run("b", "3");
    let c = run("c", "4");
    assert!(a.0 == b.0, "MCAP files differ for the same seed");
    assert!(a.1 == b.1, "Parquet files differ for the same seed");
    assert!(a.0 != c.0, "a different seed must give different data");
    // Without the pinned clock only the creation time differs: the content hashes agree.
    let d = record(dir.path(), "d", "acrobot", "3");
    let e = record(dir.path(), "e", "acrobot", "3");
    let d = trace::read_trace(&d.with_extension("mcap"), ReadMode::Strict).unwrap();
    let e = trace::read_trace(&e.with_extension("parquet"), ReadMode::Strict).unwrap();
    assert_eq!(d.content_hash(), e.content_hash());
    assert_eq!(d.episodes, e.episodes);
}

#[test]
fn import_export_import_is_exact_for_every_reference_csv() {
    let dir = tmp();
    let data = common::reference_data();
    let files = [
        ("acrobot", data.join("acrobot/linear/X_train.csv")),
        ("acrobot", data.join("acrobot/random/X_train.csv")),
        (
            "acrobot_sincos",
            data.join("acrobot_sincos/linear/X_train.csv"),
        ),
        (
            "acrobot_sincos",
            data.join("acrobot_sincos/random/X_train.csv"),
        ),
        (
            "acrobot",
            data.join("acrobot/real_traces_random_policy.csv"),
        ),
        (
            "acrobot",
            data.join("acrobot/real_traces_rs_true_dynamics.csv"),
        ),
    ];
    for (i, (system, csv)) in files.iter().enumerate() {
        let first = dir.path().join(format!("first{i}"));
        let second = dir.path().join(format!("second{i}"));
        let exported = dir.path().join(format!("export{i}.csv"));
        ok(&[
            "import",
            s(csv),
            "--system",
            system,
            "--policy",
            "p",
            "--out",
            s(&first),
        ]);
        ok(&[
            "export",
            s(&first.with_extension("mcap")),
            "--csv",
            s(&exported),
        ]);
        ok(&[
            "import",
            s(&exported),
            "--system",
            system,
            "--policy",
            "p",
            "--out",
            s(&second),
        ]);
        let a = trace::read_trace(&first.with_extension("parquet"), ReadMode::Strict).unwrap();
        let b = trace::read_trace(&second.with_extension("mcap"), ReadMode::Strict).unwrap();
        assert_eq!(a.episodes, b.episodes, "{}", csv.display());
        assert_eq!(a.content_hash(), b.content_hash());
        let expected_episodes = if csv.ends_with("X_train.csv") {
            10
        } else if csv.to_string_lossy().contains("rs_true") {
            101
        } else {
            100
        };
        assert_eq!(a.episodes.len(), expected_episodes, "{}", csv.display());
        // The numbers are the file's own: the first data row, parsed straight from the text.
        let text = std::fs::read_to_string(csv).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let row: Vec<&str> = lines.next().unwrap().split(',').collect();
        let names = mbrl::system::by_name(system)
            .unwrap()
            .spec()
            .observation_names();
        for (j, name) in names.iter().enumerate() {
            let col = header.iter().position(|h| h == name).unwrap();
            assert_eq!(
                a.episodes[0].observations[0][j],
                row[col].parse::<f64>().unwrap()
            );
        }
    }
}

#[test]
fn replay_is_exact_on_recorded_traces_and_detects_tampering() {
    let dir = tmp();
    let base = record(dir.path(), "r", "acrobot_sincos", "2");
    let out = ok(&["replay", s(&base.with_extension("parquet"))]);
    assert!(out.contains("ok: within tolerance"), "{out}");
    assert!(out.contains("cos_theta_1"), "{out}");
    // A trace whose actions were changed no longer replays.
    let mut t = trace::read_trace(&base.with_extension("mcap"), ReadMode::Strict).unwrap();
    t.episodes[1].actions[10][0] = (t.episodes[1].actions[10][0] + 1.0) % 3.0;
    let tampered = dir.path().join("tampered");
    trace::write_trace(&t, &tampered).unwrap();
    common::fails_with(
        &["replay", s(&tampered.with_extension("mcap"))],
        "episode 1 step 11",
    );
    // Each-step mode checks transitions one by one: the tampered step is the only bad one.
    common::fails_with(
        &["replay", s(&tampered.with_extension("mcap")), "--each-step"],
        "tolerance",
    );
}

#[test]
fn replay_reference_data_step_by_step() {
    let dir = tmp();
    let out = dir.path().join("lin");
    let csv = common::reference_csv("acrobot", "linear");
    ok(&["import", s(&csv), "--system", "acrobot", "--out", s(&out)]);
    let report = ok(&["replay", s(&out.with_extension("parquet")), "--each-step"]);
    assert!(report.contains("replayed 5000 transitions"), "{report}");
    // The file's values are rounded to 16 digits; open loop over 500 chaotic steps amplifies that.
    common::fails_with(&["replay", s(&out.with_extension("parquet"))], "deviates");
}

#[test]
fn info_reports_episodes_ranges_and_metadata() {
    let dir = tmp();
    let base = record(dir.path(), "i", "acrobot", "1");
    let out = ok(&["info", s(&base.with_extension("mcap"))]);
    for needle in [
        "system        acrobot",
        "seed          1",
        "episodes      3  steps 120  rows 123",
        "theta_dot_2",
        "mean_reward",
    ] {
        assert!(out.contains(needle), "missing {needle:?} in\n{out}");
    }
    let t = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
    let mean0 = format!("{:.6}", t.episodes[0].mean_reward());
    assert!(out.contains(&mean0), "{out}");
}

#[test]
fn help_explains_every_subcommand() {
    // Each subcommand's help names the flags that are its own.
    for (sub, flags) in [
        (
            "record",
            &["--system", "--policy", "--episodes", "--out"][..],
        ),
        ("import", &["--system", "--policy", "--out"]),
        ("export", &["--csv", "--recover"]),
        ("replay", &["--tolerance", "--each-step", "--recover"]),
        ("info", &["--recover"]),
    ] {
        let out = ok(&[sub, "--help"]);
        for flag in flags {
            assert!(out.contains(flag), "{sub} --help lacks {flag}: {out}");
        }
        assert!(
            !out.contains("--tolerance") || sub == "replay",
            "{sub}: {out}"
        );
    }
    let out = ok(&["record", "--help"]);
    assert!(
        out.contains("[default: 200]") && out.contains("[default: random]"),
        "{out}"
    );
}

#[test]
fn csv_angles_that_count_turns_import_wrapped_with_the_files_values_in_the_states() {
    use std::f64::consts::{PI, TAU};
    let dir = tmp();
    let csv = common::reference_csv("acrobot", "linear");
    let turned = dir.path().join("turned.csv");
    let spans: serde_json::Value = serde_json::from_str(&python(
        "turn_angles.py",
        &[s(&csv), s(&turned), "theta_1", "theta_2"],
    ))
    .unwrap();
    let import = |file: &Path, name: &str| {
        let out = dir.path().join(name);
        let (success, _, stderr) = common::run(&[
            "import",
            s(file),
            "--system",
            "acrobot",
            "--policy",
            "linear",
            "--out",
            s(&out),
        ]);
        assert!(success, "{stderr}");
        (out.with_extension("parquet"), stderr)
    };
    let (plain, quiet) = import(&csv, "plain");
    let (turns, said) = import(&turned, "turns");
    assert!(!quiet.contains("wrapped"), "{quiet}");
    assert!(
        said.contains("angle 'theta_1'") && said.contains("were wrapped"),
        "{said}"
    );
    let (plain, turns) = (
        trace::read_trace(&plain, ReadMode::Strict).unwrap(),
        trace::read_trace(&turns, ReadMode::Strict).unwrap(),
    );
    let file_values: Vec<Vec<f64>> = std::fs::read_to_string(&turned)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .skip(1)
                .take(4)
                .map(|v| v.parse().unwrap())
                .collect()
        })
        .collect();
    let beyond = file_values.iter().filter(|r| r[0].abs() > 3.0 * PI).count();
    assert!(beyond > 0, "the linear policy swings θ1 past ±3π: {spans}");
    let mut row = 0;
    for (t, p) in turns.episodes.iter().zip(&plain.episodes) {
        for ((o, st), q) in t.observations.iter().zip(&t.states).zip(&p.observations) {
            for j in 0..2 {
                assert!((-PI..PI).contains(&o[j]), "{}", o[j]);
                let gap = (o[j] - q[j]).abs();
                assert!(
                    gap < 1e-9 || (TAU - gap).abs() < 1e-9,
                    "{} vs {}",
                    o[j],
                    q[j]
                );
                assert_eq!(
                    st[j], file_values[row][j],
                    "the file's value stays in the state"
                );
            }
            assert_eq!(o[2..], q[2..]);
            row += 1;
        }
    }
    // The simulator's dynamics are periodic in the angles: the turned trace replays.
    ok(&[
        "replay",
        s(&dir.path().join("turns.parquet")),
        "--each-step",
    ]);
}
