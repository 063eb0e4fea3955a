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
pub struct LoopArgs {
    #[arg(long, value_parser = system_name)]
    pub system: Option<String>,
    /// Model trained at every epoch (e.g. darmdn:10).
    #[arg(long)]
    pub model: Option<ModelName>,
    /// Planner: rs:N, cem:N, icem:N or mppi:N.
    #[arg(long, default_value = "rs:100")]
    pub planner: PlannerSpec,
    #[command(flatten)]
    pub planner_settings: PlannerSettings,
    /// Epochs N (epoch 1 is random).
    #[arg(long, default_value_t = 100, value_parser = bounded::<usize>(1, 10000))]
    pub epochs: usize,
    /// Steps per epoch T.
    #[arg(long, default_value_t = 200, value_parser = bounded::<usize>(1, 1000000))]
    pub steps: usize,
    /// Seeds: a range `0..3` or a list `0,1,2`.
    #[arg(long, default_value = "0..3")]
    pub seeds: Seeds,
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
    pub preset: crate::cli::values::PresetSet,
}

pub fn run(a: LoopArgs) -> Result<ExitCode> {
    let (run, config, new) = match a.resume {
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
                planner: a.planner_settings.apply(a.planner)?.to_string(),
                epochs: a.epochs,
                steps: a.steps,
                seeds: a.seeds.0,
                log_plans: a.log_plans,
                wrap_angles: a.wrap_angles,
                clip_observations: a.clip_observations,
                warm_start: a.warm_start,
                warm_start_lr: a.warm_start_lr,
                warm_start_from: a.warm_start_from,
            };
            (out, config, true)
        }
    };
    config
        .validate()
        .with_context(|| run.display().to_string())?;
    // The last epoch trains on every transition but its own episode's.
    let spec = crate::model::ModelSpec::parse(&config.model, &config.overrides)?;
    let system = crate::system::by_name(&config.system)?.spec();
    crate::model::check_fit_memory(
        &spec,
        (config.epochs - 1) * config.steps,
        system.observation_dim() + system.action_dim(),
        system.observation_dim(),
        1,
        a.memory.bytes(),
    )
    .with_context(|| run.display().to_string())?;
    // Only a request that passed every check creates its run folder.
    if new {
        mbrl_loop::prepare(&run, &config)?;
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
        mbrl_loop::run_seed(&run, &config, seed, &mut |_| {}).map_err(resume_hint)?;
        return Ok(ExitCode::SUCCESS);
    }
    // Seed processes get the same budget and device.
    let child_args = [
        format!("--max-memory={}", a.memory.max_memory_gib),
        format!("--device={}", crate::model::device::requested()),
        format!("--workers={}", crate::model::workers::workers()),
    ];
    let rows = mbrl_loop::run_all(&run, &config, a.jobs, &child_args).map_err(resume_hint)?;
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
