//! A user's own MCAP logs: `inspect-mcap` and `import-mcap` on logs written by real Python
//! clients, the alignment checked against the writer's own record of what it simulated.

use crate::common;

use std::path::{Path, PathBuf};

use common::{fails_with, ok, python, rerun_cli, s, tmp};
use mbrl::trace::{self, ReadMode};

const SPEC: &str = common::PENDULUM_LOG_SPEC;

/// Writes the pendulum log with `encoding` (and its truth file); returns (log, truth).
fn pendulum_log(dir: &Path, encoding: &str, faults: bool) -> (PathBuf, serde_json::Value) {
    pendulum_log_sized(dir, encoding, faults, &[])
}

fn pendulum_log_sized(
    dir: &Path,
    encoding: &str,
    faults: bool,
    sizes: &[&str],
) -> (PathBuf, serde_json::Value) {
    let log = dir.join(format!("{encoding}.mcap"));
    let truth = dir.join(format!("{encoding}.truth.json"));
    let mut args = vec![encoding, s(&log), s(&truth)];
    if faults {
        args.push("--faults");
    }
    args.extend(sizes);
    python("write_pendulum_log.py", &args);
    let truth = serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    (log, truth)
}

fn write_spec(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn ros2_protobuf_and_json_logs_import_to_exactly_what_their_writer_simulated() {
    let dir = tmp();
    let spec = write_spec(dir.path(), "spec.toml", SPEC);
    let mut hashes = vec![];
    for encoding in ["ros2", "protobuf", "json"] {
        let out = dir.path().join(format!("imported_{encoding}"));
        check_import(dir.path(), encoding, &spec, &out);
        let t = trace::read_trace(&out.with_extension("mcap"), ReadMode::Strict).unwrap();
        hashes.push(t.content_hash());
    }
    // The same trace from all three writers.
    assert!(hashes.iter().all(|h| *h == hashes[0]), "{hashes:?}");
}

fn check_import(dir: &Path, encoding: &str, spec: &Path, out: &Path) {
    let (log, truth) = pendulum_log(dir, encoding, true);
    let said = ok(&["import-mcap", s(&log), "--spec", s(spec), "--out", s(out)]);
    assert!(
        said.contains("4 episode(s) (118 steps"),
        "{encoding}: {said}"
    );
    let t = trace::read_trace(&out.with_extension("parquet"), ReadMode::Strict).unwrap();
    assert_eq!(t.meta.system.name(), "log:pendulum_log");
    let want = truth["episodes"].as_array().unwrap();
    assert_eq!(t.episodes.len(), want.len());
    for (e, w) in t.episodes.iter().zip(want) {
        let obs: Vec<Vec<f64>> = serde_json::from_value(w["observations"].clone()).unwrap();
        let acts: Vec<Vec<f64>> = serde_json::from_value(w["actions"].clone()).unwrap();
        // Jittered observations on their ticks, each command on the step it answers, and the
        // dropped message's step lost: bit for bit what the writer simulated.
        assert_eq!(e.observations, obs);
        assert_eq!(e.actions, acts);
        for ((o, a), r) in e.observations.iter().zip(&e.actions).zip(&e.rewards) {
            let want = -(o[0] * o[0] + 0.1 * o[1] * o[1] + 0.001 * a[0] * a[0]);
            assert!(
                (r - want).abs() <= 1e-12 * want.abs().max(1.0),
                "{r} vs {want}"
            );
        }
    }
    // Both files, read by the Python clients, agree value for value.
    let v: serde_json::Value = serde_json::from_str(&python(
        "compare_parquet_mcap.py",
        &[
            s(&out.with_extension("mcap")),
            s(&out.with_extension("parquet")),
        ],
    ))
    .unwrap();
    assert_eq!(v["rows"], 118 + 4);
    // The trace explains itself: later stages need neither the log nor the spec file.
    std::fs::remove_file(&log).unwrap();
    let info = ok(&["info", s(&out.with_extension("mcap"))]);
    assert!(
        info.contains("log:pendulum_log") && info.contains("position[0]"),
        "{info}"
    );
}

#[test]
fn darmdn_learns_an_imported_ros2_log_and_its_futures_are_drawn() {
    let dir = tmp();
    let (log, _) = pendulum_log_sized(
        dir.path(),
        "ros2",
        false,
        &["--episodes", "8", "--steps", "100"],
    );
    let spec = write_spec(dir.path(), "spec.toml", SPEC);
    let t = dir.path().join("t");
    ok(&["import-mcap", s(&log), "--spec", s(&spec), "--out", s(&t)]);
    let tp = t.with_extension("parquet");
    let eval = dir.path().join("eval");
    ok(&[
        "eval",
        "--models",
        "darmdn:10",
        "--train",
        s(&tp),
        "--out",
        s(&eval),
        "--folds",
        "4",
        "--starts",
        "5",
    ]);
    // One-step R2 per fold and dimension, averaged, read back by polars.
    let r2: f64 = python(
        "mean_metric.py",
        &[s(&eval.join("metrics.parquet")), "darmdn:10", "valid", "r2"],
    )
    .trim()
    .parse()
    .unwrap();
    assert!(r2 >= 0.99, "one-step R2 {r2}");
    let rrd = dir.path().join("futures.rrd");
    ok(&[
        "render",
        "futures",
        "--trace",
        s(&tp),
        "--futures",
        s(&eval.join("futures.mcap")),
        "--models",
        "darmdn:10",
        "--out",
        s(&rrd),
    ]);
    rerun_cli(&["rrd", "verify", s(&rrd)]);
    let printed = rerun_cli(&["rrd", "print", s(&rrd)]);
    assert!(printed.contains("futures/darmdn"), "{printed}");
    // The trace may not replace the log it comes from.
    fails_with(
        &[
            "import-mcap",
            s(&log),
            "--spec",
            s(&spec),
            "--out",
            s(&log.with_extension("")),
        ],
        "would overwrite the log itself",
    );
}

#[test]
fn inspect_lists_topics_encodings_counts_rates_and_field_paths() {
    let dir = tmp();
    let (log, _) = pendulum_log(dir.path(), "json", false);
    let out = ok(&["inspect-mcap", s(&log)]);
    for needle in [
        "3 topic(s), 243 message(s)",
        "/joint_states  schema JointState (jsonschema)  messages json  count 123",
        "/effort_command  schema Float64MultiArray (jsonschema)  messages json  count 120",
        "/diagnostics",
        "(no message)",
        "  position[0]  number",
        "  velocity[0]  number",
        "  name[0]  string",
        "  data[0]  number",
    ] {
        assert!(out.contains(needle), "missing {needle:?} in\n{out}");
    }
    // 20 Hz: the median interval between state messages is 50 ms ± the jitter.
    let rate_line = out
        .lines()
        .find(|l| l.starts_with("/joint_states"))
        .unwrap();
    let hz: f64 = rate_line
        .split("rate ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((hz - 20.0).abs() < 1.5, "{rate_line}");
}

#[test]
fn a_logged_system_trains_and_is_scored_but_is_never_planned_on() {
    let dir = tmp();
    let (log, _) = pendulum_log(dir.path(), "json", false);
    let spec = write_spec(dir.path(), "spec.toml", SPEC);
    let t = dir.path().join("t");
    ok(&["import-mcap", s(&log), "--spec", s(&spec), "--out", s(&t)]);
    let tp = t.with_extension("parquet");
    let model = dir.path().join("m");
    ok(&[
        "train",
        "--model",
        "arlin",
        "--trace",
        s(&tp),
        "--out",
        s(&model),
    ]);
    let eval = dir.path().join("eval");
    ok(&[
        "eval",
        "--models",
        "arlin",
        "--train",
        s(&tp),
        "--out",
        s(&eval),
        "--folds",
        "3",
        "--starts",
        "5",
    ]);
    let metrics = eval.join("metrics.parquet");
    assert!(metrics.exists());
    for (args, needle) in [
        (
            vec![
                "loop",
                "--system",
                "log:pendulum_log",
                "--model",
                "arlin",
                "--out",
                "x",
            ],
            "logged system",
        ),
        (vec!["replay", s(&tp)], "no simulator"),
        (
            vec![
                "record",
                "--system",
                "log:pendulum_log",
                "--policy",
                "rs:10",
                "--model",
                s(&model),
                "--out",
                "x",
            ],
            "logged system",
        ),
        (
            vec!["optimum", "--system", "log:pendulum_log"],
            "logged system",
        ),
    ] {
        fails_with(&args, needle);
    }
}

/// The pendulum spec with the contact flag as a binary observable and the zone as a
/// categorical one, under a name of its own (the tests share one process, and one name means
/// one system).
fn contact_spec() -> String {
    format!(
        "{}[[observation]]\nname = \"contact\"\nkind = \"binary\"\ntopic = \"/contact\"\nfield = \"data\"\n\
         [[observation]]\nname = \"zone\"\nkind = \"categorical\"\nclasses = 3\ntopic = \"/zone\"\nfield = \"data\"\n",
        SPEC.replace("name = \"pendulum_log\"", "name = \"pendulum_contact\"")
    )
}

#[test]
fn a_binary_observable_gets_a_bernoulli_head_and_is_scored_on_its_mass() {
    let dir = tmp();
    let log = dir.path().join("contact.mcap");
    let truth = dir.path().join("contact.truth.json");
    python(
        "write_pendulum_log.py",
        &[
            "json",
            s(&log),
            s(&truth),
            "--contact",
            "--episodes",
            "6",
            "--steps",
            "100",
        ],
    );
    let spec = write_spec(dir.path(), "spec.toml", &contact_spec());
    let t = dir.path().join("t");
    ok(&["import-mcap", s(&log), "--spec", s(&spec), "--out", s(&t)]);
    let tp = t.with_extension("parquet");
    // The flag arrives as the writer's booleans, 0/1 on every tick.
    let want: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    let imported = trace::read_trace(&tp, ReadMode::Strict).unwrap();
    for (e, w) in imported
        .episodes
        .iter()
        .zip(want["episodes"].as_array().unwrap())
    {
        let obs: Vec<Vec<f64>> = serde_json::from_value(w["observations"].clone()).unwrap();
        assert_eq!(e.observations, obs);
    }
    let eval = dir.path().join("eval");
    ok(&[
        "eval",
        "--models",
        "darmdn:10,darnn",
        "--train",
        s(&tp),
        "--out",
        s(&eval),
        "--folds",
        "3",
        "--starts",
        "20",
        "--futures",
        "10",
    ]);
    // Read back by polars and the Python `mcap` reader, one discrete observable at a time.
    let read_back = |dim: &str| -> serde_json::Value {
        serde_json::from_str(&python(
            "check_discrete.py",
            &[
                s(&eval.join("metrics.parquet")),
                s(&eval.join("futures.mcap")),
                dim,
                "theta",
            ],
        ))
        .unwrap()
    };
    let v = read_back("contact");
    for model in ["darmdn:10", "darnn"] {
        let m = &v["models"][model];
        // The flag is a function of the state: the Bernoulli head beats the class frequencies
        // (LR > 1 on the probability mass) and its mean tracks the flag.
        let (lr, or, r2) = (
            m["lr"].as_f64().unwrap(),
            m["or"].as_f64().unwrap(),
            m["r2"].as_f64().unwrap(),
        );
        assert!(lr > 1.4, "{model}: LR {lr}");
        assert!(or < 0.02, "{model}: OR {or}");
        assert!(r2 > 0.7, "{model}: R2 {r2}");
        // KS of the flag: null, with the reason, one-step and L-step alike.
        assert!(m["ks_rows"].as_u64().unwrap() > 0, "{m}");
        assert_eq!(m["ks_non_null"], 0, "{m}");
        assert_eq!(
            m["ks_notes"],
            serde_json::json!([mbrl::metrics::KS_UNDEFINED]),
            "{m}"
        );
        // The angle's and the aggregate KS stay defined.
        assert!(m["angle_ks_non_null"].as_u64().unwrap() > 0, "{m}");
        assert!(m["all_ks_non_null"].as_u64().unwrap() > 0, "{m}");
    }
    // Sampled futures draw class codes, and a logged system's angles come back wrapped.
    assert_eq!(v["future_values"], serde_json::json!([0.0, 1.0]), "{v}");
    // The zone, categorical(3), through its softmax head: the same checks, three codes.
    let zone = read_back("zone");
    for model in ["darmdn:10", "darnn"] {
        let m = &zone["models"][model];
        let (lr, r2) = (m["lr"].as_f64().unwrap(), m["r2"].as_f64().unwrap());
        assert!(lr > 1.8, "{model}: zone LR {lr}");
        assert!(r2 > 0.8, "{model}: zone R2 {r2}");
        assert_eq!(m["ks_non_null"], 0, "{m}");
    }
    assert_eq!(
        zone["future_values"],
        serde_json::json!([0.0, 1.0, 2.0]),
        "{zone}"
    );
    let range: Vec<f64> = serde_json::from_value(v["angle_range"].clone()).unwrap();
    assert!(
        range[0] >= -std::f64::consts::PI && range[1] < std::f64::consts::PI,
        "{range:?}"
    );
    // The families without class heads refuse the flag by name.
    for model in ["dmdn:10", "arlin", "gp"] {
        fails_with(
            &[
                "train",
                "--model",
                model,
                "--trace",
                s(&tp),
                "--out",
                s(&dir.path().join("refused")),
            ],
            "the binary observable 'contact'",
        );
    }
    // A "binary" field that holds a real value is refused at import, naming it.
    let wrong = write_spec(
        dir.path(),
        "wrong.toml",
        &contact_spec().replace(
            "topic = \"/contact\"\nfield = \"data\"",
            "topic = \"/joint_states\"\nfield = \"velocity[0]\"",
        ),
    );
    fails_with(
        &[
            "import-mcap",
            s(&log),
            "--spec",
            s(&wrong),
            "--out",
            s(&dir.path().join("wrong")),
        ],
        "observation 'contact' is binary (codes 0..1)",
    );
}

#[test]
fn bad_logs_and_specs_get_one_line_naming_the_file() {
    let dir = tmp();
    let (log, _) = pendulum_log(dir.path(), "json", false);
    let out = dir.path().join("o");
    let import = |spec: &Path| {
        vec![
            "import-mcap".to_string(),
            s(&log).into(),
            "--spec".into(),
            s(spec).into(),
            "--out".into(),
            s(&out).into(),
        ]
    };
    for (name, text, needle) in [
        (
            "field.toml",
            SPEC.replace("velocity[0]", "velocity[3]"),
            "index 3 is out of range (length 1)",
        ),
        (
            "typo.toml",
            SPEC.replace("velocity[0]", "speed[0]"),
            "no field 'speed'",
        ),
        (
            "silent.toml",
            SPEC.replace("topic = \"/effort_command\"", "topic = \"/diagnostics\""),
            "topic '/diagnostics' never speaks",
        ),
        (
            "absent.toml",
            SPEC.replace("/effort_command", "/cmd_vel"),
            "topic '/cmd_vel' is not in the log",
        ),
        (
            "kind.toml",
            SPEC.replace("kind = \"angle\"", "kind = \"complex\""),
            "unknown kind 'complex'",
        ),
        (
            "expr.toml",
            SPEC.replace("theta_dot*theta_dot", "omega*omega"),
            "uses 'omega'",
        ),
        ("key.toml", format!("{SPEC}\nrate = 3\n"), "unknown field"),
        (
            "dt.toml",
            SPEC.replace("dt = 0.05", "dt = 0.0"),
            "dt must be a positive",
        ),
        // A grid far finer than the log: every tick after the first has no message.
        (
            "grid.toml",
            SPEC.replace("dt = 0.05", "dt = 0.001"),
            "no complete step could be aligned",
        ),
    ] {
        let spec = write_spec(dir.path(), name, &text);
        let args = import(&spec);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let err = fails_with(&args, needle);
        let file = if ["kind.toml", "expr.toml", "key.toml", "dt.toml"].contains(&name) {
            s(&spec)
        } else {
            s(&log)
        };
        assert!(err.contains(file), "{name}: {err}");
        assert!(
            !out.with_extension("parquet").exists(),
            "{name}: nothing is written"
        );
    }
    // A log whose messages are not in a supported encoding, or do not match their encoding.
    let bad = dir.path().join("bad.mcap");
    python(
        "write_pendulum_log.py",
        &["cbor-topic", s(&bad), s(&dir.path().join("x.json"))],
    );
    let spec = write_spec(dir.path(), "ok.toml", SPEC);
    fails_with(
        &["import-mcap", s(&bad), "--spec", s(&spec), "--out", s(&out)],
        "message encoding 'cbor' is not supported",
    );
    let broken = dir.path().join("broken.mcap");
    python(
        "write_pendulum_log.py",
        &["not-json", s(&broken), s(&dir.path().join("y.json"))],
    );
    fails_with(
        &[
            "import-mcap",
            s(&broken),
            "--spec",
            s(&spec),
            "--out",
            s(&out),
        ],
        "not JSON",
    );
    for (variant, needle) in [
        ("bad-cdr", "not a CDR sensor_msgs/msg/JointState message"),
        ("bad-protobuf", "is no FileDescriptorSet"),
    ] {
        let bad = dir.path().join(format!("{variant}.mcap"));
        python(
            "write_pendulum_log.py",
            &[variant, s(&bad), s(&dir.path().join("z.json"))],
        );
        let err = fails_with(
            &["import-mcap", s(&bad), "--spec", s(&spec), "--out", s(&out)],
            needle,
        );
        assert!(err.contains("topic '/joint_states'"), "{err}");
    }
    fails_with(&["inspect-mcap", s(&spec)], "not an MCAP file");
}

/// The log spec of the swinging pendulum (`write_pendulum_log.py --swing`): its motor
/// reaches ±6 N·m. Its own name: one process (this test binary) knows one spec per name.
fn swing_spec(dir: &Path) -> PathBuf {
    let text = SPEC
        .replace("low = -2.0\nhigh = 2.0", "low = -6.0\nhigh = 6.0")
        .replace("name = \"pendulum_log\"", "name = \"swinging_pendulum\"");
    assert!(text.contains("swinging_pendulum") && text.contains("low = -6.0"));
    write_spec(dir, "swing.toml", &text)
}

/// Writes the swinging pendulum's log, its joint continuous (`unwrapped`) or wrapped by an
/// absolute encoder; returns (log, truth).
fn swing_log(
    dir: &Path,
    encoding: &str,
    unwrapped: bool,
    sizes: &[&str],
) -> (PathBuf, serde_json::Value) {
    let tag = if unwrapped { "continuous" } else { "wrapped" };
    let log = dir.join(format!("swing_{encoding}_{tag}.mcap"));
    let truth = dir.join(format!("swing_{encoding}_{tag}.truth.json"));
    let mut args = vec![encoding, s(&log), s(&truth), "--swing"];
    if unwrapped {
        args.push("--unwrapped");
    }
    args.extend(sizes);
    python("write_pendulum_log.py", &args);
    let truth = serde_json::from_str(&std::fs::read_to_string(&truth).unwrap()).unwrap();
    (log, truth)
}

fn logged_observations(truth: &serde_json::Value) -> Vec<Vec<Vec<f64>>> {
    truth["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| serde_json::from_value(e["observations"].clone()).unwrap())
        .collect()
}

#[test]
fn a_continuous_joint_that_counts_turns_imports_wrapped_in_all_three_encodings() {
    use std::f64::consts::{PI, TAU};
    let dir = tmp();
    let spec = swing_spec(dir.path());
    let sizes = ["--episodes", "6", "--steps", "100"];
    // The same motion logged by an absolute encoder, wrapped by the writer (Python's %).
    let (wrapped_log, _) = swing_log(dir.path(), "json", false, &sizes);
    let wrapped_out = dir.path().join("wrapped");
    ok(&[
        "import-mcap",
        s(&wrapped_log),
        "--spec",
        s(&spec),
        "--out",
        s(&wrapped_out),
    ]);
    let reference =
        trace::read_trace(&wrapped_out.with_extension("parquet"), ReadMode::Strict).unwrap();
    assert!(!reference.meta.extra.contains_key("wrapped_angles"));
    let mut hashes = vec![];
    for encoding in ["ros2", "protobuf", "json"] {
        let (log, truth) = swing_log(dir.path(), encoding, true, &sizes);
        let logged = logged_observations(&truth);
        let positions: Vec<f64> = logged.iter().flatten().map(|o| o[0]).collect();
        let beyond = positions.iter().filter(|p| p.abs() > 3.0 * PI).count();
        assert!(
            beyond > 50,
            "{encoding}: the joint must turn past ±3π ({beyond} values)"
        );
        // inspect-mcap, given the spec, says where a declared angle leaves [−π, π).
        let listing = ok(&["inspect-mcap", s(&log), "--spec", s(&spec)]);
        let line = listing
            .lines()
            .find(|l| {
                l.trim_start()
                    .starts_with("theta = /joint_states position[0]")
            })
            .unwrap_or_else(|| panic!("{encoding}: no angle line in\n{listing}"));
        assert!(line.contains("LEAVES [−π, π)"), "{line}");
        let out = dir.path().join(format!("continuous_{encoding}"));
        let (success, _, stderr) =
            common::run(&["import-mcap", s(&log), "--spec", s(&spec), "--out", s(&out)]);
        assert!(success, "{stderr}");
        assert!(
            stderr.contains("angle 'theta'") && stderr.contains("were wrapped"),
            "{stderr}"
        );
        let t = trace::read_trace(&out.with_extension("mcap"), ReadMode::Strict).unwrap();
        assert!(t.meta.extra["wrapped_angles"].contains("angle 'theta'"));
        assert_eq!(t.episodes.len(), logged.len());
        for ((e, want), same) in t.episodes.iter().zip(&logged).zip(&reference.episodes) {
            assert_eq!(e.observations.len(), want.len());
            for (row, w) in want.iter().enumerate() {
                let (o, state) = (&e.observations[row], &e.states[row]);
                // Wrapped into [−π, π), equal to what the writer logged modulo 2π …
                assert!((-PI..PI).contains(&o[0]), "{encoding}: {}", o[0]);
                let turns = (w[0] - o[0]) / TAU;
                assert!(
                    (turns - turns.round()).abs() < 1e-12,
                    "{encoding} episode {} row {row}: {} vs logged {}",
                    e.index,
                    o[0],
                    w[0]
                );
                // … the logged value kept, bit for bit, in the state columns …
                assert_eq!(state[0].to_bits(), w[0].to_bits());
                assert_eq!(o[1].to_bits(), w[1].to_bits());
                // … and the same as the encoder's wrapped log of the same motion.
                let r = &same.observations[row];
                let gap = (o[0] - r[0]).abs();
                assert!(
                    gap < 1e-12 || (TAU - gap).abs() < 1e-12,
                    "{} vs {}",
                    o[0],
                    r[0]
                );
            }
            // The reward expression reads the wrapped angle.
            for (r, want) in e.rewards.iter().zip(&same.rewards) {
                assert!((r - want).abs() < 1e-9, "{r} vs {want}");
            }
        }
        // Read back by the Python clients: the MCAP and its Parquet mirror agree value for
        // value, and polars sees the wrapped angle beside the logged turns.
        let mirror: serde_json::Value = serde_json::from_str(&python(
            "compare_parquet_mcap.py",
            &[
                s(&out.with_extension("mcap")),
                s(&out.with_extension("parquet")),
            ],
        ))
        .unwrap();
        assert_eq!(mirror["rows"], t.total_rows() as u64, "{mirror}");
        let ranges: serde_json::Value = serde_json::from_str(&python(
            "column_ranges.py",
            &[s(&out.with_extension("parquet")), "theta", "state_theta"],
        ))
        .unwrap();
        let range = |c: &str, k: usize| ranges[c][k].as_f64().unwrap();
        assert!(
            range("theta", 0) >= -PI && range("theta", 1) < PI,
            "{ranges}"
        );
        let logged_min = positions.iter().copied().fold(f64::INFINITY, f64::min);
        let logged_max = positions.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(
            (range("state_theta", 0), range("state_theta", 1)),
            (logged_min, logged_max)
        );
        hashes.push(t.content_hash());
    }
    assert!(hashes.iter().all(|h| *h == hashes[0]), "{hashes:?}");
    // The wrapped log leaves nothing to report.
    let listing = ok(&["inspect-mcap", s(&wrapped_log), "--spec", s(&spec)]);
    assert!(listing.contains("inside [−π, π)"), "{listing}");
}

/// Per (dimension, metric) of one model's `valid` rows: the fold mean and its 90 % CI,
/// computed by polars (`fold_cells.py`).
fn fold_cells(metrics: &Path, model: &str) -> serde_json::Value {
    serde_json::from_str(&python("fold_cells.py", &[s(metrics), model, "valid"])).unwrap()
}

#[test]
fn darmdn_scores_a_continuous_joint_log_as_it_scores_the_same_motion_logged_wrapped() {
    let dir = tmp();
    let spec = swing_spec(dir.path());
    let sizes = ["--episodes", "12", "--steps", "100"];
    let mut cells = vec![];
    for unwrapped in [false, true] {
        let (log, _) = swing_log(dir.path(), "json", unwrapped, &sizes);
        let t = dir.path().join(format!("t_{unwrapped}"));
        ok(&["import-mcap", s(&log), "--spec", s(&spec), "--out", s(&t)]);
        let eval = dir.path().join(format!("eval_{unwrapped}"));
        ok(&[
            "eval",
            "--models",
            "darmdn:10",
            "--train",
            s(&t.with_extension("parquet")),
            "--out",
            s(&eval),
            "--folds",
            "3",
            "--starts",
            "20",
        ]);
        cells.push(fold_cells(&eval.join("metrics.parquet"), "darmdn:10"));
    }
    let (wrapped, continuous) = (&cells[0], &cells[1]);
    for cell in ["all/lr", "theta_dot/r2", "theta_dot/lr", "theta/r2_circ"] {
        let (w, c) = (&wrapped[cell], &continuous[cell]);
        let (wm, ci, cm) = (
            w["mean"].as_f64().unwrap(),
            w["ci90"].as_f64().unwrap(),
            c["mean"].as_f64().unwrap(),
        );
        assert!(
            (cm - wm).abs() <= ci.max(1e-9),
            "{cell}: continuous {cm} outside wrapped {wm} ± {ci}"
        );
    }
    // And the model is good on held-out episodes, as on the wrapped log.
    let theta_dot = continuous["theta_dot/r2"]["mean"].as_f64().unwrap();
    let lr = continuous["all/lr"]["mean"].as_f64().unwrap();
    assert!(theta_dot >= 0.98 && lr >= 50.0, "θ̇ R2 {theta_dot}, LR {lr}");
    // The circular rows exist for the angle only.
    assert!(continuous.get("theta_dot/r2_circ").is_none());
    assert!(continuous["theta/r2_circ_L"]["mean"].as_f64().is_some());
}
