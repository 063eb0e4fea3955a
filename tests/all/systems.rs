//! The built-in gymnasium systems against gymnasium itself: random states set into each
//! environment, stepped with random actions, compared state by state (float64
//! `unwrapped.state`), reward by reward and termination by termination.

use crate::common;

use mbrl::system;

/// Steps our system from every row gymnasium printed; returns (transitions, terminations,
/// worst state deviation, worst reward deviation).
fn compare(env_id: &str, system_name: &str, n: usize, seed: u64) -> (usize, usize, f64, f64) {
    let csv = common::python(
        "gym_systems.py",
        &[env_id, &n.to_string(), &seed.to_string()],
    );
    let system = system::simulator_by_name(system_name).unwrap();
    let spec = system.spec();
    let (ds, da) = (spec.state_dim(), spec.action_dim());
    let (mut rows, mut terminations, mut worst_state, mut worst_reward) = (0, 0, 0.0f64, 0.0f64);
    for line in csv.lines() {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 2 * ds + da + 2, "{line}");
        let (state, action) = (&v[..ds], &v[ds..ds + da]);
        let gym_next = &v[ds + da..2 * ds + da];
        let (gym_reward, gym_terminated) = (v[2 * ds + da], v[2 * ds + da + 1] == 1.0);
        let next = system.step(state, action);
        for (ours, theirs) in next.iter().zip(gym_next) {
            worst_state = worst_state.max((ours - theirs).abs());
        }
        let (obs, next_obs) = (system.observation_of(state), system.observation_of(&next));
        let reward = system.reward(&obs, action, &next_obs);
        worst_reward = worst_reward.max((reward - gym_reward).abs());
        assert_eq!(
            system.terminated(&next_obs),
            gym_terminated,
            "{env_id}: state {state:?} action {action:?}: ours {next:?}, gym {gym_next:?}"
        );
        terminations += usize::from(gym_terminated);
        rows += 1;
    }
    (rows, terminations, worst_state, worst_reward)
}

#[test]
fn pendulum_matches_gymnasium() {
    let (rows, _, state, reward) = compare("Pendulum-v1", "pendulum", 500, 3);
    assert_eq!(rows, 500);
    assert!(
        state <= 1e-9 && reward <= 1e-9,
        "state {state:e}, reward {reward:e}"
    );
}

#[test]
fn cartpole_matches_gymnasium_including_terminations() {
    let (rows, terminations, state, reward) = compare("CartPole-v1", "cartpole", 500, 4);
    assert_eq!(rows, 500);
    assert!(
        terminations > 20,
        "only {terminations} terminations exercised"
    );
    assert!(
        state <= 1e-9 && reward == 0.0,
        "state {state:e}, reward {reward:e}"
    );
}

#[test]
fn mountaincar_continuous_matches_gymnasium_in_float32() {
    let (rows, terminations, state, reward) =
        compare("MountainCarContinuous-v0", "mountaincar_continuous", 500, 5);
    assert_eq!(rows, 500);
    assert!(
        terminations > 10,
        "only {terminations} terminations exercised"
    );
    assert!(
        state <= 1e-6 && reward <= 1e-6,
        "state {state:e}, reward {reward:e}"
    );
}

use std::path::{Path, PathBuf};

use common::{ok, python, s, tmp};
use mbrl::trace::{self, ReadMode};

const NEW_SYSTEMS: [&str; 3] = ["pendulum", "cartpole", "mountaincar_continuous"];

fn record(dir: &Path, system: &str, episodes: &str, steps: &str, seed: &str) -> PathBuf {
    let out = dir.join(system);
    ok(&[
        "record",
        "--system",
        system,
        "--policy",
        "random",
        "--episodes",
        episodes,
        "--steps",
        steps,
        "--seed",
        seed,
        "--out",
        s(&out),
    ]);
    out
}

/// Traces of every new system: valid MCAP under the generated schemas (Python `mcap` and
/// `jsonschema`), the same rows in Parquet for polars and pyarrow, and the spec embedded.
#[test]
fn traces_of_the_new_systems_are_read_by_the_python_clients() {
    let dir = tmp();
    for system in NEW_SYSTEMS {
        let base = record(dir.path(), system, "3", "60", "2");
        let t = trace::read_trace(&base.with_extension("mcap"), ReadMode::Strict).unwrap();
        let rows = t.total_rows();
        let summary: serde_json::Value = serde_json::from_str(&python(
            "check_mcap.py",
            &[s(&base.with_extension("mcap")), &common::schemas_dir()],
        ))
        .unwrap();
        assert_eq!(summary["episodes"], 3, "{system}");
        assert_eq!(summary["step_messages"], rows, "{system}");
        let spec: serde_json::Value =
            serde_json::from_str(summary["metadata"]["mbrl.run"]["spec"].as_str().unwrap())
                .unwrap();
        assert_eq!(spec["name"], system);
        let v: serde_json::Value = serde_json::from_str(&python(
            "compare_parquet_mcap.py",
            &[
                s(&base.with_extension("mcap")),
                s(&base.with_extension("parquet")),
            ],
        ))
        .unwrap();
        assert_eq!(v["rows"], rows, "{system}");
        let columns: Vec<&str> = v["columns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap())
            .collect();
        for c in ["terminated", "truncated"] {
            assert!(columns.contains(&c), "{system}: {columns:?}");
        }
        let p = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
        assert_eq!(p, t, "{system}: MCAP and Parquet differ");
    }
}

/// CartPole under a random policy falls within a few dozen steps: episodes end at the
/// termination, flagged on their last action row, and every episode replays exactly.
#[test]
fn cartpole_episodes_end_at_termination_and_replay() {
    let dir = tmp();
    let base = record(dir.path(), "cartpole", "5", "500", "1");
    let t = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
    let cartpole = mbrl::system::by_name("cartpole").unwrap();
    for e in &t.episodes {
        assert!(
            e.terminated && e.steps() < 200,
            "episode {} ran {} steps",
            e.index,
            e.steps()
        );
        assert!(cartpole.terminated(e.observations.last().unwrap()));
        assert!(e.observations[..e.steps()]
            .iter()
            .all(|o| !cartpole.terminated(o)));
        assert!(e.rewards.iter().all(|&r| r == 1.0));
    }
    let out = ok(&[
        "replay",
        s(&base.with_extension("mcap")),
        "--tolerance",
        "0",
    ]);
    assert!(out.contains("reward       0.000e0"), "{out}");
    // Pendulum never terminates: its episodes are truncated at the requested length.
    let p = record(dir.path(), "pendulum", "2", "300", "1");
    let t = trace::read_trace(&p.with_extension("parquet"), ReadMode::Strict).unwrap();
    assert!(
        t.episodes.iter().all(|e| e.steps() == 200 && !e.terminated),
        "limit 200"
    );
}

/// The reference CSV exchange format stays lossless for box actions and terminations.
#[test]
fn csv_round_trip_is_lossless_for_box_actions_and_terminations() {
    let dir = tmp();
    for system in NEW_SYSTEMS {
        let base = record(dir.path(), system, "2", "80", "3");
        let csv = dir.path().join(format!("{system}.csv"));
        ok(&[
            "export",
            s(&base.with_extension("parquet")),
            "--csv",
            s(&csv),
        ]);
        let back = dir.path().join(format!("{system}_back"));
        ok(&[
            "import",
            s(&csv),
            "--system",
            system,
            "--policy",
            "random",
            "--out",
            s(&back),
        ]);
        let a = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
        let b = trace::read_trace(&back.with_extension("parquet"), ReadMode::Strict).unwrap();
        assert_eq!(a.episodes.len(), b.episodes.len());
        for (x, y) in a.episodes.iter().zip(&b.episodes) {
            assert_eq!(x.observations, y.observations, "{system}");
            assert_eq!(x.actions, y.actions, "{system}");
            assert_eq!(x.rewards, y.rewards, "{system}");
            assert_eq!(x.terminated, y.terminated, "{system}");
        }
    }
}

/// `schemas/` holds exactly what mbrl generates from the built-in specs.
#[test]
fn schema_files_equal_the_generated_schemas() {
    let dir = tmp();
    ok(&["schemas", "--out", s(dir.path())]);
    // (The writers' `.NAME.lock` files are not schemas.)
    let generated: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| !p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .collect();
    assert_eq!(generated.len(), 1 + 2 * mbrl::system::BUILT_IN.len());
    for path in generated {
        let name = path.file_name().unwrap();
        let committed = Path::new(&common::schemas_dir()).join(name);
        assert_eq!(
            std::fs::read_to_string(&committed).unwrap_or_default(),
            std::fs::read_to_string(&path).unwrap(),
            "{} differs from the generated schema: run `mbrl schemas`",
            committed.display()
        );
    }
}

/// `mbrl systems` lists every built-in system with its spec.
#[test]
fn systems_command_lists_the_specs() {
    let out = ok(&["systems", "--json"]);
    let specs: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(specs.len(), 5);
    let pendulum = specs.iter().find(|v| v["name"] == "pendulum").unwrap();
    assert_eq!(pendulum["dt"], 0.05);
    assert_eq!(pendulum["action"]["type"], "box");
    assert_eq!(pendulum["episode_limit"], 200);
    let cartpole = specs.iter().find(|v| v["name"] == "cartpole").unwrap();
    assert_eq!(
        cartpole["action"]["values"],
        serde_json::json!([-10.0, 10.0])
    );
    assert_eq!(cartpole["terminates"], true);
}

/// A short loop on each new system: the model trains on the logged episodes, the planner
/// acts inside the action space, and `report loop` says there are no reference scores.
#[test]
fn three_epoch_loops_run_on_pendulum_and_cartpole() {
    let dir = tmp();
    for (system, planner) in [("pendulum", "rs:50"), ("cartpole", "cem:50")] {
        let run = dir.path().join(system);
        ok(&[
            "loop",
            "--system",
            system,
            "--model",
            "darmdn:10",
            "--set",
            "epochs=5",
            "--fit-attempts",
            "1",
            "--keep-unhealthy",
            "--planner",
            planner,
            "--epochs",
            "3",
            "--steps",
            "100",
            "--seeds",
            "0",
            "--out",
            s(&run),
        ]);
        let t = trace::read_trace(&run.join("seed_0/trace.mcap"), ReadMode::Strict).unwrap();
        assert_eq!(t.episodes.len(), 3, "{system}");
        let spec = mbrl::system::by_name(system).unwrap().spec();
        for e in &t.episodes {
            for a in &e.actions {
                spec.action.check(a).unwrap();
            }
        }
        let report = dir.path().join(format!("{system}.md"));
        ok(&["report", "loop", s(&run), "--out", s(&report)]);
        let text = std::fs::read_to_string(&report).unwrap();
        assert!(text.contains("has no reference scores"), "{text}");
    }
}

/// Every model family trains on every new system (box and discrete actions, terminated
/// episodes), predicts and samples in its observation space, and its one-step mean beats a
/// floor on a held-out episode.
#[test]
fn every_family_trains_and_predicts_on_every_new_system() {
    use mbrl::model::{self, ModelSpec, Transitions};
    let dir = tmp();
    // Floors a little under the values measured with these seeds (lowest over the three
    // systems: ARLin 0.965, DARNN 0.962, DMDN 0.948, DARMDN 0.965, PETS 0.899, GP 0.9997,
    // VAE 0.930, RealNVP 0.916).
    let families: [(&str, &[&str], f64); 8] = [
        ("arlin", &[], 0.9),
        ("darnn", &["epochs=40"], 0.9),
        ("dmdn:3", &["epochs=40"], 0.85),
        ("darmdn:3", &["epochs=40"], 0.9),
        ("pets", &["epochs=40"], 0.8),
        ("gp", &["epochs=30"], 0.95),
        ("vae", &["epochs=40"], 0.8),
        ("realnvp", &["epochs=40"], 0.8),
    ];
    for system in NEW_SYSTEMS {
        let base = record(dir.path(), system, "6", "100", "4");
        let t = trace::read_trace(&base.with_extension("parquet"), ReadMode::Strict).unwrap();
        let data = Transitions::from_trace(&t).unwrap();
        let episodes = data.episodes();
        let held = &episodes[episodes.len() - 1..];
        let train = data.select(&data.rows_of_episodes(held, false));
        let test = data.select(&data.rows_of_episodes(held, true));
        for (name, set, floor) in families {
            let overrides: Vec<String> = set.iter().map(|s| s.to_string()).collect();
            let spec = ModelSpec::parse(name, &overrides).unwrap();
            let m =
                model::fit(&spec, &train, 1).unwrap_or_else(|e| panic!("{system} {name}: {e:#}"));
            let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
            let draws = m
                .sample(&test.observations, &test.actions, &mut rng)
                .unwrap();
            assert_eq!(draws.len(), test.observations.len(), "{system} {name}");
            assert!(draws.iter().all(|v| v.is_finite()), "{system} {name}");
            let r2 = common::one_step_r2(m.as_ref(), &test);
            eprintln!("{system} {name}: one-step R2 {r2:.4}");
            assert!(r2 > floor, "{system} {name}: one-step R2 {r2:.4} ≤ {floor}");
        }
    }
}
