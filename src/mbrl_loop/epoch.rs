//! One seed of the loop, epoch by epoch: the random first episode, then fit (from scratch
//! or warm-started), plan and record, every result on disk before the next epoch starts.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use super::config::{LoopRun, WarmStart};
use super::epoch_table::{read_epoch_rows, write_epoch_rows, EpochRow};
use super::run_folder::{epoch_model_name, existing_episodes, seed_dir, seed_lock_name};
use crate::metrics::health;
use crate::model::{self, Constrained, ModelSpec, Transitions};
use crate::planning::{latency_percentiles, Planner};
use crate::policy::RandomPolicy;
use crate::rollout::run_episode;
use crate::seeds::derive_seed;
use crate::trace::futures_io::{FuturesWriter, LoggedFuture};
use crate::trace::{self, RunMeta, Trace};

/// CPU seconds (user + system) this process has used so far, all threads together.
pub fn process_cpu_seconds() -> f64 {
    // SAFETY: getrusage fills the struct it is given; RUSAGE_SELF is always valid.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return f64::NAN;
    }
    let seconds = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    seconds(usage.ru_utime) + seconds(usage.ru_stime)
}

/// The health record in a saved model's sidecar, if it has one.
fn health_of(sidecar: Option<&model::store::Sidecar>) -> Option<&model::FitHealth> {
    sidecar?.training.as_ref()?.health.as_ref()
}

/// Trains the model of one epoch: from scratch, or, with a warm start of `budget` epochs,
/// from the previous epoch's model saved in `models` (read back from disk, so that a resumed
/// run starts where an uninterrupted one would). The fits of a warm-started run before its
/// `from` epoch train from scratch with the preset's budget (and the stable split).
pub fn fit_epoch_model(
    spec: &ModelSpec,
    data: &Transitions,
    seed: u64,
    epoch: usize,
    models: &Path,
    warm_start: Option<WarmStart>,
    policy: health::HealthPolicy,
) -> Result<Box<dyn model::SystemModel>> {
    let fit_seed = derive_seed(seed, epoch as u64);
    let label = format!("epoch {epoch}");
    let Some(warm) = warm_start else {
        let options = model::TrainOptions::default();
        return health::fit_one_checked(
            spec,
            data,
            fit_seed,
            &options,
            policy,
            &label,
            &mut |_| {},
        );
    };
    let mut options = model::TrainOptions {
        split: model::SplitRule::Stable { key: seed },
        ..model::TrainOptions::default()
    };
    let mut spec = spec.clone();
    if epoch >= warm.from {
        let previous = models.join(epoch_model_name(epoch - 1));
        let weights = model::starting_weights(&previous, &spec, data.system.name())?;
        options.initial = Some(std::rc::Rc::new(weights));
        spec.config.set_engine_epochs(warm.epochs);
        if let Some(lr) = warm.lr {
            spec.config.set_engine_lr(lr);
        }
    }
    health::fit_one_checked(&spec, data, fit_seed, &options, policy, &label, &mut |_| {})
}

/// Runs (or resumes) one seed to the end. `on_epoch` sees every finished epoch's row.
pub fn run_seed(
    run: &Path,
    resolved: &LoopRun,
    seed: u64,
    on_epoch: &mut dyn FnMut(&EpochRow),
) -> Result<Vec<EpochRow>> {
    let LoopRun {
        config,
        system,
        model: spec,
        planner: planner_spec,
    } = resolved;
    let system = *system;
    let dir = seed_dir(run, seed);
    std::fs::create_dir_all(dir.join("models"))
        .with_context(|| format!("{}: cannot create", dir.display()))?;
    let _lock = crate::output::Lock::acquire(&seed_lock_name(&dir))?;
    let mut episodes = existing_episodes(&dir, system.name())?;
    if episodes.len() > config.epochs {
        bail!(
            "{}: holds {} epochs, the run asks for {}",
            dir.display(),
            episodes.len(),
            config.epochs
        );
    }
    let mut rows = read_epoch_rows(&dir.join("epochs.parquet"))?;
    rows.retain(|r| r.epoch <= episodes.len());
    // A kill between writing the trace and the statistics leaves an episode without its
    // row: rebuild it from the episode and the epoch's saved model (latency is not kept).
    for (i, e) in episodes.iter().enumerate() {
        let epoch = i + 1;
        if rows.iter().any(|r| r.epoch == epoch) {
            continue;
        }
        // The saved model's sidecar holds its training time and losses.
        let sidecar = model::store::read_sidecar(&dir.join("models").join(epoch_model_name(epoch)))
            .ok()
            .filter(|_| epoch > 1);
        rows.push(EpochRow {
            train_s: sidecar.as_ref().map(|s| s.train_seconds),
            val_loss: sidecar
                .as_ref()
                .and_then(|s| s.training.as_ref())
                .map(model::TrainingInfo::total_best_val_loss),
            fit_retries: health_of(sidecar.as_ref()).map(|h| h.retries() as i64),
            fit_unhealthy: health_of(sidecar.as_ref()).map(|h| h.kept_unhealthy),
            ..EpochRow::of_episode(seed, epoch, e.mean_reward(), epoch * config.steps)
        });
    }
    rows.sort_by_key(|r| r.epoch);
    write_epoch_rows(&rows, &dir.join("epochs.parquet"))?;
    let mut plans = if config.log_plans {
        let mut meta = RunMeta::new(system, &config.planner, Some(seed), config.steps);
        meta.extra.insert("model".into(), config.model.clone());
        let name = format!("plans_from_epoch_{}.mcap", episodes.len() + 1);
        Some(FuturesWriter::create(&dir.join(name), system, &meta)?)
    } else {
        None
    };
    for epoch in episodes.len() + 1..=config.epochs {
        let index = (epoch - 1) as u32;
        let (episode, row) = if epoch == 1 {
            let mut random = RandomPolicy::new(&system.spec().action);
            let e = run_episode(system, &mut random, seed, index, epoch as i64, config.steps)
                .with_context(|| format!("{}: epoch {epoch}", dir.display()))?;
            // Episodes of terminating systems can end early: count the steps taken.
            let row = EpochRow::of_episode(seed, epoch, e.mean_reward(), e.steps());
            (e, row)
        } else {
            let so_far = Trace {
                meta: RunMeta::new(system, "loop", Some(seed), config.steps),
                episodes: episodes.clone(),
            };
            let data = Transitions::from_trace(&so_far)?;
            let cpu_started = process_cpu_seconds();
            let started = Instant::now();
            let m = fit_epoch_model(
                spec,
                &data,
                seed,
                epoch,
                &dir.join("models"),
                config.warm(),
                config.health(),
            )
            .with_context(|| format!("{}: epoch {epoch}: training {}", dir.display(), spec.name))?;
            let train_s = started.elapsed().as_secs_f64();
            m.save(&dir.join("models").join(epoch_model_name(epoch)))?;
            let val_loss = m.training().map(model::TrainingInfo::total_best_val_loss);
            let fit_health = m.training().and_then(|t| t.health.clone());
            let wrapped = Constrained::new(m.as_ref(), system, config.wrap_angles)
                .clipped(system, config.clip_observations);
            let mut planner = Planner::new(planner_spec.clone(), &wrapped, system);
            planner.keep_plans = plans.is_some();
            let e = run_episode(
                system,
                &mut planner,
                seed,
                index,
                epoch as i64,
                config.steps,
            )
            .with_context(|| format!("{}: epoch {epoch}: planning", dir.display()))?;
            if let Some(log) = plans.as_mut() {
                for (t, (start, path, actions)) in planner.plans.drain(..).enumerate() {
                    let mut observations = vec![start];
                    observations.extend(path);
                    log.write(&LoggedFuture {
                        model: config.model.clone(),
                        fold: epoch as u32,
                        split: "plan".into(),
                        start_episode: index,
                        start_step: t as u32,
                        index: 0,
                        observations,
                        actions,
                    })?;
                }
                log.flush()?;
            }
            let (p50, p95) = latency_percentiles(&planner.latencies);
            let row = EpochRow {
                seed,
                epoch,
                mean_reward: e.mean_reward(),
                steps_so_far: episodes.iter().map(|e| e.steps()).sum::<usize>() + e.steps(),
                train_s: Some(train_s),
                val_loss,
                plan_p50_s: Some(p50),
                plan_p95_s: Some(p95),
                cpu_s: Some(process_cpu_seconds() - cpu_started).filter(|s| s.is_finite()),
                fit_retries: fit_health.as_ref().map(|h| h.retries() as i64),
                fit_unhealthy: fit_health.as_ref().map(|h| h.kept_unhealthy),
            };
            (e, row)
        };
        episodes.push(episode);
        // Trace first (the source of truth), then the statistics.
        let meta = RunMeta::new(system, &config.planner, Some(seed), config.steps);
        trace::write_trace(
            &Trace {
                meta,
                episodes: episodes.clone(),
            },
            &dir.join("trace"),
        )?;
        rows.push(row.clone());
        write_epoch_rows(&rows, &dir.join("epochs.parquet"))?;
        on_epoch(&row);
    }
    if let Some(p) = plans {
        p.finish()?;
    }
    Ok(rows)
}
