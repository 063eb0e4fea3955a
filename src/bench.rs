//! Benchmarks measured side by side with a plain PyTorch-from-Python peer (`bench/*.py`),
//! in one run, on the same data and thread count. Each prints one JSON line.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use crate::model::{self, ModelSpec, TrainOptions, Transitions};
use crate::trace::csv_io;

/// The project virtualenv's Python: `$MBRL_PYTHON`, else `~/.cache/mbrl/venv/bin/python`.
pub fn default_python() -> PathBuf {
    std::env::var_os("MBRL_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/mbrl/venv/bin/python"))
        })
        .unwrap_or_else(|| PathBuf::from("python3"))
}

/// Runs a peer script and parses the one JSON line it prints.
pub fn run_peer(python: &Path, script: &Path, args: &[String]) -> Result<Value> {
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .with_context(|| format!("cannot run {} {}", python.display(), script.display()))?;
    if !out.status.success() {
        bail!(
            "peer {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().context("peer printed nothing")?;
    serde_json::from_str(line).with_context(|| format!("peer printed no JSON: {line}"))
}

/// Seconds per DARMDN(10) training epoch on the 4,500-transition training split of `csv`
/// (10 % validation), with the epoch's validation pass and schedule step included, as the
/// peer counts it.
pub fn train_seconds_per_epoch(
    csv: &Path,
    epochs: usize,
    seed: u64,
    options: &TrainOptions,
) -> Result<(f64, f64)> {
    let trace = csv_io::import(csv, "acrobot", "linear")?;
    let data = Transitions::from_trace(&trace)?;
    let spec = ModelSpec::parse("darmdn:10", &[format!("epochs={epochs}")])?;
    let started = Instant::now();
    let mut first_epoch_end = None;
    let mut last_epoch_end = started;
    let mut note = |_: model::engine::EpochProgress<'_>| {
        let now = Instant::now();
        first_epoch_end.get_or_insert(now);
        last_epoch_end = now;
    };
    let models = model::fit_many(
        &spec,
        std::slice::from_ref(&data),
        &[seed],
        options,
        &mut note,
    )?;
    let per_epoch = (last_epoch_end - started).as_secs_f64() / epochs as f64;
    let val = models[0]
        .training()
        .context("DARMDN keeps a training record")?
        .total_best_val_loss();
    Ok((per_epoch, val))
}

pub fn bench_train(
    csv: &Path,
    epochs: usize,
    threads: i32,
    python: &Path,
    peer_dir: &Path,
) -> Result<Value> {
    if epochs == 0 {
        bail!("--epochs must be at least 1");
    }
    // The same training through autograd, for the record of what the hand-written step buys.
    let autograd = TrainOptions { fused_steps: false };
    let (autograd_s, _) = train_seconds_per_epoch(csv, epochs, 0, &autograd)?;
    let (mbrl_s, val) = train_seconds_per_epoch(csv, epochs, 0, &TrainOptions::default())?;
    let peer = run_peer(
        python,
        &peer_dir.join("train_peer.py"),
        &[
            "--epochs".into(),
            epochs.to_string(),
            "--threads".into(),
            threads.to_string(),
            "--csv".into(),
            csv.display().to_string(),
        ],
    )?;
    let peer_s = peer["seconds_per_epoch"]
        .as_f64()
        .context("peer JSON lacks seconds_per_epoch")?;
    Ok(json!({
        "bench": "train",
        "model": "darmdn:10",
        "transitions": 4500,
        "epochs": epochs,
        "threads": threads,
        "mbrl_s": mbrl_s,
        "peer_s": peer_s,
        "speedup": peer_s / mbrl_s,
        "mbrl_autograd_s": autograd_s,
        "mbrl_best_val_loss": val,
        "peer_final_val_loss": peer["final_val_loss"],
    }))
}

/// Median seconds of one planning step (`planner`, 5 particles, L = 10) with a DARMDN(10)
/// trained for `train_epochs` on `csv`, from the file's first observation; iCEM and MPPI
/// carry their shifted plans from one timed step to the next, as in an episode.
pub fn plan_seconds_per_step(
    csv: &Path,
    repeats: usize,
    train_epochs: usize,
    planner: &crate::planning::PlannerSpec,
) -> Result<(f64, usize)> {
    let trace = csv_io::import(csv, "acrobot", "linear")?;
    let data = Transitions::from_trace(&trace)?;
    let spec = ModelSpec::parse("darmdn:10", &[format!("epochs={train_epochs}")])?;
    let m = model::fit(&spec, &data, 0)?;
    let system = crate::system::by_name("acrobot")?;
    let mut planner = crate::planning::Planner::new(planner.clone(), m.as_ref(), system);
    use crate::policy::Policy;
    planner.begin_episode(0);
    let start = trace.episodes[0].observations[0].clone();
    let mut action = vec![];
    for _ in 0..2 {
        action = planner.plan(&start)?;
    }
    planner.latencies.clear();
    for _ in 0..repeats {
        action = planner.plan(&start)?;
    }
    let (p50, _) = crate::planning::latency_percentiles(&planner.latencies);
    // Acrobot's actions are indices, as the peer reports them.
    Ok((p50, action[0] as usize))
}

/// The planners the PyTorch peer implements, with mbrl's default settings.
pub const PEER_PLANNERS: [&str; 3] = ["rs:100", "icem:100", "mppi:100"];

pub fn bench_plan(
    csv: &Path,
    repeats: usize,
    threads: i32,
    python: &Path,
    peer_dir: &Path,
    planner: &crate::planning::PlannerSpec,
) -> Result<Value> {
    if repeats == 0 {
        bail!("--repeats must be at least 1");
    }
    let name = planner.name();
    if !PEER_PLANNERS.contains(&name.as_str()) {
        bail!(
            "bench plan: the PyTorch peer implements {} with default settings, not {name}",
            PEER_PLANNERS.join(", ")
        );
    }
    let (mbrl_s, action) = plan_seconds_per_step(csv, repeats, 1, planner)?;
    let peer = run_peer(
        python,
        &peer_dir.join("plan_peer.py"),
        &[
            "--repeats".into(),
            repeats.to_string(),
            "--threads".into(),
            threads.to_string(),
            "--csv".into(),
            csv.display().to_string(),
            "--planner".into(),
            name.split(':').next().unwrap_or("rs").to_string(),
        ],
    )?;
    let peer_s = peer["seconds_per_step"]
        .as_f64()
        .context("peer JSON lacks seconds_per_step")?;
    Ok(json!({
        "bench": "plan",
        "model": "darmdn:10",
        "planner": name,
        "particles": 5,
        "horizon": 10,
        "threads": threads,
        "mbrl_s": mbrl_s,
        "peer_s": peer_s,
        "speedup": peer_s / mbrl_s,
        "mbrl_action": action,
        "peer_action": peer["chosen_action"],
        "peer_what": peer["what"],
    }))
}

/// One MBRL-loop epoch of raw Acrobot at each of `sizes` transitions: DARMDN(10) (with
/// `overrides`) trained from scratch on the first `sizes[k]` transitions of a seeded
/// random-policy recording (episodes of `steps`), then one `steps`-step episode planned with
/// RS(100) on it. One JSON line per size. The loop's own episodes would differ from the random
/// ones, but the epoch's cost depends on the number of transitions, not on where they come
/// from. `on_line` hears each size's line as soon as it is measured.
pub fn bench_loop(
    sizes: &[usize],
    steps: usize,
    overrides: &[String],
    seed: u64,
    on_line: &mut dyn FnMut(&Value),
) -> Result<()> {
    use crate::policy::RandomPolicy;
    use crate::rollout::run_episode;
    use crate::trace::{RunMeta, Trace};
    let system = crate::system::by_name("acrobot")?;
    let spec = ModelSpec::parse("darmdn:10", overrides)?;
    let planner = crate::planning::PlannerSpec::parse("rs:100")?;
    let largest = sizes.iter().copied().max().context("no --sizes")?;
    if sizes.contains(&0) || steps == 0 {
        bail!("--sizes and --steps must be at least 1");
    }
    let mut episodes = vec![];
    let mut policy = RandomPolicy::new(&system.spec().action);
    for index in 0..largest.div_ceil(steps) {
        episodes.push(run_episode(
            system,
            &mut policy,
            seed,
            index as u32,
            1,
            steps,
        )?);
    }
    for &n in sizes {
        let trace = Trace {
            meta: RunMeta::new(system.name(), "random", Some(seed), steps),
            episodes: episodes[..n.div_ceil(steps)].to_vec(),
        };
        let all = Transitions::from_trace(&trace)?;
        let data = all.select(&(0..n).collect::<Vec<_>>());
        let started = Instant::now();
        let m = model::fit(&spec, &data, seed)?;
        let train_s = started.elapsed().as_secs_f64();
        let epochs_run = m.training().map_or(0, |t| t.history.len());
        // Equal between two settings means equal kept weights (same epochs up to the best).
        let best_val_loss = m.training().map(model::TrainingInfo::total_best_val_loss);
        let mut p = crate::planning::Planner::new(planner.clone(), m.as_ref(), system);
        let started = Instant::now();
        let e = run_episode(system, &mut p, seed, episodes.len() as u32, 2, steps)?;
        let plan_s = started.elapsed().as_secs_f64();
        on_line(&json!({
            "bench": "loop",
            "model": spec.name.to_string(),
            "overrides": overrides,
            "planner": planner.name(),
            "transitions": n,
            "steps": steps,
            "train_s": train_s,
            "plan_s": plan_s,
            "epoch_s": train_s + plan_s,
            "train_epochs_run": epochs_run,
            "best_val_loss": best_val_loss,
            "mean_reward": e.mean_reward(),
        }));
    }
    Ok(())
}
