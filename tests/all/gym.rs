//! Gymnasium environments through the bridge (`--system gym:ENV_ID`): recording, replaying
//! in gymnasium itself from the logged reset seeds, training, scoring and a short loop, the
//! MuJoCo environments included, and the bridge's failures as clear errors.

use crate::common;

use std::path::{Path, PathBuf};

use common::{fails_with, ok, python, s, tmp};
use mbrl::trace::{self, ReadMode};

fn record(dir: &Path, env: &str, episodes: &str, steps: &str) -> PathBuf {
    let out = dir.join(env.replace(':', "_"));
    ok(&[
        "record",
        "--system",
        env,
        "--policy",
        "random",
        "--episodes",
        episodes,
        "--steps",
        steps,
        "--seed",
        "1",
        "--out",
        s(&out),
    ]);
    out
}

/// A recorded episode of a bridged environment is reproduced exactly by gymnasium from its
/// logged reset seed and actions, for a box (Pendulum) and a discrete (CartPole) action space.
#[test]
fn bridged_episodes_replay_exactly_in_gymnasium() {
    let dir = tmp();
    for (env, steps) in [("Pendulum-v1", 200), ("CartPole-v1", 60)] {
        let base = record(dir.path(), &format!("gym:{env}"), "3", &steps.to_string());
        let t = trace::read_trace(&base.with_extension("mcap"), ReadMode::Strict).unwrap();
        assert_eq!(t.meta.system.name(), format!("gym:{env}"));
        assert!(t.episodes.iter().all(|e| e.reset_seed.is_some()));
        let v: serde_json::Value = serde_json::from_str(&python(
            "gym_replay.py",
            &[s(&base.with_extension("parquet")), env],
        ))
        .unwrap();
        assert_eq!(v["episodes"], 3, "{env}");
        assert_eq!(v["steps"], t.total_steps(), "{env}");
        let parquet = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
        assert_eq!(parquet, t, "{env}: MCAP and Parquet differ");
        // The trace describes itself: reading it needs no bridge (and no Python at all).
        for ext in ["mcap", "parquet"] {
            let out = common::mbrl()
                .args(["info", s(&base.with_extension(ext))])
                .env("MBRL_PYTHON", "/nonexistent/python")
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                text.contains(&format!("gym:{env}")) && text.contains("obs_0"),
                "{text}"
            );
        }
    }
}

/// The bridged Pendulum behaves as the built-in one: the same physics, so the same
/// observations from the same state within float32 (gymnasium's observation precision).
#[test]
fn bridged_pendulum_agrees_with_the_built_in_one() {
    let dir = tmp();
    let base = record(dir.path(), "gym:Pendulum-v1", "1", "50");
    let t = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
    let ours = mbrl::system::simulator_by_name("pendulum").unwrap();
    let e = &t.episodes[0];
    let mut state = ours.state_from_observation(&e.observations[0]);
    let mut worst = 0.0f64;
    for (t, a) in e.actions.iter().enumerate() {
        ours.advance(&mut state, a);
        for (x, y) in ours
            .observation_of(&state)
            .iter()
            .zip(&e.observations[t + 1])
        {
            worst = worst.max((x - y).abs());
        }
        // Re-anchor on the logged (float32) observation so that rounding does not accumulate.
        state = ours.state_from_observation(&e.observations[t + 1]);
    }
    assert!(worst < 1e-5, "worst {worst:e}");
}

/// Train, eval and a 3-epoch loop on a bridged environment; `true-*` planners are refused.
#[test]
fn train_eval_and_loop_work_on_a_bridged_environment() {
    let dir = tmp();
    let base = record(dir.path(), "gym:Pendulum-v1", "4", "100");
    let parquet = base.with_extension("parquet");
    let out = dir.path().join("eval");
    ok(&[
        "eval",
        "--models",
        "arlin,darmdn:3",
        "--train",
        s(&parquet),
        "--out",
        s(&out),
        "--folds",
        "2",
        "--set",
        "epochs=5",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--starts",
        "5",
        "--futures",
        "5",
    ]);
    assert!(out.join("metrics.parquet").exists());
    let run = dir.path().join("loop");
    ok(&[
        "loop",
        "--system",
        "gym:Pendulum-v1",
        "--model",
        "darmdn:3",
        "--set",
        "epochs=5",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--planner",
        "rs:30",
        "--epochs",
        "3",
        "--steps",
        "50",
        "--seeds",
        "0",
        "--out",
        s(&run),
    ]);
    let t = trace::read_trace(&run.join("seed_0/trace.mcap"), ReadMode::Strict).unwrap();
    assert_eq!(t.episodes.len(), 3);
    fails_with(
        &[
            "record",
            "--system",
            "gym:Pendulum-v1",
            "--policy",
            "true-rs:10",
            "--episodes",
            "1",
            "--out",
            s(&dir.path().join("x")),
        ],
        "true-* planners are for the built-in systems",
    );
}

/// MuJoCo through the bridge: InvertedPendulum-v5 recorded, trained, scored and looped;
/// HalfCheetah-v5 (17 observations, 6 actions) recorded and scored per dimension.
#[test]
fn mujoco_environments_run_end_to_end() {
    let dir = tmp();
    // A random policy lets the pole fall within a few steps: score futures 3 steps ahead.
    let base = record(dir.path(), "gym:InvertedPendulum-v5", "8", "60");
    let t = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
    assert!(
        t.episodes.iter().all(|e| e.terminated),
        "the pole falls under a random policy"
    );
    let out = dir.path().join("eval_ip");
    ok(&[
        "eval",
        "--models",
        "darmdn:3",
        "--train",
        s(&base.with_extension("parquet")),
        "--out",
        s(&out),
        "--folds",
        "2",
        "--set",
        "epochs=5",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--starts",
        "3",
        "--futures",
        "3",
        "--horizon",
        "3",
    ]);
    let run = dir.path().join("loop_ip");
    ok(&[
        "loop",
        "--system",
        "gym:InvertedPendulum-v5",
        "--model",
        "darmdn:3",
        "--set",
        "epochs=5",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--planner",
        "rs:30",
        "--epochs",
        "3",
        "--steps",
        "40",
        "--seeds",
        "0",
        "--out",
        s(&run),
    ]);
    let cheetah = record(dir.path(), "gym:HalfCheetah-v5", "3", "60");
    let t = trace::read_trace(&cheetah.with_extension("parquet"), ReadMode::Strict).unwrap();
    assert_eq!(t.episodes[0].observations[0].len(), 17);
    assert_eq!(t.episodes[0].actions[0].len(), 6);
    let out = dir.path().join("eval_hc");
    ok(&[
        "eval",
        "--models",
        "arlin,darmdn:3",
        "--train",
        s(&cheetah.with_extension("parquet")),
        "--out",
        s(&out),
        "--folds",
        "3",
        "--set",
        "epochs=5",
        "--fit-attempts",
        "1",
        "--keep-unhealthy",
        "--starts",
        "3",
        "--futures",
        "3",
    ]);
    let summary: serde_json::Value = serde_json::from_str(&python(
        "check_metrics.py",
        &[s(&out.join("metrics.parquet"))],
    ))
    .unwrap();
    let dims: Vec<&str> = summary["dimensions"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|d| d.as_str())
        .filter(|d| *d != "all")
        .collect();
    assert_eq!(dims.len(), 17, "{summary}");
    assert!(dims.contains(&"obs_16"), "{dims:?}");
}

/// Unknown environments, unsupported spaces and a bridge that dies mid-episode are one clear
/// error line naming the environment; the episodes written before the failure stay readable.
#[test]
fn bridge_failures_are_clear_errors() {
    let dir = tmp();
    let out = dir.path().join("bad");
    fails_with(
        &[
            "record",
            "--system",
            "gym:NoSuchEnv-v0",
            "--episodes",
            "1",
            "--out",
            s(&out),
        ],
        "NoSuchEnv-v0",
    );
    fails_with(
        &[
            "record",
            "--system",
            "gym:Blackjack-v1",
            "--episodes",
            "1",
            "--out",
            s(&out),
        ],
        "Tuple",
    );
    // The bridge answers the hello, a reset and 250 steps, then stops: the second episode
    // of 200 steps dies midway.
    let real = std::env::var("MBRL_PYTHON").expect("MBRL_PYTHON");
    let dying = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/dying_python.sh");
    let died = common::mbrl()
        .args([
            "record",
            "--system",
            "gym:Pendulum-v1",
            "--episodes",
            "3",
            "--steps",
            "200",
            "--seed",
            "1",
            "--out",
            s(&out),
        ])
        .env("MBRL_PYTHON", &dying)
        .env("MBRL_TEST_REAL_PYTHON", &real)
        .env("MBRL_TEST_BRIDGE_LINES", "250")
        .output()
        .unwrap();
    let stderr = common::without_progress(&String::from_utf8_lossy(&died.stderr));
    assert!(!died.status.success());
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("gym:Pendulum-v1") && stderr.contains("stopped"),
        "{stderr}"
    );
    // A failed trace writer keeps its MCAP (named with its pid) for --recover; the Parquet
    // half of the pair is removed.
    let partials: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".partial"))
        .collect();
    assert_eq!(partials.len(), 1, "{partials:?}");
    let partial = &partials[0];
    assert!(
        partial.to_string_lossy().contains("bad.mcap."),
        "{partial:?}"
    );
    let t = trace::read_trace(&partial, ReadMode::Recover).unwrap();
    assert_eq!(t.episodes.len(), 1, "the first episode survives");
}
