//! Planners, the optimum on the true dynamics, the static data-set recipe and the MBRL loop.

use crate::common;

use std::path::Path;

use common::{fails_with, ok, python, s, tmp};
use mbrl::model::Dynamics;
use mbrl::planning::{Planner, PlannerSpec, TrueDynamics};
use mbrl::rollout::run_episode;
use mbrl::system;
use mbrl::trace::{self, ReadMode};
use rand_chacha::ChaCha8Rng;

#[test]
fn planners_on_the_true_dynamics_beat_random_by_far() {
    let sys = system::by_name("acrobot").unwrap();
    for planner in ["rs:100", "cem:500"] {
        let spec = PlannerSpec::parse(planner).unwrap();
        let o = mbrl::planning::optimum(sys, &spec, 2, 100, 3, None).unwrap();
        assert!(
            o.mean_reward > 1.0,
            "{planner}: mean reward {}",
            o.mean_reward
        );
    }
    let one = PlannerSpec::parse("rs:1").unwrap();
    let random = mbrl::planning::optimum(sys, &one, 2, 100, 3, None).unwrap();
    assert!(
        random.mean_reward < 0.6,
        "one random sequence is a random policy: {}",
        random.mean_reward
    );
    let dir = tmp();
    let episodes = dir.path().join("optimum");
    let out = ok(&[
        "optimum",
        "--system",
        "acrobot_sincos",
        "--planner",
        "rs:50",
        "--episodes",
        "3",
        "--steps",
        "60",
        "--out",
        s(&episodes),
    ]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert!(v["mean_reward"].as_f64().unwrap() > 0.25, "{v}");
    // The printed mean and CI are those polars computes from the episodes written.
    let parquet = episodes.with_extension("parquet");
    let want: serde_json::Value =
        serde_json::from_str(&python("optimum_ci.py", &[s(&parquet)])).unwrap();
    assert_eq!(want["episodes"], 3);
    for key in ["mean_reward", "ci90"] {
        let (got, want) = (v[key].as_f64().unwrap(), want[key].as_f64().unwrap());
        assert!(
            (got - want).abs() <= 1e-12 * want.abs().max(1.0),
            "{key}: {got} vs {want}"
        );
    }
    assert!(
        v["ci90"].as_f64().unwrap() > 0.0,
        "three different episodes: {v}"
    );
}

/// The true dynamics stepped one state at a time through `Simulator::step`: an independent
/// path to the batched `step_batch` that `TrueDynamics` uses.
struct StepByStep(&'static dyn system::Simulator);

impl Dynamics for StepByStep {
    fn observation_dim(&self) -> usize {
        self.0.observation_dim()
    }
    fn is_deterministic(&self) -> bool {
        true
    }
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> anyhow::Result<Vec<f64>> {
        let (d, da) = (self.observation_dim(), self.0.spec().action_dim());
        Ok(observations
            .chunks(d)
            .zip(actions.chunks(da))
            .flat_map(|(o, a)| {
                let next = self.0.step(&self.0.state_from_observation(o), a);
                self.0.observation_of(&next)
            })
            .collect())
    }
    fn sample(&self, o: &[f64], a: &[f64], _: &mut ChaCha8Rng) -> anyhow::Result<Vec<f64>> {
        self.predict_mean(o, a)
    }
}

#[test]
fn planning_with_a_model_that_is_the_true_dynamics_equals_planning_on_them() {
    let sys = system::simulator_by_name("acrobot").unwrap();
    let truth = TrueDynamics::new(sys);
    let independent = StepByStep(sys);
    let mut on_model = Planner::new(PlannerSpec::parse("rs:40").unwrap(), &independent, sys);
    let mut on_truth = Planner::new(PlannerSpec::parse("true-rs:40").unwrap(), &truth, sys);
    let a = run_episode(sys, &mut on_model, 9, 0, 0, 80).unwrap();
    let b = run_episode(sys, &mut on_truth, 9, 0, 0, 80).unwrap();
    assert_eq!(a.actions, b.actions);
    assert_eq!(a.observations, b.observations);
    // A planner beats random by far on Acrobot: the equality above is not two idle policies.
    assert!(a.mean_reward() > 0.5, "{}", a.mean_reward());
    // Through the CLI: the same seed gives the same trace content.
    let dir = tmp();
    for name in ["a", "b"] {
        ok(&[
            "record",
            "--system",
            "acrobot",
            "--policy",
            "true-rs:30",
            "--episodes",
            "2",
            "--steps",
            "40",
            "--seed",
            "2",
            "--out",
            s(&dir.path().join(name)),
        ]);
    }
    let ta = trace::read_trace(&dir.path().join("a.parquet"), ReadMode::Strict).unwrap();
    let tb = trace::read_trace(&dir.path().join("b.mcap"), ReadMode::Strict).unwrap();
    assert_eq!(ta.content_hash(), tb.content_hash());
    assert_eq!(ta.episodes[0].policy, "true-rs:30");
}

#[test]
fn random_dataset_recipe_records_seeded_train_and_test_files() {
    let dir = tmp();
    let out = dir.path().join("ran");
    let args = [
        "dataset",
        "random",
        "--system",
        "acrobot",
        "--seed",
        "3",
        "--out",
        s(&out),
        "--train-episodes",
        "2",
        "--test-episodes",
        "4",
        "--steps",
        "30",
    ];
    ok(&args);
    let train = trace::read_trace(&dir.path().join("ran_train.parquet"), ReadMode::Strict).unwrap();
    let test = trace::read_trace(&dir.path().join("ran_test.mcap"), ReadMode::Strict).unwrap();
    assert_eq!((train.episodes.len(), test.episodes.len()), (2, 4));
    assert!(test
        .episodes
        .iter()
        .all(|e| e.policy == "random" && e.steps() == 30));
    // Train and test are seeded apart: no test episode repeats a training one.
    for t in &test.episodes {
        assert!(train.episodes.iter().all(|e| e.actions != t.actions));
    }
    // The same seed gives the same files.
    let again = dir.path().join("again");
    let mut args2 = args;
    args2[7] = s(&again);
    ok(&args2);
    let test2 = trace::read_trace(&dir.path().join("again_test.mcap"), ReadMode::Strict).unwrap();
    assert_eq!(test.episodes, test2.episodes);
}

/// The authors' cos/sin "linear" data are their raw-angle linear trajectories in cos/sin form;
/// the recipe plans on the raw twin by default and records the same episodes observed as
/// cos/sin, which Python recomputes from the raw data set made with the same seed.
#[test]
fn sincos_linear_dataset_is_the_raw_recipe_observed_as_cos_sin() {
    let dir = tmp();
    let args = |system: &str, out: &Path| -> Vec<String> {
        [
            "dataset", "linear", "--system", system, "--seed", "3", "--out",
        ]
        .iter()
        .map(|a| a.to_string())
        .chain([out.display().to_string()])
        .chain(
            [
                "--random-steps",
                "80",
                "--train-episodes",
                "2",
                "--test-episodes",
                "1",
                "--steps",
                "50",
                "--planner",
                "rs:20",
            ]
            .iter()
            .map(|a| a.to_string()),
        )
        .collect()
    };
    let run = |system: &str, out: &Path, extra: &[&str]| {
        let mut a = args(system, out);
        a.extend(extra.iter().map(|e| e.to_string()));
        let refs: Vec<&str> = a.iter().map(String::as_str).collect();
        ok(&refs)
    };
    let (raw, sincos) = (dir.path().join("raw"), dir.path().join("sc"));
    run("acrobot", &raw, &[]);
    let said = run("acrobot_sincos", &sincos, &[]);
    assert!(said.contains("planned on acrobot"), "{said}");
    for split in ["train", "test"] {
        let report: serde_json::Value = serde_json::from_str(&python(
            "sincos_view.py",
            &[
                s(&dir.path().join(format!("raw_{split}.parquet"))),
                s(&dir.path().join(format!("sc_{split}.parquet"))),
            ],
        ))
        .unwrap();
        assert!(report["rows"].as_u64().unwrap() > 50, "{report}");
        assert!(
            report["observation_error"].as_f64().unwrap() < 1e-15,
            "{report}"
        );
        assert!(report["reward_error"].as_f64().unwrap() < 1e-12, "{report}");
        for (column, same) in report["identical"].as_object().unwrap() {
            assert_eq!(same, true, "{split}: {column} differs: {report}");
        }
        // The raw view kept beside it is the raw recipe's file, bit for bit.
        assert_eq!(
            trace::read_trace(
                &dir.path().join(format!("sc_acrobot_{split}.parquet")),
                ReadMode::Strict
            )
            .unwrap()
            .episodes,
            trace::read_trace(
                &dir.path().join(format!("raw_{split}.parquet")),
                ReadMode::Strict
            )
            .unwrap()
            .episodes
        );
    }
    let sc = trace::read_trace(&dir.path().join("sc_test.mcap"), ReadMode::Strict).unwrap();
    assert_eq!(sc.meta.system.name(), "acrobot_sincos");
    assert_eq!(sc.meta.extra["observed_from"], "acrobot");
    // Planning on the cos/sin observation itself is still possible, and gives other episodes.
    let own = dir.path().join("own");
    let said = run("acrobot_sincos", &own, &["--plan-on", "acrobot_sincos"]);
    assert!(!said.contains("planned on"), "{said}");
    assert!(!dir.path().join("own_acrobot_train.parquet").exists());
    let own = trace::read_trace(&dir.path().join("own_train.parquet"), ReadMode::Strict).unwrap();
    let twin = trace::read_trace(&dir.path().join("sc_train.parquet"), ReadMode::Strict).unwrap();
    assert_ne!(own.episodes[0].states, twin.episodes[0].states);
    // A twin with another state is refused by name, before anything is written.
    let mut a = args("acrobot_sincos", &dir.path().join("bad"));
    a.extend(["--plan-on".to_string(), "cartpole".to_string()]);
    let refs: Vec<&str> = a.iter().map(String::as_str).collect();
    fails_with(&refs, "--plan-on cartpole");
    assert!(!dir.path().join("bad_random.parquet").exists());
}

#[test]
fn linear_dataset_recipe_records_rs_with_arlin() {
    let dir = tmp();
    let out = dir.path().join("lin");
    ok(&[
        "dataset",
        "linear",
        "--system",
        "acrobot",
        "--seed",
        "1",
        "--out",
        s(&out),
        "--random-steps",
        "100",
        "--train-episodes",
        "2",
        "--test-episodes",
        "1",
        "--steps",
        "60",
        "--planner",
        "rs:20",
    ]);
    let train = trace::read_trace(&dir.path().join("lin_train.parquet"), ReadMode::Strict).unwrap();
    let test = trace::read_trace(&dir.path().join("lin_test.mcap"), ReadMode::Strict).unwrap();
    assert_eq!((train.episodes.len(), test.episodes.len()), (2, 1));
    assert_eq!(train.episodes[0].policy, "rs:20");
    assert!(dir.path().join("lin_arlin.json").exists());
    let replay = ok(&["replay", s(&dir.path().join("lin_train.parquet"))]);
    assert!(replay.contains("ok"), "{replay}");
    // The planner with a learned model is a recording policy too.
    ok(&[
        "record",
        "--system",
        "acrobot",
        "--policy",
        "cem:25",
        "--model",
        s(&dir.path().join("lin_arlin")),
        "--episodes",
        "1",
        "--steps",
        "20",
        "--out",
        s(&dir.path().join("cem")),
    ]);
    fails_with(
        &[
            "record",
            "--system",
            "acrobot",
            "--policy",
            "rs:20",
            "--out",
            s(&dir.path().join("x")),
        ],
        "--model",
    );
    fails_with(
        &[
            "record",
            "--system",
            "acrobot_sincos",
            "--policy",
            "rs:20",
            "--model",
            s(&dir.path().join("lin_arlin")),
            "--out",
            s(&dir.path().join("x")),
        ],
        "a model of acrobot",
    );
    fails_with(
        &[
            "record",
            "--system",
            "acrobot",
            "--policy",
            "mpc:3",
            "--out",
            s(&dir.path().join("x")),
        ],
        "unknown policy 'mpc:3'",
    );
}

/// A JSON file, parsed.
fn json_file(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The sidecar of the model seed 1 of `run` planned with at `epoch`.
fn epoch_sidecar(run: &Path, epoch: usize) -> serde_json::Value {
    json_file(&run.join(format!("seed_1/models/epoch_{epoch:03}.json")))
}

fn loop_args<'a>(out: &'a str, epochs: &'a str, seeds: &'a str) -> Vec<&'a str> {
    vec![
        "loop",
        "--system",
        "acrobot",
        "--model",
        "darmdn:10",
        "--set",
        "epochs=2",
        "--set",
        "width=20",
        "--planner",
        "rs:20",
        "--epochs",
        epochs,
        "--steps",
        "30",
        "--seeds",
        seeds,
        "--out",
        out,
        // Two-epoch fits on a few dozen steps: smoke fits, kept as they are.
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
    ]
}

#[test]
fn a_short_loop_runs_end_to_end_and_its_files_are_readable_by_python() {
    let dir = tmp();
    let run = dir.path().join("run");
    let mut args = loop_args(s(&run), "3", "0..2");
    args.push("--log-plans");
    let msg = ok(&args);
    assert!(
        msg.contains("seed 0: MAR") && msg.contains("seed 1: MAR"),
        "{msg}"
    );
    let epochs = run.join("epochs.parquet");
    let summary = python(
        "check_loop.py",
        &[
            s(&epochs),
            s(&run.join("seed_1/trace.mcap")),
            &common::schemas_dir(),
        ],
    );
    let v: serde_json::Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(v["rows"], 6);
    assert_eq!(v["epochs_per_seed"], serde_json::json!([3, 3]));
    assert_eq!(v["trace_episodes"], 3);
    assert!(v["epoch1_train_s_null"].as_bool().unwrap());
    // Every trained epoch logs its CPU time; together they are at most what the finished
    // child processes of this test binary used (the kernel's count, all tests included).
    assert!(v["epoch1_cpu_s_null"].as_bool().unwrap());
    let cpu: Vec<f64> = v["trained_cpu_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().expect("cpu_s of a trained epoch"))
        .collect();
    assert_eq!(cpu.len(), 4);
    assert!(cpu.iter().all(|&c| c > 0.0), "{cpu:?}");
    let children = {
        // SAFETY: getrusage fills the struct it is given.
        let mut u: libc::rusage = unsafe { std::mem::zeroed() };
        assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) }, 0);
        let t = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        t(u.ru_utime) + t(u.ru_stime)
    };
    assert!(cpu.iter().sum::<f64>() <= children, "{cpu:?} > {children}");
    assert!(run.join("seed_0/models/epoch_003.safetensors").exists());
    // --log-plans: the chosen sequence's predicted trajectory at every planned step.
    let plans = python(
        "check_mcap.py",
        &[
            s(&run.join("seed_0/plans_from_epoch_1.mcap")),
            &common::schemas_dir(),
        ],
    );
    let plans: serde_json::Value = serde_json::from_str(&plans).unwrap();
    assert_eq!(plans["topics"]["/acrobot/future"], 2 * 30, "{plans}");
    assert_eq!(plans["topics"]["futures_by_split"]["plan"], 60);
    let t = trace::read_trace(&run.join("seed_0/trace.parquet"), ReadMode::Strict).unwrap();
    assert_eq!(t.episodes[0].policy, "random");
    assert_eq!(t.episodes[2].policy, "rs:20");
    let report = ok(&[
        "report",
        "loop",
        s(&run),
        "--out",
        s(&dir.path().join("loop.md")),
    ]);
    assert!(
        report.contains("| acrobot | darmdn:10 | rs:20 | 2 | 3 |"),
        "{report}"
    );
    assert!(dir.path().join("loop.curves.parquet").exists());
    assert!(
        report.contains("![learning curves](loop.curves.svg)"),
        "{report}"
    );
    let fig: serde_json::Value = serde_json::from_str(&python(
        "check_svg.py",
        &[s(&dir.path().join("loop.curves.svg"))],
    ))
    .unwrap();
    // two reference lines + per run the mean and its running mean
    assert_eq!(fig["loop.curves.svg"]["polylines"], 4, "{fig}");
    // As a reader sees it: rendered to PNG at its width, nothing cut at an edge (the whole
    // title), and the legend off the curves.
    let seen: serde_json::Value = serde_json::from_str(&python(
        "check_figure_layout.py",
        &[
            s(&dir.path().join("loop.curves.svg")),
            s(&dir.path().join("loop.curves.png")),
        ],
    ))
    .unwrap();
    assert_eq!(seen["width"], 640.0, "{seen}");
    assert_eq!(seen["legend_entries"], 1, "{seen}");
    assert_eq!(seen["legend_over_plot"], serde_json::json!([]), "{seen}");
    assert_eq!(
        seen["ink_at_edges"],
        serde_json::json!({"right": 0, "left": 0, "bottom": 0}),
        "{seen}"
    );
    assert!(seen["title_lines"].as_u64().unwrap() >= 2, "{seen}");
    assert!(seen["title_ink"].as_u64().unwrap() > 1000, "{seen}");
}

fn episodes_in(trace_mcap: &Path) -> usize {
    trace::read_trace(trace_mcap, ReadMode::Strict)
        .map(|t| t.episodes.len())
        .unwrap_or(0)
}

/// Polls a running loop's trace every `poll_ms` until it holds `n` complete episodes.
fn wait_for_episodes(trace_mcap: &Path, n: usize, poll_ms: u64) {
    let started = std::time::Instant::now();
    while episodes_in(trace_mcap) < n {
        assert!(
            started.elapsed().as_secs() < 120,
            "the loop made no progress"
        );
        std::thread::sleep(std::time::Duration::from_millis(poll_ms));
    }
}

#[test]
fn a_killed_loop_resumes_without_losing_or_duplicating_an_episode() {
    let dir = tmp();
    let whole = dir.path().join("whole");
    ok(&loop_args(s(&whole), "5", "4"));
    let killed = dir.path().join("killed");
    let mut child = common::mbrl()
        .args(loop_args(s(&killed), "5", "4"))
        .spawn()
        .unwrap();
    let trace_mcap = killed.join("seed_4/trace.mcap");
    wait_for_episodes(&trace_mcap, 2, 50);
    child.kill().unwrap(); // SIGKILL, possibly in the middle of a write
    child.wait().unwrap();
    let before = episodes_in(&trace_mcap);
    assert!(before < 5, "killed too late to test resuming");
    // A run in progress can be reported: scored on the epochs it has, and marked as such.
    let report = || {
        ok(&[
            "report",
            "loop",
            s(&killed),
            "--out",
            s(&dir.path().join("p.md")),
        ])
    };
    let partial = report();
    // (The statistics may lag the trace by the episode the kill interrupted.)
    let shown = (before.saturating_sub(1)..=before).any(|e| {
        partial.contains(&format!("| {e} of 5 (unfinished) |"))
            && partial.contains(&format!("| 4 | {e} (stopped) |"))
    });
    assert!(shown, "{partial}");
    // The kernel dropped the killed process's lock on the seed.
    let seed_name = killed.join("seed_4/seed");
    assert_eq!(mbrl::output::Lock::holder(&seed_name), None);
    // A live process holding the seed: the report says it is running, and a second runner
    // stops before it touches anything.
    let held = mbrl::output::Lock::acquire(&seed_name).unwrap();
    let live = report();
    assert!(live.contains(" (running) |"), "{live}");
    fails_with(
        &["loop", "--resume", s(&killed)],
        &format!("(pid {}) is writing it", std::process::id()),
    );
    assert_eq!(episodes_in(&trace_mcap), before);
    drop(held);
    ok(&["loop", "--resume", s(&killed)]);
    assert_eq!(mbrl::output::Lock::holder(&seed_name), None);
    let a = trace::read_trace(&whole.join("seed_4/trace.parquet"), ReadMode::Strict).unwrap();
    let b = trace::read_trace(&killed.join("seed_4/trace.parquet"), ReadMode::Strict).unwrap();
    assert_eq!(b.episodes.len(), 5);
    assert_eq!(
        a.episodes, b.episodes,
        "a resumed run continues exactly like an uninterrupted one"
    );
    let rows = mbrl::mbrl_loop::read_epoch_rows(&killed.join("epochs.parquet")).unwrap();
    let epochs: Vec<usize> = rows.iter().map(|r| r.epoch).collect();
    assert_eq!(epochs, vec![1, 2, 3, 4, 5]);
}

#[test]
fn bad_loop_requests_are_clear_errors() {
    let dir = tmp();
    let run = dir.path().join("r");
    let r = s(&run);
    let mut args = loop_args(r, "3", "0");
    args[10] = "warp:3";
    fails_with(&args, "unknown planner 'warp:3'");
    fails_with(&loop_args(r, "1", "0"), "--epochs must be at least 2");
    ok(&loop_args(r, "2", "0"));
    let mut other = loop_args(r, "2", "0");
    other[2] = "acrobot_sincos";
    fails_with(&other, "already holds a run");
    fails_with(
        &["loop", "--resume", s(&dir.path().join("nothing"))],
        "not a loop run folder",
    );
    // A resumed run is the run its run.json defines: a flag that would make it another is
    // refused, naming what run.json holds; the same flags again are accepted.
    fails_with(
        &["loop", "--resume", r, "--model", "darnn"],
        "--model darnn (run.json: darmdn:10)",
    );
    let said = fails_with(
        &[
            "loop", "--resume", r, "--epochs", "5", "--seeds", "0..2", "--set", "lr=1e-2",
        ],
        "--epochs 5 (run.json: 2)",
    );
    assert!(
        said.contains("--seeds 0,1 (run.json: 0)")
            && said.contains("--set lr=1e-2 (run.json: epochs=2,width=20)"),
        "{said}"
    );
    let mut same = loop_args(r, "2", "0");
    let out = same.iter().position(|a| *a == "--out").unwrap();
    same[out] = "--resume";
    ok(&same);
}

#[test]
fn statistics_lost_after_the_trace_was_written_are_rebuilt_on_resume() {
    let dir = tmp();
    let run = dir.path().join("run");
    ok(&loop_args(s(&run), "3", "6"));
    let before = mbrl::mbrl_loop::read_epoch_rows(&run.join("seed_6/epochs.parquet")).unwrap();
    // As if killed between writing the trace and writing the statistics.
    mbrl::mbrl_loop::write_epoch_rows(&before[..1], &run.join("seed_6/epochs.parquet")).unwrap();
    ok(&["loop", "--resume", s(&run)]);
    let after = mbrl::mbrl_loop::read_epoch_rows(&run.join("epochs.parquet")).unwrap();
    assert_eq!(after.len(), 3);
    for (a, b) in after.iter().zip(&before) {
        assert_eq!(
            (a.epoch, a.mean_reward, a.steps_so_far),
            (b.epoch, b.mean_reward, b.steps_so_far)
        );
        assert_eq!(a.train_s.is_some(), b.train_s.is_some());
    }
}

/// GP, VAE and RealNVP drive the loop like the other families: every epoch trains one from
/// scratch, plans with its samples, saves it, and the run's files stay consistent.
#[test]
fn gp_vae_and_realnvp_run_the_loop_on_both_systems() {
    let dir = tmp();
    for (model, system) in [
        ("gp", "acrobot"),
        ("vae", "acrobot_sincos"),
        ("realnvp", "acrobot"),
    ] {
        let run = dir.path().join(model);
        let msg = ok(&[
            "loop",
            "--system",
            system,
            "--model",
            model,
            "--set",
            "epochs=2",
            "--fit-attempts",
            "1",
            "--keep-unhealthy",
            "--planner",
            "rs:20",
            "--epochs",
            "3",
            "--steps",
            "25",
            "--seeds",
            "0..1",
            "--out",
            s(&run),
        ]);
        assert!(msg.contains("seed 0: MAR"), "{model}: {msg}");
        let saved = run.join("seed_0/models/epoch_003");
        let m = mbrl::model::load(&saved).unwrap();
        assert_eq!(m.spec().name.to_string(), model);
        let t = trace::read_trace(&run.join("seed_0/trace.parquet"), ReadMode::Strict).unwrap();
        assert_eq!(t.episodes.len(), 3);
        assert_eq!(t.episodes[2].policy, "rs:20");
        // The same seed replays the same run: the model's sampling is seeded per epoch.
        let again = dir.path().join(format!("{model}_again"));
        ok(&[
            "loop",
            "--system",
            system,
            "--model",
            model,
            "--set",
            "epochs=2",
            "--fit-attempts",
            "1",
            "--keep-unhealthy",
            "--planner",
            "rs:20",
            "--epochs",
            "3",
            "--steps",
            "25",
            "--seeds",
            "0..1",
            "--out",
            s(&again),
        ]);
        let u = trace::read_trace(&again.join("seed_0/trace.parquet"), ReadMode::Strict).unwrap();
        assert_eq!(t.episodes[2].actions, u.episodes[2].actions, "{model}");
    }
}

/// Mean reward per step of `planner` on the true dynamics of `system` over seeded episodes.
fn optimum_of(system: &str, planner: &str, episodes: u32, steps: usize) -> f64 {
    let sys = system::by_name(system).unwrap();
    let spec = PlannerSpec::parse(planner).unwrap();
    mbrl::planning::optimum(sys, &spec, episodes, steps, 11, None)
        .unwrap()
        .mean_reward
}

#[test]
fn icem_and_mppi_swing_the_true_pendulum_up_and_keep_it_up() {
    let sys = system::simulator_by_name("pendulum").unwrap();
    let truth = TrueDynamics::new(sys);
    for planner in ["true-icem:100,horizon=30", "true-mppi:100,horizon=30"] {
        let mut p = Planner::new(PlannerSpec::parse(planner).unwrap(), &truth, sys);
        for episode in 0..2 {
            let e = run_episode(sys, &mut p, 5, episode, episode as i64, 200).unwrap();
            // A random policy scores about −6 per step here; swinging up from the bottom
            // costs about −1.7 over 200 steps (measured), balancing almost nothing.
            assert!(
                e.mean_reward() > -2.5,
                "{planner}, episode {episode}: mean reward {}",
                e.mean_reward()
            );
            // The observation is (cos θ, sin θ, θ̇) with θ = 0 upright: the last 40 steps
            // are all within ~25° of upright.
            for (t, o) in e.observations.iter().enumerate().skip(160) {
                assert!(
                    o[0] > 0.9,
                    "{planner}, episode {episode}: step {t} at cos θ = {}",
                    o[0]
                );
            }
        }
    }
    // The threshold tells planners apart: random actions stay far below it.
    assert!(optimum_of("pendulum", "true-rs:1", 2, 200) < -3.0);
}

#[test]
fn on_acrobot_icem_and_mppi_reach_random_shootings_reward_at_the_same_n() {
    let rs = optimum_of("acrobot", "true-rs:100", 6, 200);
    for planner in ["true-icem:100", "true-mppi:100"] {
        let r = optimum_of("acrobot", planner, 6, 200);
        assert!(r >= rs, "{planner}: {r} below RS(100)'s {rs}");
    }
    assert!(rs > 1.5, "RS(100) itself plans: {rs}");
}

#[test]
fn icem_and_mppi_repeat_themselves_and_never_leave_the_action_space() {
    let dir = tmp();
    for (system, planner, settings) in [
        ("pendulum", "true-icem:30", ["--beta", "1.0"]),
        ("acrobot", "true-mppi:30", ["--temperature", "0.05"]),
        ("cartpole", "true-icem:30", ["--horizon", "15"]),
    ] {
        let mut traces = vec![];
        for name in ["a", "b"] {
            let out = dir.path().join(format!("{system}_{name}"));
            let mut args = vec![
                "record",
                "--system",
                system,
                "--policy",
                planner,
                "--episodes",
                "2",
                "--steps",
                "50",
                "--seed",
                "4",
                "--out",
                s(&out),
            ];
            args.extend(settings);
            ok(&args);
            traces
                .push(trace::read_trace(&out.with_extension("parquet"), ReadMode::Strict).unwrap());
        }
        assert_eq!(
            traces[0].content_hash(),
            traces[1].content_hash(),
            "{system}"
        );
        // The trace names the planner with the settings given on the command line.
        let policy = &traces[0].episodes[0].policy;
        assert!(
            policy.starts_with(planner) && policy.contains(&settings[0][2..]),
            "{policy}"
        );
        let space = &system::by_name(system).unwrap().spec().action;
        let mut seen = std::collections::BTreeSet::new();
        for e in &traces[0].episodes {
            for a in &e.actions {
                match space {
                    system::ActionSpace::Box { low, high, .. } => {
                        for ((v, l), h) in a.iter().zip(low).zip(high) {
                            assert!(l <= v && v <= h, "{system}: {v} outside [{l}, {h}]");
                        }
                    }
                    system::ActionSpace::Discrete { values, .. } => {
                        let i = a[0];
                        assert!(
                            i.fract() == 0.0 && (i as usize) < values.len(),
                            "{system}: {i}"
                        );
                    }
                }
                seen.insert(format!("{:?}", a));
            }
        }
        // The planner acts: more than one action value over 100 steps.
        assert!(seen.len() > 1, "{system}: always {seen:?}");
    }
}

#[test]
fn bad_planner_settings_are_refused_on_the_command_line() {
    let base = [
        "optimum",
        "--system",
        "pendulum",
        "--episodes",
        "1",
        "--steps",
        "5",
    ];
    for (extra, needle) in [
        (&["--planner", "icem:0"][..], "positive integer"),
        (
            &["--planner", "mppi:10", "--temperature", "-1"],
            "temperature must be positive",
        ),
        (&["--planner", "pso:10"], "unknown planner 'pso:10'"),
        (
            &["--planner", "rs:10", "--beta", "2"],
            "beta is not a setting of rs",
        ),
        (
            &["--planner", "icem:10", "--horizon", "0"],
            "positive integer",
        ),
    ] {
        let mut args = base.to_vec();
        args.extend(extra);
        fails_with(&args, needle);
    }
    fails_with(
        &[
            "record",
            "--system",
            "pendulum",
            "--horizon",
            "30",
            "--out",
            "x",
        ],
        "planner settings",
    );
}

#[test]
fn icem_and_mppi_plan_on_learned_models_in_the_loop_and_as_recording_policies() {
    let dir = tmp();
    let run = dir.path().join("run");
    ok(&[
        "loop",
        "--system",
        "pendulum",
        "--model",
        "arlin",
        "--planner",
        "icem:20",
        "--horizon",
        "15",
        "--epochs",
        "3",
        "--steps",
        "30",
        "--seeds",
        "0",
        "--log-plans",
        "--out",
        s(&run),
    ]);
    // The planner's name with its settings is the run's, and the trace's policy.
    let config = json_file(&run.join("run.json"));
    assert_eq!(config["planner"], "icem:20,horizon=15");
    let t = trace::read_trace(&run.join("seed_0/trace.parquet"), ReadMode::Strict).unwrap();
    assert_eq!(t.episodes[2].policy, "icem:20,horizon=15");
    // Every planned step logged its 15-step plan.
    let plans = python(
        "check_mcap.py",
        &[
            s(&run.join("seed_0/plans_from_epoch_1.mcap")),
            &common::schemas_dir(),
        ],
    );
    let plans: serde_json::Value = serde_json::from_str(&plans).unwrap();
    assert_eq!(plans["topics"]["/pendulum/future"], 2 * 30, "{plans}");
    // A resumed run keeps its planner: new settings are refused.
    fails_with(
        &["loop", "--resume", s(&run), "--horizon", "30"],
        "keeps the settings of its run.json",
    );
    // MPPI as a recording policy with the loop's last model.
    let out = dir.path().join("rec");
    ok(&[
        "record",
        "--system",
        "pendulum",
        "--policy",
        "mppi:20",
        "--model",
        s(&run.join("seed_0/models/epoch_003")),
        "--episodes",
        "1",
        "--steps",
        "20",
        "--out",
        s(&out),
    ]);
    let r = trace::read_trace(&out.with_extension("mcap"), ReadMode::Strict).unwrap();
    assert_eq!(r.episodes[0].policy, "mppi:20");
    assert_eq!(r.episodes[0].steps(), 20);
}

#[test]
fn a_warm_started_loop_trains_from_the_previous_epoch_and_resumes_exactly() {
    let dir = tmp();
    let warm = |out: &Path| {
        let mut a: Vec<String> = loop_args(s(out), "8", "1")
            .into_iter()
            .map(String::from)
            .collect();
        a[6] = "epochs=4".into();
        a.extend(["--warm-start".into(), "2".into()]);
        a
    };
    let whole = dir.path().join("whole");
    let args = warm(&whole);
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let config = json_file(&whole.join("run.json"));
    assert_eq!(config["warm_start"], 2);
    // Epoch 2 trains from scratch with the preset's budget; every later epoch for the
    // warm-start budget, on all transitions so far.
    for (epoch, budget) in [(2, 4), (3, 2), (4, 2), (8, 2)] {
        let sidecar = epoch_sidecar(&whole, epoch);
        let t = &sidecar["training"];
        assert_eq!(
            t["history"].as_array().unwrap().len(),
            budget,
            "epoch {epoch}"
        );
        let rows =
            t["train_transitions"].as_u64().unwrap() + t["val_transitions"].as_u64().unwrap();
        assert_eq!(rows, 30 * (epoch as u64 - 1), "epoch {epoch}");
    }
    // Killed after a warm-started epoch and resumed: the same episodes, bit for bit.
    let killed = dir.path().join("killed");
    let args = warm(&killed);
    let mut child = common::mbrl()
        .args(args.iter().map(String::as_str))
        .spawn()
        .unwrap();
    let trace_mcap = killed.join("seed_1/trace.mcap");
    wait_for_episodes(&trace_mcap, 3, 20);
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        episodes_in(&trace_mcap) < 8,
        "killed too late to test resuming"
    );
    ok(&["loop", "--resume", s(&killed)]);
    let a = trace::read_trace(&whole.join("seed_1/trace.parquet"), ReadMode::Strict).unwrap();
    let b = trace::read_trace(&killed.join("seed_1/trace.parquet"), ReadMode::Strict).unwrap();
    assert_eq!(a.episodes, b.episodes);
    // The static comparison reads the run's own models: the warm side is the saved model.
    let out = ok(&["bench", "warm-start", s(&whole), "--epochs", "3,8"]);
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{out}");
    for (line, epoch) in lines.iter().zip([3, 8]) {
        let sidecar = epoch_sidecar(&whole, epoch);
        let saved: f64 = sidecar["training"]["best_val_loss"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .sum();
        assert_eq!(line["epoch"], epoch);
        assert_eq!(line["transitions"], 30 * (epoch - 1));
        assert_eq!(line["warm_start"]["best_val_loss"].as_f64().unwrap(), saved);
        assert_eq!(line["warm_start"]["epochs_run"], 2);
        assert_eq!(line["from_scratch"]["epochs_run"], 4);
        for side in ["warm_start", "from_scratch"] {
            let r2 = line[side]["next_episode_r2"].as_f64().unwrap();
            assert!(r2.is_finite() && r2 <= 1.0, "{line}");
        }
    }
    fails_with(
        &["bench", "warm-start", s(&whole), "--epochs", "9"],
        "epoch 9 is not a warm-started epoch",
    );
    // Another from-scratch setting changes only the from-scratch side: the run's budget of
    // 4 epochs becomes 3, and the warm side is the same saved model as above.
    let scratch_set = |kv: &'static str| {
        [
            "bench",
            "warm-start",
            s(&whole),
            "--epochs",
            "3",
            "--scratch-set",
            kv,
        ]
    };
    let other: serde_json::Value =
        serde_json::from_str(ok(&scratch_set("epochs=3")).trim()).unwrap();
    assert_eq!(other["from_scratch"]["epochs_run"], 3, "{other}");
    assert_eq!(other["from_scratch_overrides"][0], "epochs=3");
    assert_eq!(
        other["warm_start"]["best_val_loss"],
        lines[0]["warm_start"]["best_val_loss"]
    );
    fails_with(&scratch_set("no_such_key=1"), "no_such_key");
    // Refitting a warm start at the preset's own rate (darmdn: 1e-3) from the previous
    // epoch's saved model gives the run's model again: the same validation loss, bit for bit.
    let refit = ok(&[
        "bench",
        "warm-start",
        s(&whole),
        "--epochs",
        "5",
        "--refit-lr",
        "1e-3",
    ]);
    let refit: serde_json::Value = serde_json::from_str(refit.trim()).unwrap();
    assert_eq!(
        refit["warm_start_refit"]["best_val_loss"], refit["warm_start"]["best_val_loss"],
        "{refit}"
    );
    assert_eq!(refit["warm_start_refit"]["lr"], 1e-3);
    // The report names the protocol; a resumed run keeps its own.
    let report = ok(&[
        "report",
        "loop",
        s(&whole),
        "--out",
        s(&dir.path().join("r.md")),
    ]);
    assert!(report.contains("darmdn:10 (warm start 2)"), "{report}");
    fails_with(
        &["loop", "--resume", s(&whole), "--warm-start", "3"],
        "settings are for a new run",
    );
    let mut bad_lr = warm(&dir.path().join("bad_lr"));
    bad_lr.extend(["--warm-start-lr".into(), "0".into()]);
    fails_with(
        &bad_lr.iter().map(String::as_str).collect::<Vec<_>>(),
        "--warm-start-lr must be positive",
    );
    // --warm-start-from: the fits before that epoch train from scratch with the preset's
    // budget, the later ones warm-start; the report says from which epoch.
    let late = dir.path().join("late");
    let mut args = warm(&late);
    args[12] = "5".into();
    args.extend(["--warm-start-from".into(), "4".into()]);
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let config = json_file(&late.join("run.json"));
    assert_eq!(config["warm_start_from"], 4);
    for (epoch, budget) in [(2, 4), (3, 4), (4, 2), (5, 2)] {
        let sidecar = epoch_sidecar(&late, epoch);
        assert_eq!(
            sidecar["training"]["history"].as_array().unwrap().len(),
            budget,
            "epoch {epoch}"
        );
    }
    let report = ok(&["report", "loop", s(&late), "--out", "-"]);
    assert!(
        report.contains("darmdn:10 (warm start 2, from epoch 4)"),
        "{report}"
    );
    let mut too_early = warm(&dir.path().join("too_early"));
    too_early.extend(["--warm-start-from".into(), "2".into()]);
    fails_with(
        &too_early.iter().map(String::as_str).collect::<Vec<_>>(),
        "--warm-start-from must be at least 3",
    );
    let mut arlin = warm(&dir.path().join("arlin"));
    arlin[4] = "arlin".into();
    arlin.drain(5..9);
    fails_with(
        &arlin.iter().map(String::as_str).collect::<Vec<_>>(),
        "--warm-start needs a model trained by gradient steps",
    );
}

/// Copies the folder `from` into `to`, recursively.
fn copy_folder(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_folder(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// `tests/data/before_resolved_names/run` was written by mbrl 8fd5500, before the loop
/// resolved its run.json into typed names once (`LoopRun`): a warm-started DARMDN(1) run on
/// Pendulum stopped after 2 of its 3 epochs. Resumed today it must continue as that binary
/// continued it (`resumed.json`, recorded from its own `loop --resume`): the third epoch
/// warm-starts from the old epoch-2 model file, plans and scores bit for bit the same.
#[test]
fn a_run_folder_written_before_the_typed_names_resumes_as_then() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/before_resolved_names");
    let dir = tmp();
    let run = dir.path().join("run");
    copy_folder(&data.join("run"), &run);
    ok(&["loop", "--resume", s(&run)]);
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("resumed.json")).unwrap()).unwrap();
    let rows = mbrl::mbrl_loop::read_epoch_rows(&run.join("seed_0/epochs.parquet")).unwrap();
    assert_eq!(rows.len(), 3);
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.epoch, i + 1);
        assert_eq!(
            row.mean_reward.to_bits(),
            expected["mean_reward"][i].as_f64().unwrap().to_bits(),
            "epoch {}: mean reward {} (then {})",
            row.epoch,
            row.mean_reward,
            expected["mean_reward"][i]
        );
        assert_eq!(
            row.steps_so_far as u64,
            expected["steps_so_far"][i].as_u64().unwrap()
        );
        assert_eq!(row.fit_retries, expected["fit_retries"][i].as_i64());
    }
    assert_eq!(
        trace::recorded_hash(&run.join("seed_0/trace.parquet")).as_deref(),
        expected["trace_hash"]["mbrl.content_hash"].as_str()
    );
    // The old model file was the warm start's source: epoch 3 exists beside it.
    assert!(run.join("seed_0/models/epoch_003.safetensors").exists());
}
