//! `mbrl loop`: start or resume an MBRL run and print each seed's scores.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use crate::cli::values::{bounded, system_name, Seeds};
use crate::mbrl_loop::{self, LoopConfig};
use crate::model::ModelName;
use crate::planning::{PlannerSettings, PlannerSpec};
use crate::report::loop_report;

#[derive(clap::Args, Debug)]
pub(crate) struct LoopArgs {
    #[arg(long, value_parser = system_name)]
    pub system: Option<String>,
    /// Model trained at every epoch (e.g. darmdn:10).
    #[arg(long)]
    pub model: Option<ModelName>,
    /// Planner: rs:N, cem:N, icem:N or mppi:N [default: rs:100].
    #[arg(long)]
    pub planner: Option<PlannerSpec>,
    #[command(flatten)]
    pub planner_settings: PlannerSettings,
    /// Epochs N (epoch 1 is random) [default: 100].
    #[arg(long, value_parser = bounded::<usize>(1, 10000))]
    pub epochs: Option<usize>,
    /// Steps per epoch T [default: 200].
    #[arg(long, value_parser = bounded::<usize>(1, 1000000))]
    pub steps: Option<usize>,
    /// Seeds: a range `0..3` or a list `0,1,2` [default: 0..3].
    #[arg(long)]
    pub seeds: Option<Seeds>,
    /// Run folder (runs/NAME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in this folder where it stopped.
    #[arg(long, conflicts_with = "out")]
    pub resume: Option<PathBuf>,
    /// Seeds run in parallel, as separate processes.
    #[arg(long, default_value_t = 1, value_parser = bounded::<usize>(1, 64))]
    pub jobs: usize,
    /// Log the planner's predicted trajectory at every step (MCAP, for debugging).
    #[arg(long)]
    pub log_plans: bool,
    /// Override a preset field of the model (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Wrap the planner's predicted angles into [−π, π): auto wraps a logged system's and
    /// leaves the built-in systems' as the paper does.
    #[arg(long, value_enum, default_value_t = crate::model::WrapAngles::Auto)]
    pub wrap_angles: crate::model::WrapAngles,
    /// Clip the planner's predicted observations into the system's bounds (angles excepted),
    /// as the authors' model environment does; off by default.
    #[arg(long, value_enum, default_value_t = crate::model::ClipObservations::Off)]
    pub clip_observations: crate::model::ClipObservations,
    /// Warm start: every fit after the first starts from the previous epoch's model and
    /// trains this many epochs (default 50 when given bare); rows keep their
    /// train/validation role across epochs. Off: the paper's protocol, from scratch.
    #[arg(long, value_name = "EPOCHS", num_args = 0..=1, default_missing_value = "50",
          value_parser = bounded::<usize>(1, 100000))]
    pub warm_start: Option<usize>,
    /// The initial learning rate of the warm-started fits [default: the preset's].
    #[arg(long, value_name = "LR", requires = "warm_start")]
    pub warm_start_lr: Option<f64>,
    /// The first epoch whose fit warm-starts; earlier fits train from scratch with the
    /// preset's budget [default: 3, right after the first fit].
    #[arg(long, value_name = "EPOCH", requires = "warm_start")]
    pub warm_start_from: Option<usize>,
    /// Internal: run only this seed (used by --jobs).
    #[arg(long, hide = true)]
    pub only_seed: Option<u64>,
    #[command(flatten)]
    pub memory: crate::cli::values::MemoryBudget,
    #[command(flatten)]
    pub health: crate::cli::values::FitHealthArgs,
    #[command(flatten)]
    pub preset: crate::cli::values::PresetSet,
}

fn default_planner() -> PlannerSpec {
    "rs:100".parse().expect("a valid planner")
}

/// A resumed run is the run its run.json defines: a flag that would define another (its
/// system, model, `--set`, planner, sizes, seeds, plan logging) is refused, naming what
/// run.json holds, unless it says the same.
fn refuse_redefinition(a: &LoopArgs, config: &LoopConfig) -> Result<()> {
    let mut differ: Vec<String> = vec![];
    let mut check = |flag: &str, given: Option<String>, held: String| {
        if let Some(given) = given.filter(|g| *g != held) {
            differ.push(format!("{flag} {given} (run.json: {held})"));
        }
    };
    check("--system", a.system.clone(), config.system.clone());
    check(
        "--keep-unhealthy",
        a.health.keep_unhealthy.then(|| "true".to_string()),
        config.keep_unhealthy.to_string(),
    );
    check(
        "--fit-attempts",
        (a.health.fit_attempts != crate::metrics::health::DEFAULT_ATTEMPTS)
            .then(|| a.health.fit_attempts.to_string()),
        config.fit_attempts.to_string(),
    );
    check(
        "--model",
        a.model.as_ref().map(ToString::to_string),
        config.model.clone(),
    );
    check(
        "--set",
        (!a.overrides.is_empty()).then(|| a.overrides.join(",")),
        config.overrides.join(","),
    );
    check(
        "--planner",
        a.planner.as_ref().map(ToString::to_string),
        config.planner.clone(),
    );
    check(
        "--epochs",
        a.epochs.map(|e| e.to_string()),
        config.epochs.to_string(),
    );
    check(
        "--steps",
        a.steps.map(|e| e.to_string()),
        config.steps.to_string(),
    );
    let seeds = |s: &[u64]| s.iter().map(u64::to_string).collect::<Vec<_>>().join(",");
    check(
        "--seeds",
        a.seeds.as_ref().map(|s| seeds(&s.0)),
        seeds(&config.seeds),
    );
    check(
        "--log-plans",
        a.log_plans.then(|| "on".to_string()),
        if config.log_plans { "on" } else { "off" }.to_string(),
    );
    if !differ.is_empty() {
        anyhow::bail!(
            "a resumed run is the run its run.json defines: {}; start a new run (--out) for other settings",
            differ.join(", ")
        );
    }
    Ok(())
}

pub(crate) fn run(a: LoopArgs) -> Result<ExitCode> {
    let (run, config, new) = match a.resume.clone() {
        Some(run) => {
            if a.planner_settings.any()
                || a.wrap_angles != crate::model::WrapAngles::Auto
                || !a.clip_observations.is_off()
                || a.warm_start.is_some()
                || a.warm_start_lr.is_some()
                || a.warm_start_from.is_some()
                || a.preset.preset != crate::cli::values::Preset::Paper
            {
                anyhow::bail!(
                    "{}: a resumed run keeps the settings of its run.json; planner, --wrap-angles, --clip-observations, --warm-start and --preset settings are for a new run",
                    run.display()
                );
            }
            let config = mbrl_loop::read_config(&run)?;
            refuse_redefinition(&a, &config).with_context(|| run.display().to_string())?;
            (run, config, false)
        }
        None => {
            let out = a
                .out
                .context("give --out runs/NAME (or --resume runs/NAME)")?;
            let config = LoopConfig {
                system: a.system.context("--system is required for a new run")?,
                model: a
                    .preset
                    .apply(a.model.context("--model is required for a new run")?)
                    .to_string(),
                overrides: a.overrides,
                planner: a
                    .planner_settings
                    .apply(a.planner.unwrap_or_else(default_planner))?
                    .to_string(),
                epochs: a.epochs.unwrap_or(100),
                steps: a.steps.unwrap_or(200),
                seeds: a.seeds.map_or_else(|| vec![0, 1, 2], |s| s.0),
                log_plans: a.log_plans,
                wrap_angles: a.wrap_angles,
                clip_observations: a.clip_observations,
                warm_start: a.warm_start,
                warm_start_lr: a.warm_start_lr,
                warm_start_from: a.warm_start_from,
                fit_attempts: a.health.fit_attempts,
                keep_unhealthy: a.health.keep_unhealthy,
            };
            (out, config, true)
        }
    };
    // The run's names are resolved here, once; everything below runs the resolved run.
    let resolved = config
        .resolve()
        .with_context(|| run.display().to_string())?;
    // The last epoch trains on every transition but its own episode's.
    let system = resolved.system.spec();
    crate::model::check_fit_memory(
        &resolved.model,
        (config.epochs - 1) * config.steps,
        system.observation_dim() + system.action_dim(),
        system.observation_dim(),
        1,
        a.memory.bytes(),
    )
    .with_context(|| run.display().to_string())?;
    // Only a request that passed every check creates its run folder.
    if new {
        mbrl_loop::prepare(&run, &resolved)?;
    }
    // A signal abandons the epoch under way; every complete epoch is on disk.
    let resume_hint = |e: anyhow::Error| match crate::interrupt::of(&e) {
        Some(_) => e.context(format!(
            "stopped; `mbrl loop --resume {}` continues from the last complete epoch",
            run.display()
        )),
        None => e,
    };
    if let Some(seed) = a.only_seed {
        mbrl_loop::run_seed(&run, &resolved, seed, &mut |_| {}).map_err(resume_hint)?;
        return Ok(ExitCode::SUCCESS);
    }
    // Seed processes get the same budget and device.
    let child_args = mbrl_loop::pool::global_args(a.memory.max_memory_gib);
    let rows = mbrl_loop::run_all(&run, &resolved, a.jobs, &child_args).map_err(resume_hint)?;
    let reference = loop_report::reference_of(&config.system, None, None)?;
    let summary = loop_report::summarize_rows(&rows, config.steps, reference)?;
    for s in summary {
        println!(
            "seed {}: MAR {:.4}  RMAR {:.4}  MRCP(70) {}",
            s.seed,
            s.mar,
            s.rmar,
            s.mrcp.map_or("never".to_string(), |v| v.to_string())
        );
    }
    println!("wrote {}", run.join("epochs.parquet").display());
    Ok(ExitCode::SUCCESS)
}
