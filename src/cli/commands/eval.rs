//! `mbrl eval`: cross-validate models on a trace, with a progress bar.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::cli::values::{bounded, MemoryBudget};
use anyhow::Result;

use crate::metrics::eval::{self, EvalEvent, EvalRequest, LogFutures};
use crate::model::{self, ClipObservations, ModelName, WrapAngles};
use crate::progress::{Pace, Progress};

#[derive(clap::Args, Debug)]
pub(crate) struct EvalArgs {
    /// Comma-separated model names, e.g. darmdn:10,dmdn:10,arlin.
    #[arg(long, value_delimiter = ',', required = true)]
    pub models: Vec<ModelName>,
    /// Training trace; its episodes are the cross-validation units.
    #[arg(long)]
    pub train: PathBuf,
    /// Optional test trace (same system), scored by every fold's model.
    #[arg(long)]
    pub test: Option<PathBuf>,
    /// Output folder: OUT/metrics.parquet and OUT/futures.mcap.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of folds [default: one per episode of the training trace].
    #[arg(long, value_parser = bounded::<usize>(2, 1000))]
    pub folds: Option<usize>,
    /// Horizon L of R2(L) and KS(L).
    #[arg(long, default_value_t = 10, value_parser = bounded::<usize>(1, 1000))]
    pub horizon: usize,
    /// Start positions per scored split for R2(L)/KS(L).
    #[arg(long, default_value_t = 100, value_parser = bounded::<usize>(1, 100000))]
    pub starts: usize,
    /// Simulated futures per start (deterministic models use one).
    #[arg(long = "futures", default_value_t = 100, value_parser = bounded::<usize>(1, 10000))]
    pub futures_per_start: usize,
    /// Override a preset field (repeatable), e.g. --set epochs=50: applied to every listed
    /// model whose family has the key.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Seed of folds' training, start positions and futures.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Wrap the simulated futures' angles into [−π, π): auto wraps a logged system's and
    /// leaves the built-in systems' as the paper does.
    #[arg(long, value_enum, default_value_t = WrapAngles::Auto)]
    pub wrap_angles: WrapAngles,
    /// Clip the simulated futures' observations into the system's bounds (angles excepted),
    /// as the authors' model environment does; off by default.
    #[arg(long, value_enum, default_value_t = ClipObservations::Off)]
    pub clip_observations: ClipObservations,
    /// Which splits' simulated futures go into OUT/futures.mcap (every split is scored):
    /// `reported` is test with --test, else valid.
    #[arg(long, value_enum, default_value_t = LogFutures::Reported)]
    pub log_futures: LogFutures,
    #[command(flatten)]
    pub memory: MemoryBudget,
    #[command(flatten)]
    pub health: crate::cli::values::FitHealthArgs,
    #[command(flatten)]
    pub preset: crate::cli::values::PresetSet,
}

pub(crate) fn run(a: EvalArgs) -> Result<ExitCode> {
    let named: Vec<ModelName> = a.models.iter().map(|&m| a.preset.apply(m)).collect();
    let models = model::config::resolve_all(&named, &a.overrides)?;
    let req = EvalRequest {
        models,
        train: a.train,
        test: a.test,
        out: a.out,
        folds: a.folds,
        horizon: a.horizon,
        starts: a.starts,
        futures_per_start: a.futures_per_start,
        seed: a.seed,
        max_memory: a.memory.bytes(),
        wrap_angles: a.wrap_angles,
        clip_observations: a.clip_observations,
        log_futures: a.log_futures,
        health: a.health.policy(),
    };
    // Per model: its folds' batched fit, epoch by epoch, then one unit per scored fold.
    let mut fit = Progress::new(0, "epochs", "mbrl eval", Pace::Even);
    let mut scored = Progress::new(0, "folds scored", "mbrl eval", Pace::Even);
    let outcome = eval::run(&req, &mut |event| match event {
        EvalEvent::ModelStarted { model, folds } => {
            fit.finish();
            scored.finish();
            fit = Progress::new(
                0,
                "epochs",
                &format!("mbrl eval {model}: fitting {folds} folds"),
                Pace::Even,
            );
            scored = Progress::new(
                folds as u64,
                "folds scored",
                &format!("mbrl eval {model}"),
                Pace::Even,
            );
        }
        EvalEvent::Epoch { epoch, epochs, .. } => {
            fit.set_length(epochs as u64);
            fit.set_position(epoch as u64);
        }
        EvalEvent::FoldScored { fold } => {
            fit.finish();
            scored.set_message(format!("fold {fold}"));
            scored.inc();
        }
    })?;
    fit.finish();
    scored.finish();
    println!(
        "wrote {} ({} rows) and {}",
        outcome.metrics.display(),
        outcome.rows.len(),
        outcome.futures.display()
    );
    Ok(ExitCode::SUCCESS)
}
