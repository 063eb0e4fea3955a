//! The MBRL loop: epoch 1 runs the random policy; every later epoch trains the model from
//! scratch on all transitions so far and runs the planner with it on the real system.
//!
//! Everything is on disk as it happens and a run can be resumed after any kill: per seed,
//! the trace holds the complete episodes (rewritten atomically after each epoch), each
//! epoch's model is saved, and `epochs.parquet` holds the per-epoch statistics. The trace is
//! the source of truth on resume; training and planning are seeded per (seed, epoch), so a
//! resumed run continues exactly as an uninterrupted one would.

pub mod metrics;
pub mod pool;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::metrics::health;
use crate::model::{self, ModelSpec, Transitions};
use crate::model::{ClipObservations, Constrained, WrapAngles};
use crate::planning::{latency_percentiles, Planner, PlannerSpec};
use crate::policy::RandomPolicy;
use crate::rollout::{progress_bar, run_episode};
use crate::seeds::derive_seed;
use crate::system;
use crate::trace::futures_io::{FuturesWriter, LoggedFuture};
use crate::trace::{self, Episode, ReadMode, RunMeta, Trace};

/// The run's definition, saved as `run.json`; `--resume` reads it back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopConfig {
    pub system: String,
    pub model: String,
    pub overrides: Vec<String>,
    pub planner: String,
    pub epochs: usize,
    pub steps: usize,
    pub seeds: Vec<u64>,
    pub log_plans: bool,
    /// Whether the planner's predicted angles are wrapped (runs from before the option have
    /// none in their run.json: `auto`, which is what they did).
    #[serde(default)]
    pub wrap_angles: WrapAngles,
    /// Whether the planner's predicted bounded observables are clipped (absent: off, what
    /// runs before the option did).
    #[serde(default, skip_serializing_if = "ClipObservations::is_off")]
    pub clip_observations: ClipObservations,
    /// Warm start: every fit after the first starts from the previous epoch's saved weights
    /// and trains for this many epochs; all fits split their rows stably. None (and runs from
    /// before the option) train from scratch, the paper's protocol.
    #[serde(default)]
    pub warm_start: Option<usize>,
    /// The initial learning rate of the warm-started fits (None: the preset's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start_lr: Option<f64>,
    /// The first epoch whose fit warm-starts; the fits before it train from scratch with the
    /// preset's budget (None: 3, right after the first fit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start_from: Option<usize>,
    /// Fits an epoch's model may take when its health check fails (`metrics::health`);
    /// absent: the default, which runs from before the check also get.
    #[serde(
        default = "health::default_attempts",
        skip_serializing_if = "is_default_fit_attempts"
    )]
    pub fit_attempts: usize,
    /// Plan with the last attempt of a fit that never passed its check (marked in
    /// `epochs.parquet`) instead of stopping the seed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub keep_unhealthy: bool,
}

fn is_default_fit_attempts(n: &usize) -> bool {
    *n == health::DEFAULT_ATTEMPTS
}

/// How the fits from epoch `from` on start: from the previous epoch's model, for `epochs`
/// epochs, at `lr` (None: the preset's learning rate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarmStart {
    pub epochs: usize,
    pub lr: Option<f64>,
    pub from: usize,
}

/// The first epoch that can warm-start: epoch 1 is random and epoch 2's fit is the first.
pub const FIRST_WARM_EPOCH: usize = 3;

impl LoopConfig {
    /// How the run's fits are health-checked.
    pub fn health(&self) -> health::HealthPolicy {
        health::HealthPolicy {
            attempts: self.fit_attempts,
            keep_unhealthy: self.keep_unhealthy,
        }
    }

    /// The run's warm start, if it has one.
    pub fn warm(&self) -> Option<WarmStart> {
        self.warm_start.map(|epochs| WarmStart {
            epochs,
            lr: self.warm_start_lr,
            from: self.warm_start_from.unwrap_or(FIRST_WARM_EPOCH),
        })
    }

    pub fn validate(&self) -> Result<()> {
        if let Some(lr) = self.warm_start_lr {
            if self.warm_start.is_none() {
                bail!("--warm-start-lr needs --warm-start");
            }
            if !(lr > 0.0 && lr.is_finite()) {
                bail!("--warm-start-lr must be positive, got {lr}");
            }
        }
        if let Some(from) = self.warm_start_from {
            if self.warm_start.is_none() {
                bail!("--warm-start-from needs --warm-start");
            }
            if from < FIRST_WARM_EPOCH {
                bail!(
                    "--warm-start-from must be at least {FIRST_WARM_EPOCH} (epoch 1 is random, epoch 2 is the first fit), got {from}"
                );
            }
        }
        if let Some(why) = system::by_name(&self.system)?.planning_refused() {
            bail!("the loop plans with a learned model: {why}");
        }
        let spec = ModelSpec::parse(&self.model, &self.overrides)?;
        let planner = PlannerSpec::parse(&self.planner)?;
        if planner.on_true_dynamics {
            bail!(
                "the loop plans with its learned model: use rs:N, cem:N, icem:N or mppi:N, not {}",
                self.planner
            );
        }
        if let Some(budget) = self.warm_start {
            if !spec.config.family().trains_by_gradient() {
                bail!(
                    "--warm-start needs a model trained by gradient steps (darmdn, darnn, dmdn, pets, vae, realnvp), not {}",
                    self.model
                );
            }
            if budget == 0 {
                bail!("--warm-start needs at least 1 training epoch");
            }
        }
        if self.epochs < 2 {
            bail!(
                "--epochs must be at least 2 (epoch 1 is the random policy), got {}",
                self.epochs
            );
        }
        if self.steps == 0 || self.seeds.is_empty() {
            bail!("--steps and --seeds must not be empty");
        }
        Ok(())
    }
}

/// One row of `epochs.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpochRow {
    pub seed: u64,
    pub epoch: usize,
    pub mean_reward: f64,
    pub steps_so_far: usize,
    pub train_s: Option<f64>,
    pub val_loss: Option<f64>,
    pub plan_p50_s: Option<f64>,
    pub plan_p95_s: Option<f64>,
    /// The process's CPU time for the epoch (training, planning, the episode), in seconds:
    /// its cost in core-seconds, which neither other jobs on the machine nor a paused
    /// process inflate, unlike the wall-clock `train_s`. None for the random epoch, for
    /// rows rebuilt after a kill, and in files written before the column existed.
    pub cpu_s: Option<f64>,
    /// How many times the epoch's fit was retried after failing its health check; None for
    /// the random epoch and in files written before the column existed.
    pub fit_retries: Option<i64>,
    /// True when the epoch planned with a fit that never passed its check
    /// (`--keep-unhealthy`); None where `fit_retries` is.
    pub fit_unhealthy: Option<bool>,
}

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

pub fn seed_dir(run: &Path, seed: u64) -> PathBuf {
    run.join(format!("seed_{seed}"))
}

fn config_path(run: &Path) -> PathBuf {
    run.join("run.json")
}

pub fn read_config(run: &Path) -> Result<LoopConfig> {
    let p = config_path(run);
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("{}: not a loop run folder (no run.json)", run.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: unreadable", p.display()))
}

/// Creates the run folder (or checks that an existing one has the same definition).
pub fn prepare(run: &Path, config: &LoopConfig) -> Result<()> {
    config.validate()?;
    if config_path(run).exists() {
        let existing = read_config(run)?;
        if existing != *config {
            bail!(
                "{}: already holds a run of {} / {} / {} on {}; use --resume or another --out",
                run.display(),
                existing.model,
                existing.planner,
                existing.system,
                existing.system
            );
        }
        return Ok(());
    }
    std::fs::create_dir_all(run).with_context(|| format!("{}: cannot create", run.display()))?;
    write_atomic(
        &config_path(run),
        serde_json::to_string_pretty(config)?.as_bytes(),
    )
}

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::output::write_bytes(path, bytes)
}

/// The name whose advisory lock (`SEED_DIR/.seed.lock`, see `crate::output::Lock`) marks a
/// seed folder as being run, so that a second `mbrl loop` on the same folder (a second
/// terminal, a script run twice) stops instead of interleaving episodes. The kernel drops
/// the lock when its process ends, however it ends.
fn seed_lock_name(seed_dir: &Path) -> PathBuf {
    seed_dir.join("seed")
}

/// The process that is running a seed folder now, if any: a seed with fewer epochs than
/// planned is either being run or was stopped and waits for `--resume`.
pub fn running_pid(seed_dir: &Path) -> Option<u32> {
    crate::output::Lock::holder(&seed_lock_name(seed_dir))
}

/// The complete episodes a seed has so far (none for a new run). The MCAP is the seed's
/// source of truth: if a kill came between the renames of the trace pair, its Parquet
/// mirror is one epoch behind, and is rewritten here from the MCAP.
fn existing_episodes(dir: &Path, system: &str) -> Result<Vec<Episode>> {
    let mcap = dir.join("trace.mcap");
    if !mcap.exists() {
        return Ok(vec![]);
    }
    let trace = trace::mcap_io::read(&mcap, ReadMode::Strict)
        .with_context(|| mcap.display().to_string())?;
    if trace.meta.system != system {
        bail!(
            "{}: trace is of system '{}', expected '{system}'",
            mcap.display(),
            trace.meta.system
        );
    }
    let parquet = dir.join("trace.parquet");
    if trace::parquet_io::recorded_hash(&parquet) != Some(trace.content_hash()) {
        trace::write_trace(&trace, &dir.join("trace"))?;
    }
    Ok(trace.episodes)
}

/// The health record in a saved model's sidecar, if it has one.
fn health_of(sidecar: Option<&model::store::Sidecar>) -> Option<&model::FitHealth> {
    sidecar?.training.as_ref()?.health.as_ref()
}

/// The file stem of the model an epoch planned with, in the seed's `models` folder.
pub fn epoch_model_name(epoch: usize) -> String {
    format!("epoch_{epoch:03}")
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
        let weights = model::starting_weights(&previous, &spec, &data.system)?;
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
    config: &LoopConfig,
    seed: u64,
    on_epoch: &mut dyn FnMut(&EpochRow),
) -> Result<Vec<EpochRow>> {
    let system = system::by_name(&config.system)?;
    let spec = ModelSpec::parse(&config.model, &config.overrides)?;
    let planner_spec = PlannerSpec::parse(&config.planner)?;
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
            seed,
            epoch,
            mean_reward: e.mean_reward(),
            steps_so_far: epoch * config.steps,
            train_s: sidecar.as_ref().map(|s| s.train_seconds),
            val_loss: sidecar
                .as_ref()
                .and_then(|s| s.training.as_ref())
                .map(model::TrainingInfo::total_best_val_loss),
            plan_p50_s: None,
            plan_p95_s: None,
            cpu_s: None,
            fit_retries: health_of(sidecar.as_ref()).map(|h| h.retries() as i64),
            fit_unhealthy: health_of(sidecar.as_ref()).map(|h| h.kept_unhealthy),
        });
    }
    rows.sort_by_key(|r| r.epoch);
    write_epoch_rows(&rows, &dir.join("epochs.parquet"))?;
    let mut plans = if config.log_plans {
        let mut meta = RunMeta::new(system.name(), &config.planner, Some(seed), config.steps);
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
            let row = EpochRow {
                seed,
                epoch,
                mean_reward: e.mean_reward(),
                // Episodes of terminating systems can end early: count the steps taken.
                steps_so_far: e.steps(),
                train_s: None,
                val_loss: None,
                plan_p50_s: None,
                plan_p95_s: None,
                cpu_s: None,
                fit_retries: None,
                fit_unhealthy: None,
            };
            (e, row)
        } else {
            let so_far = Trace {
                meta: RunMeta::new(system.name(), "loop", Some(seed), config.steps),
                episodes: episodes.clone(),
            };
            let data = Transitions::from_trace(&so_far)?;
            let cpu_started = process_cpu_seconds();
            let started = Instant::now();
            let m = fit_epoch_model(
                &spec,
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
        let meta = RunMeta::new(system.name(), &config.planner, Some(seed), config.steps);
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

/// Runs every seed of the run (one after another, or `jobs` child processes at a time; each
/// seed is reproducible on its own either way), then merges the per-seed statistics into
/// `RUN/epochs.parquet`.
pub fn run_all(
    run: &Path,
    config: &LoopConfig,
    jobs: usize,
    child_args: &[String],
) -> Result<Vec<EpochRow>> {
    if jobs > 1 && config.seeds.len() > 1 {
        let tasks: Vec<pool::SeedTask> = config
            .seeds
            .iter()
            .map(|&seed| pool::SeedTask {
                dir: run.to_path_buf(),
                seed,
                log: None,
            })
            .collect();
        let mut failed = None;
        pool::run(
            &tasks,
            jobs,
            child_args,
            pool::OnFailure::StopAll,
            &mut |i, outcome| {
                if let Err(why) = outcome {
                    failed.get_or_insert((tasks[i].seed, why));
                }
            },
        )?;
        if let Some((seed, why)) = failed {
            bail!("{}: seed {seed} failed: {why}", run.display());
        }
    } else {
        for &seed in &config.seeds {
            let bar = progress_bar(config.epochs as u64, "epochs");
            bar.set_message(format!("seed {seed}"));
            run_seed(run, config, seed, &mut |row| {
                bar.set_position(row.epoch as u64);
                bar.set_message(format!("seed {seed}: MR {:.3}", row.mean_reward));
            })?;
            bar.finish_and_clear();
        }
    }
    let mut all = vec![];
    for &seed in &config.seeds {
        all.extend(read_epoch_rows(
            &seed_dir(run, seed).join("epochs.parquet"),
        )?);
    }
    write_epoch_rows(&all, &run.join("epochs.parquet"))?;
    Ok(all)
}

fn epoch_schema() -> arrow::datatypes::SchemaRef {
    use arrow::datatypes::{DataType, Field, Schema};
    std::sync::Arc::new(Schema::new(vec![
        Field::new("seed", DataType::Int64, false),
        Field::new("epoch", DataType::Int64, false),
        Field::new("mean_reward", DataType::Float64, false),
        Field::new("steps_so_far", DataType::Int64, false),
        Field::new("train_s", DataType::Float64, true),
        Field::new("val_loss", DataType::Float64, true),
        Field::new("plan_p50_s", DataType::Float64, true),
        Field::new("plan_p95_s", DataType::Float64, true),
        Field::new("cpu_s", DataType::Float64, true),
        Field::new("fit_retries", DataType::Int64, true),
        Field::new("fit_unhealthy", DataType::Boolean, true),
    ]))
}

pub fn write_epoch_rows(rows: &[EpochRow], path: &Path) -> Result<()> {
    use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch};
    use std::sync::Arc;
    let ints = |f: fn(&EpochRow) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(f)))
    };
    let opt = |f: fn(&EpochRow) -> Option<f64>| -> ArrayRef {
        Arc::new(Float64Array::from_iter(rows.iter().map(f)))
    };
    let batch = RecordBatch::try_new(
        epoch_schema(),
        vec![
            ints(|r| r.seed as i64),
            ints(|r| r.epoch as i64),
            Arc::new(Float64Array::from_iter_values(
                rows.iter().map(|r| r.mean_reward),
            )),
            ints(|r| r.steps_so_far as i64),
            opt(|r| r.train_s),
            opt(|r| r.val_loss),
            opt(|r| r.plan_p50_s),
            opt(|r| r.plan_p95_s),
            opt(|r| r.cpu_s),
            Arc::new(Int64Array::from_iter(rows.iter().map(|r| r.fit_retries))),
            Arc::new(BooleanArray::from_iter(
                rows.iter().map(|r| r.fit_unhealthy),
            )),
        ],
    )?;
    crate::output::write_verified(
        path,
        |file| {
            let mut w = parquet::arrow::ArrowWriter::try_new(file, epoch_schema(), None)?;
            w.write(&batch)?;
            w.close()?;
            Ok(())
        },
        crate::output::verify_parquet,
    )
}

pub fn read_epoch_rows(path: &Path) -> Result<Vec<EpochRow>> {
    crate::guard::decoding("Parquet file", || read_epoch_rows_unguarded(path))
}

fn read_epoch_rows_unguarded(path: &Path) -> Result<Vec<EpochRow>> {
    use arrow::array::{Array, BooleanArray, Float64Array, Int64Array};
    if !path.exists() {
        return Ok(vec![]);
    }
    let file =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .with_context(|| format!("{}: not a readable Parquet file", path.display()))?
        .build()?;
    let mut rows = vec![];
    for batch in reader {
        let b = batch?;
        let int = |n: &str| -> Result<Int64Array> {
            b.column_by_name(n)
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
                .with_context(|| format!("{}: column '{n}' missing", path.display()))
        };
        let float = |n: &str| -> Result<Float64Array> {
            b.column_by_name(n)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned())
                .with_context(|| format!("{}: column '{n}' missing", path.display()))
        };
        let (seed, epoch, steps) = (int("seed")?, int("epoch")?, int("steps_so_far")?);
        let (mr, tr, vl, p50, p95) = (
            float("mean_reward")?,
            float("train_s")?,
            float("val_loss")?,
            float("plan_p50_s")?,
            float("plan_p95_s")?,
        );
        // Absent from files written before the column existed.
        let cpu = b
            .column_by_name("cpu_s")
            .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned());
        let retries = b
            .column_by_name("fit_retries")
            .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned());
        let unhealthy = b
            .column_by_name("fit_unhealthy")
            .and_then(|c| c.as_any().downcast_ref::<BooleanArray>().cloned());
        let get = |a: &Float64Array, i: usize| (!a.is_null(i)).then(|| a.value(i));
        for i in 0..b.num_rows() {
            rows.push(EpochRow {
                seed: seed.value(i) as u64,
                epoch: epoch.value(i) as usize,
                mean_reward: mr.value(i),
                steps_so_far: steps.value(i) as usize,
                train_s: get(&tr, i),
                val_loss: get(&vl, i),
                plan_p50_s: get(&p50, i),
                plan_p95_s: get(&p95, i),
                cpu_s: cpu.as_ref().and_then(|c| get(c, i)),
                fit_retries: retries
                    .as_ref()
                    .and_then(|c| (!c.is_null(i)).then(|| c.value(i))),
                fit_unhealthy: unhealthy
                    .as_ref()
                    .and_then(|c| (!c.is_null(i)).then(|| c.value(i))),
            });
        }
    }
    Ok(rows)
}

/// `0..3` → [0, 1, 2]; `0,4,7` → [0, 4, 7]; `5` → [5].
/// Every epoch row of a run: the per-seed files where they exist (so that a run still in
/// progress, whose merged file is not written yet, can be read too), else the merged
/// `RUN/epochs.parquet`. The one reader of a run's statistics.
pub fn read_run_rows(run: &Path, seeds: &[u64]) -> Result<Vec<EpochRow>> {
    let mut rows = vec![];
    let mut found = false;
    for &seed in seeds {
        let path = seed_dir(run, seed).join("epochs.parquet");
        if path.exists() {
            found = true;
            rows.extend(read_epoch_rows(&path)?);
        }
    }
    if !found {
        let path = run.join("epochs.parquet");
        if !path.exists() {
            bail!("{}: no epochs.parquet (is this a loop run?)", run.display());
        }
        rows = read_epoch_rows(&path)?;
    }
    Ok(rows)
}

pub fn parse_seeds(s: &str) -> Result<Vec<u64>> {
    if let Some((a, b)) = s.split_once("..") {
        let (a, b): (u64, u64) = (a.trim().parse()?, b.trim().parse()?);
        if b <= a {
            bail!("--seeds {s}: empty range");
        }
        return Ok((a..b).collect());
    }
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<u64>()
                .with_context(|| format!("--seeds {s}: '{x}' is not a seed"))
        })
        .collect()
}
