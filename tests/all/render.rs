//! Rerun recordings, each read back by the `rerun` CLI of the same version as the SDK.

use crate::common;

use common::{fails_with, ok, rerun_cli, s, tmp};

#[test]
fn a_trace_recording_holds_the_links_and_the_signals() {
    let dir = tmp();
    let trace = dir.path().join("t");
    ok(&[
        "record",
        "--system",
        "acrobot_sincos",
        "--episodes",
        "2",
        "--steps",
        "30",
        "--out",
        s(&trace),
    ]);
    let rrd = dir.path().join("out/trace.rrd");
    let msg = ok(&[
        "render",
        "trace",
        s(&trace.with_extension("mcap")),
        "--out",
        s(&rrd),
    ]);
    assert!(msg.contains("62 steps") && msg.contains("rerun "), "{msg}");
    rerun_cli(&["rrd", "verify", s(&rrd)]);
    let printed = rerun_cli(&["rrd", "print", s(&rrd)]);
    for path in [
        "/acrobot_sincos/links",
        "/action/torque",
        "/observation/cos_theta_1",
        "/observation/theta_dot_2",
        "/action",
        "/reward",
        "/episode",
    ] {
        assert!(
            printed.contains(path),
            "{path} missing from:\n{}",
            &printed[..printed.len().min(3000)]
        );
    }
}

/// What rerun's own reader finds in a recording (`tests/python/read_rrd.py`): per entity its
/// timelines, rows, components, and each scalar series sorted by time.
fn read_rrd(rrd: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&common::python("read_rrd.py", &[s(rrd)])).unwrap()
}

/// The series `entity` holds on `timeline`, as (time, value) pairs.
fn series(read: &serde_json::Value, entity: &str, timeline: &str) -> Vec<(i64, f64)> {
    read[entity]["series"][timeline]
        .as_array()
        .unwrap_or_else(|| panic!("{entity} has no {timeline} series: {}", read[entity]))
        .iter()
        .map(|tv| (tv[0].as_i64().unwrap(), tv[1].as_f64().unwrap()))
        .collect()
}

/// Every value a trace recording shows is the trace's, at its row, as rerun reads it back:
/// observations, applied actions (a discrete action's input value, a box's values), rewards
/// and episode indices, on the `step` timeline only (no wall-clock timeline, so the same
/// trace gives the same recording content), and one sketch per row.
#[test]
fn a_trace_recording_holds_the_trace_values_row_by_row() {
    let dir = tmp();
    for (system, steps) in [("pendulum", "20"), ("acrobot", "15")] {
        let trace = dir.path().join(system);
        ok(&[
            "record",
            "--system",
            system,
            "--episodes",
            "2",
            "--steps",
            steps,
            "--out",
            s(&trace),
        ]);
        let rrd = dir.path().join(format!("{system}.rrd"));
        ok(&[
            "render",
            "trace",
            s(&trace.with_extension("parquet")),
            "--out",
            s(&rrd),
        ]);
        let read = read_rrd(&rrd);
        let t = mbrl::read_trace(&trace.with_extension("parquet"), mbrl::ReadMode::Strict).unwrap();
        let spec = t.system().spec().clone();
        let (mut observations, mut episodes, mut actions, mut rewards) = (
            vec![vec![]; spec.observation_dim()],
            vec![],
            vec![vec![]; spec.action.dim()],
            vec![],
        );
        let mut row = 0i64;
        for e in &t.episodes {
            for (i, obs) in e.observations.iter().enumerate() {
                for (j, v) in obs.iter().enumerate() {
                    observations[j].push((row, *v));
                }
                episodes.push((row, f64::from(e.index)));
                if let (Some(a), Some(r)) = (e.actions.get(i), e.rewards.get(i)) {
                    for (j, v) in spec.action.applied(a).into_iter().enumerate() {
                        actions[j].push((row, v));
                    }
                    rewards.push((row, *r));
                }
                row += 1;
            }
        }
        for (name, expected) in spec.observation_names().iter().zip(&observations) {
            let entity = format!("/observation/{name}");
            assert_eq!(
                &series(&read, &entity, "step"),
                expected,
                "{system} {entity}"
            );
        }
        for (name, expected) in spec.action.names().iter().zip(&actions) {
            let entity = format!("/action/{name}");
            assert_eq!(
                &series(&read, &entity, "step"),
                expected,
                "{system} {entity}"
            );
        }
        assert_eq!(series(&read, "/reward", "step"), rewards, "{system}");
        assert_eq!(series(&read, "/episode", "step"), episodes, "{system}");
        let links = &read[format!("/{system}/links").as_str()];
        assert_eq!(
            links["rows"].as_i64(),
            Some(row),
            "{system}: one sketch per row"
        );
        for (entity, e) in read.as_object().unwrap() {
            assert_eq!(
                e["timelines"],
                serde_json::json!(["step"]),
                "{system} {entity}"
            );
        }
    }
}

#[test]
fn futures_and_loop_curves_render_too() {
    let dir = tmp();
    let csv = common::reference_csv("acrobot", "random");
    let train = dir.path().join("train");
    ok(&["import", s(&csv), "--system", "acrobot", "--out", s(&train)]);
    let report = dir.path().join("report");
    ok(&[
        "eval",
        "--models",
        "arlin",
        "--train",
        s(&train.with_extension("parquet")),
        "--out",
        s(&report),
        "--folds",
        "2",
        "--starts",
        "3",
        "--futures",
        "4",
    ]);
    let rrd = dir.path().join("futures.rrd");
    let msg = ok(&[
        "render",
        "trace",
        s(&report.join("futures.mcap")),
        "--out",
        s(&rrd),
        "--episodes",
        "5",
    ]);
    assert!(msg.contains("55 steps"), "5 futures of 10 steps: {msg}");
    rerun_cli(&["rrd", "verify", s(&rrd)]);

    // The paper's figure from the futures eval logged, at a start it logged.
    let (_, logged) = mbrl::trace::futures_io::read(&report.join("futures.mcap")).unwrap();
    let f = logged.iter().find(|f| f.split == "valid").unwrap();
    let (ep, st) = (f.start_episode.to_string(), f.start_step.to_string());
    let fig = dir.path().join("figure.rrd");
    let t = train.with_extension("parquet");
    let msg = ok(&[
        "render",
        "futures",
        "--trace",
        s(&t),
        "--futures",
        s(&report.join("futures.mcap")),
        "--models",
        "arlin",
        "--episode",
        &ep,
        "--start",
        &st,
        "--split",
        "valid",
        "--out",
        s(&fig),
    ]);
    assert!(msg.contains("4 futures"), "{msg}");
    rerun_cli(&["rrd", "verify", s(&fig)]);
    let printed = rerun_cli(&["rrd", "print", s(&fig)]);
    for path in [
        "/futures/arlin/theta_1/past",
        "/futures/arlin/theta_1/truth",
        "/futures/arlin/theta_dot_2/future_3",
        "/futures/arlin/theta_2/histogram",
    ] {
        assert!(printed.contains(path), "{path} missing");
    }
    // The figure's lines are the trace's episode (past up to the start, truth from it) and
    // the logged futures, each at its own steps.
    let read = read_rrd(&fig);
    let trace = mbrl::read_trace(&t, mbrl::ReadMode::Strict).unwrap();
    let episode = trace
        .episodes
        .iter()
        .find(|e| e.index == f.start_episode)
        .unwrap();
    let start = f.start_step as usize;
    let column = |rows: &[Vec<f64>], from: usize, j: usize| -> Vec<(i64, f64)> {
        rows.iter()
            .enumerate()
            .map(|(i, o)| ((from + i) as i64, o[j]))
            .collect()
    };
    let base = "/futures/arlin/theta_dot_2";
    assert_eq!(
        series(&read, &format!("{base}/past"), "step"),
        column(&episode.observations[..=start], 0, 3)
    );
    assert_eq!(
        series(&read, &format!("{base}/truth"), "step"),
        column(&episode.observations[start..], start, 3)
    );
    let drawn: Vec<_> = logged
        .iter()
        .filter(|g| {
            g.model == "arlin"
                && g.split == "valid"
                && g.start_episode == f.start_episode
                && g.start_step == f.start_step
        })
        .collect();
    assert_eq!(drawn.len(), 4);
    for (k, g) in drawn.iter().enumerate() {
        assert_eq!(
            series(&read, &format!("{base}/future_{k}"), "step"),
            column(&g.observations, start, 3),
            "future {k}"
        );
    }
    let logged_steps: Vec<u32> = logged
        .iter()
        .filter(|g| g.start_episode == f.start_episode)
        .map(|g| g.start_step)
        .collect();
    let other = (0..)
        .find(|x| !logged_steps.contains(x))
        .unwrap()
        .to_string();
    let other = other.as_str();
    let futures_file = report.join("futures.mcap");
    let base = |start: &str| -> Vec<String> {
        [
            "render",
            "futures",
            "--trace",
            s(&t),
            "--futures",
            s(&futures_file),
            "--models",
            "arlin",
            "--episode",
            &ep,
            "--start",
            start,
            "--out",
            s(&fig),
        ]
        .iter()
        .map(|x| x.to_string())
        .collect()
    };
    let args = base(other);
    fails_with(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "no futures of arlin",
    );
    // With a saved model, futures that eval did not log are simulated, logged and drawn.
    let model = dir.path().join("arlin_model");
    ok(&[
        "train",
        "--model",
        "arlin",
        "--trace",
        s(&t),
        "--out",
        s(&model),
    ]);
    let sim = dir.path().join("simulated.rrd");
    let msg = ok(&[
        "render",
        "futures",
        "--trace",
        s(&t),
        "--models",
        "arlin",
        "--model-files",
        s(&model),
        "--episode",
        &ep,
        "--start",
        other,
        "--count",
        "30",
        "--horizon",
        "8",
        "--out",
        s(&sim),
    ]);
    assert!(msg.contains("30 futures"), "{msg}");
    rerun_cli(&["rrd", "verify", s(&sim)]);
    let logged_now: serde_json::Value = serde_json::from_str(&common::python(
        "check_mcap.py",
        &[
            s(&dir.path().join("simulated.futures.mcap")),
            &common::schemas_dir(),
        ],
    ))
    .unwrap();
    assert_eq!(logged_now["topics"]["/acrobot/future"], 30, "{logged_now}");
    let args = base("900");
    fails_with(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "beyond episode",
    );

    // The calibration (KS debugging) plot from the CDF values eval stored.
    let cal: serde_json::Value = serde_json::from_str(&common::python(
        "check_calibration.py",
        &[s(&report.join("calibration.parquet"))],
    ))
    .unwrap();
    assert_eq!(cal["rows"], 2 * 4 * (2500 + 2500), "{cal}");
    assert!(
        cal["all_sorted"].as_bool().unwrap() && cal["in_unit_interval"].as_bool().unwrap(),
        "{cal}"
    );
    let cal_rrd = dir.path().join("calibration.rrd");
    let msg = ok(&["render", "calibration", s(&report), "--out", s(&cal_rrd)]);
    assert!(msg.contains("4 plots"), "{msg}");
    rerun_cli(&["rrd", "verify", s(&cal_rrd)]);
    let printed = rerun_cli(&["rrd", "print", s(&cal_rrd)]);
    for path in [
        "/calibration/arlin/theta_1/points",
        "/calibration/arlin/theta_dot_2/diagonal",
    ] {
        assert!(printed.contains(path), "{path} missing");
    }
    fails_with(
        &[
            "render",
            "calibration",
            s(&report),
            "--split",
            "test",
            "--out",
            s(&cal_rrd),
        ],
        "no calibration data",
    );

    let run = dir.path().join("run");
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
        "20",
        "--seeds",
        "0..2",
        "--out",
        s(&run),
    ]);
    let curves = dir.path().join("curves.rrd");
    ok(&["render", "loop", s(&run), "--out", s(&curves)]);
    rerun_cli(&["rrd", "verify", s(&curves)]);
    let printed = rerun_cli(&["rrd", "print", s(&curves)]);
    for path in [
        "/curves/run_arlin_acrobot/seed_0",
        "/curves/run_arlin_acrobot/seed_1",
        "/curves/run_arlin_acrobot/mean",
        "/curves/reference/mar_opt",
    ] {
        assert!(printed.contains(path), "{path} missing");
    }
    // Each seed's curve is its epochs' mean rewards, on the `epoch` timeline.
    let read = read_rrd(&curves);
    for seed in 0..2u64 {
        let rows =
            mbrl::mbrl_loop::read_epoch_rows(&run.join(format!("seed_{seed}/epochs.parquet")))
                .unwrap();
        let expected: Vec<(i64, f64)> = rows
            .iter()
            .map(|r| (r.epoch as i64, r.mean_reward))
            .collect();
        assert_eq!(
            series(
                &read,
                &format!("/curves/run_arlin_acrobot/seed_{seed}"),
                "epoch"
            ),
            expected
        );
    }
    let mar_opt = series(&read, "/curves/reference/mar_opt", "epoch");
    assert_eq!(mar_opt.len(), 3);
    // The authors' MAR_opt of Acrobot, 2.08404 as the paper rounds it.
    assert!(
        mar_opt.iter().all(|&(_, v)| (v - 2.08404).abs() < 5e-6),
        "{mar_opt:?}"
    );
    fails_with(
        &[
            "render",
            "loop",
            s(&dir.path().join("nothing")),
            "--out",
            s(&curves),
        ],
        "not a loop run folder",
    );
    fails_with(
        &[
            "render",
            "trace",
            s(&dir.path().join("nothing.mcap")),
            "--out",
            s(&curves),
        ],
        "no such trace",
    );
}

/// A saved RealNVP and a saved GP render simulated futures like the mixture families.
#[test]
fn gp_and_realnvp_futures_render_from_saved_models() {
    let dir = tmp();
    let t = dir.path().join("random");
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--policy",
        "random",
        "--episodes",
        "2",
        "--steps",
        "120",
        "--seed",
        "3",
        "--out",
        s(&t),
    ]);
    let t = dir.path().join("random.parquet");
    for model in ["realnvp", "gp"] {
        let file = dir.path().join(model);
        ok(&[
            "train",
            "--model",
            model,
            "--set",
            "epochs=3",
            "--fit-attempts",
            "1",
            "--keep-unhealthy",
            "--trace",
            s(&t),
            "--out",
            s(&file),
        ]);
        let rrd = dir.path().join(format!("{model}.rrd"));
        let msg = ok(&[
            "render",
            "futures",
            "--trace",
            s(&t),
            "--models",
            model,
            "--model-files",
            s(&file),
            "--episode",
            "1",
            "--start",
            "20",
            "--count",
            "12",
            "--horizon",
            "8",
            "--out",
            s(&rrd),
        ]);
        assert!(msg.contains("12 futures"), "{model}: {msg}");
        rerun_cli(&["rrd", "verify", s(&rrd)]);
        let logged: serde_json::Value = serde_json::from_str(&common::python(
            "check_mcap.py",
            &[
                s(&dir.path().join(format!("{model}.futures.mcap"))),
                &common::schemas_dir(),
            ],
        ))
        .unwrap();
        assert_eq!(logged["topics"]["/acrobot/future"], 12, "{logged}");
    }
}
