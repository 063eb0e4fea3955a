//! Benchmarks measured side by side with a plain PyTorch-from-Python peer (`bench/*.py`),
//! in one run, on the same data and thread count. Each prints one JSON line.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use crate::metrics::health::HealthPolicy;
use crate::model::{self, ModelSpec, TrainOptions, Transitions};
use crate::trace::csv_io;

pub(crate) mod loop_ab;

/// The project virtualenv's Python: `$MBRL_PYTHON`, else `~/.cache/mbrl/venv/bin/python`.
pub(crate) fn default_python() -> PathBuf {
    std::env::var_os("MBRL_PYTHON")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/mbrl/venv/bin/python"))
        })
        .unwrap_or_else(|| PathBuf::from("python3"))
}

/// Runs a peer script and parses the one JSON line it prints.
pub(crate) fn run_peer(python: &Path, script: &Path, args: &[String]) -> Result<Value> {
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
pub(crate) fn train_seconds_per_epoch(
    csv: &Path,
    epochs: usize,
    seed: u64,
    options: &TrainOptions,
) -> Result<(f64, f64)> {
    let trace = csv_io::import(csv, &crate::system::acrobot::Acrobot, "linear")?;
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

pub(crate) fn bench_train(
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
    let autograd = TrainOptions {
        fused_steps: false,
        ..TrainOptions::default()
    };
    let (autograd_s, _) = train_seconds_per_epoch(csv, epochs, 0, &autograd)?;
    // The GPU path's code (libtorch operations only) on this process's device: on the CPU,
    // what running it there would cost against the hand-written kernels.
    let libtorch_only = TrainOptions {
        libtorch_only: true,
        ..TrainOptions::default()
    };
    let (libtorch_only_s, _) = train_seconds_per_epoch(csv, epochs, 0, &libtorch_only)?;
    let (mbrl_s, val) = train_seconds_per_epoch(csv, epochs, 0, &TrainOptions::default())?;
    let device = model::device::name(model::device::current());
    // The peer trains where mbrl does.
    let peer_device = if device == "cpu" { "cpu" } else { "cuda" };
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
            "--device".into(),
            peer_device.into(),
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
        "device": device,
        "mbrl_s": mbrl_s,
        "peer_s": peer_s,
        "speedup": peer_s / mbrl_s,
        "mbrl_autograd_s": autograd_s,
        "mbrl_libtorch_only_s": libtorch_only_s,
        "mbrl_best_val_loss": val,
        "peer_final_val_loss": peer["final_val_loss"],
    }))
}

/// Median seconds of one planning step (`planner`, 5 particles, L = 10) with a DARMDN(10)
/// trained for `train_epochs` on `csv`, from the file's first observation; iCEM and MPPI
/// carry their shifted plans from one timed step to the next, as in an episode.
pub(crate) fn plan_seconds_per_step(
    csv: &Path,
    repeats: usize,
    train_epochs: usize,
    planner: &crate::planning::PlannerSpec,
) -> Result<(f64, usize)> {
    let trace = csv_io::import(csv, &crate::system::acrobot::Acrobot, "linear")?;
    let data = Transitions::from_trace(&trace)?;
    let spec = ModelSpec::parse("darmdn:10", &[format!("epochs={train_epochs}")])?;
    let m = model::fit(&spec, &data, 0)?;
    let system: &'static dyn crate::system::System = &crate::system::acrobot::Acrobot;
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
pub(crate) const PEER_PLANNERS: [&str; 3] = ["rs:100", "icem:100", "mppi:100"];

pub(crate) fn bench_plan(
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
pub(crate) fn bench_loop(
    sizes: &[usize],
    steps: usize,
    overrides: &[String],
    seed: u64,
    warm_start: Option<usize>,
    on_line: &mut dyn FnMut(&Value),
) -> Result<()> {
    use crate::policy::RandomPolicy;
    use crate::rollout::run_episode;
    use crate::trace::{RunMeta, Trace};
    let system: &'static dyn crate::system::System = &crate::system::acrobot::Acrobot;
    let spec = ModelSpec::parse("darmdn:10", overrides)?;
    let planner = crate::planning::PlannerSpec::parse("rs:100")?;
    let largest = sizes.iter().copied().max().context("no --sizes")?;
    if sizes.contains(&0) || steps == 0 {
        bail!("--sizes and --steps must be at least 1");
    }
    if warm_start.is_some() && sizes.iter().any(|&n| n <= steps) {
        bail!("--warm-start needs every size above --steps (the earlier epoch trains on size − steps)");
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
    let trace = Trace {
        meta: RunMeta::new(system, "random", Some(seed), steps),
        episodes: episodes.clone(),
    };
    let all = Transitions::from_trace(&trace)?;
    let first = |n: usize| all.select(&(0..n).collect::<Vec<_>>());
    // Trains (timed), plans one episode (timed) and prints the line of one protocol.
    let mut measure = |n: usize,
                       protocol: &str,
                       fit: &mut dyn FnMut() -> Result<Box<dyn model::SystemModel>>|
     -> Result<()> {
        let started = Instant::now();
        let m = fit()?;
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
            "protocol": protocol,
            "model": spec.name.to_string(),
            "overrides": overrides,
            "planner": planner.name(),
            "transitions": n,
            "steps": steps,
            "train_s": train_s,
            "plan_s": plan_s,
            "epoch_s": train_s + plan_s,
            "train_epochs_run": epochs_run,
            "workers": crate::model::workers::workers(),
            "best_val_loss": best_val_loss,
            "mean_reward": e.mean_reward(),
        }));
        Ok(())
    };
    for &n in sizes {
        let data = first(n);
        // As the loop fits: health-checked, so the warm start beside it pays the same check.
        measure(n, "from_scratch", &mut || {
            crate::metrics::health::fit_one_checked(
                &spec,
                &data,
                seed,
                &TrainOptions::default(),
                HealthPolicy::TIMING,
                "",
                &mut |_| {},
            )
        })?;
        let Some(budget) = warm_start else { continue };
        // The loop's warm start at n transitions: the previous epoch's model (trained, not
        // timed, on the first n − steps transitions) saved, read back and trained on.
        let models = std::env::temp_dir().join(format!("mbrl-bench-loop-{}", std::process::id()));
        std::fs::create_dir_all(&models)
            .with_context(|| format!("{}: cannot create", models.display()))?;
        let fit = |data: &Transitions, epoch: usize| {
            let warm = crate::mbrl_loop::WarmStart {
                epochs: budget,
                lr: None,
                from: crate::mbrl_loop::FIRST_WARM_EPOCH,
            };
            crate::mbrl_loop::fit_epoch_model(
                &spec,
                data,
                seed,
                epoch,
                &models,
                Some(warm),
                HealthPolicy::TIMING,
            )
        };
        let previous = fit(&first(n - steps), 2)?;
        previous.save(&models.join(crate::mbrl_loop::epoch_model_name(2)))?;
        let measured = measure(n, "warm_start", &mut || fit(&data, 3));
        let _ = std::fs::remove_dir_all(&models);
        measured?;
    }
    Ok(())
}

/// The static side of the warm-start comparison, on a warm-started loop run's own data: at
/// each of `epochs` and for each seed, the model the run planned with (warm-started, read
/// from `models/`) beside a model trained from scratch on the same rows (the same stable
/// split and fit seed, the preset's budget). Both are scored on their validation rows (the
/// best validation loss) and on the episode that epoch then ran, which neither saw: one
/// JSON line per (seed, epoch).
pub(crate) fn bench_warm_start_static(
    run: &Path,
    epochs: &[usize],
    refit_lr: Option<f64>,
    scratch_overrides: &[String],
    on_line: &mut dyn FnMut(&Value),
) -> Result<()> {
    use crate::mbrl_loop::{epoch_model_name, read_config, seed_dir};
    use crate::trace::{ReadMode, Trace};
    let resolved = read_config(run)?
        .resolve()
        .with_context(|| run.display().to_string())?;
    let config = &resolved.config;
    let Some(run_warm) = config.warm() else {
        bail!(
            "{}: not a warm-started run (its run.json has no warm_start)",
            run.display()
        );
    };
    let spec = &resolved.model;
    // The from-scratch side may differ from the run's model only by the extra overrides.
    let scratch_spec = ModelSpec::parse(
        &config.model,
        &[config.overrides.as_slice(), scratch_overrides].concat(),
    )?;
    for &seed in &config.seeds {
        let dir = seed_dir(run, seed);
        let mcap = dir.join("trace.mcap");
        let trace = crate::trace::mcap_io::read(&mcap, ReadMode::Strict)
            .with_context(|| mcap.display().to_string())?;
        for &epoch in epochs {
            if epoch < 3 || epoch > trace.episodes.len() {
                bail!(
                    "{}: epoch {epoch} is not a warm-started epoch of this seed (3..={})",
                    dir.display(),
                    trace.episodes.len()
                );
            }
            let before = |episodes: &[crate::trace::Episode]| -> Result<Transitions> {
                Transitions::from_trace(&Trace {
                    meta: trace.meta.clone(),
                    episodes: episodes.to_vec(),
                })
            };
            let seen = before(&trace.episodes[..epoch - 1])?;
            let next = before(&trace.episodes[epoch - 1..epoch])?;
            let warm = model::load(&dir.join("models").join(epoch_model_name(epoch)))?;
            // From scratch on the same rows: the loop's fit seed for this epoch and its
            // stable split (so both validation losses are on the same rows), the preset's
            // budget unless `scratch_overrides` changes it.
            let started = Instant::now();
            let scratch = model::fit_many(
                &scratch_spec,
                std::slice::from_ref(&seen),
                &[crate::seeds::derive_seed(seed, epoch as u64)],
                &TrainOptions {
                    split: model::SplitRule::Stable { key: seed },
                    ..TrainOptions::default()
                },
                &mut |_| {},
            )?
            .remove(0);
            let scratch_s = started.elapsed().as_secs_f64();
            let side = |m: &dyn model::SystemModel, train_s: f64| -> Result<Value> {
                let info = m
                    .training()
                    .context("a trained model has a training record")?;
                let lr = match m.predictive(&next)? {
                    model::Predictive::Exact(c) | model::Predictive::Kde(c) => {
                        let truth = columns_of(&next.next, next.observation_dim);
                        crate::metrics::density_scores(&c, &truth).1.lr
                    }
                    model::Predictive::None => f64::NAN,
                };
                let mean = m.predict_mean(&next.observations, &next.actions)?;
                let d = next.observation_dim;
                let (pred, truth) = (columns_of(&mean, d), columns_of(&next.next, d));
                let r2 = pred
                    .iter()
                    .zip(&truth)
                    .map(|(p, t)| crate::metrics::r2(p, t))
                    .sum::<f64>()
                    / d as f64;
                Ok(json!({
                    "best_val_loss": info.total_best_val_loss(),
                    "epochs_run": info.history.len(),
                    "train_s": train_s,
                    "next_episode_lr": lr,
                    "next_episode_r2": r2,
                }))
            };
            let warm_s = warm.training().map_or(0.0, |t| t.train_seconds);
            // The same warm start again, from the previous epoch's saved model on the same
            // rows, at another initial learning rate.
            let refit = match refit_lr {
                Some(lr) => {
                    let started = Instant::now();
                    let m = crate::mbrl_loop::fit_epoch_model(
                        spec,
                        &seen,
                        seed,
                        epoch,
                        &dir.join("models"),
                        Some(crate::mbrl_loop::WarmStart {
                            lr: Some(lr),
                            ..run_warm
                        }),
                        HealthPolicy::TIMING,
                    )?;
                    let mut v = side(m.as_ref(), started.elapsed().as_secs_f64())?;
                    v["lr"] = json!(lr);
                    Some(v)
                }
                None => None,
            };
            on_line(&json!({
                "bench": "warm_start_static",
                "run": run.display().to_string(),
                "model": config.model,
                "seed": seed,
                "epoch": epoch,
                "transitions": seen.len(),
                "warm_start": side(warm.as_ref(), warm_s)?,
                "from_scratch": side(scratch.as_ref(), scratch_s)?,
                "from_scratch_overrides": scratch_overrides,
                "warm_start_refit": refit,
            }));
        }
    }
    Ok(())
}

/// Row-major n × d values as d columns.
fn columns_of(rows: &[f64], d: usize) -> Vec<Vec<f64>> {
    (0..d)
        .map(|j| rows.iter().skip(j).step_by(d).copied().collect())
        .collect()
}
