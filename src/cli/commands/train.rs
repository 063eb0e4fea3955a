//! `mbrl train`: fit one model on a trace and save it, with a progress bar over epochs.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use crate::metrics::health::{self, HealthPolicy};
use crate::model::{self, Family, ModelName, ModelSpec, SystemModel, TrainOptions, Transitions};
use crate::progress::{Pace, Progress};
use crate::trace::{self, ReadMode};

#[derive(clap::Args, Debug)]
pub(crate) struct TrainArgs {
    /// Model: arlin, darnn, darnn_det, dmdn:D, dmdn_det:D, darmdn:D, darmdn_det:D, pets, pets_det, gp, vae, realnvp.
    #[arg(long)]
    pub model: ModelName,
    /// Training trace (.mcap or .parquet).
    #[arg(long)]
    pub trace: PathBuf,
    /// Output base path: writes OUT.safetensors and OUT.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Override a preset field, e.g. --set epochs=50 --set lr=1e-3 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Seed of the validation split, initialisation and minibatch order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub memory: crate::cli::values::MemoryBudget,
    #[command(flatten)]
    pub health: crate::cli::values::FitHealthArgs,
    #[command(flatten)]
    pub preset: crate::cli::values::PresetSet,
}

pub(crate) fn run(a: TrainArgs) -> Result<ExitCode> {
    let spec = ModelSpec::resolve(a.preset.apply(a.model), &a.overrides)?;
    let path = &a.trace;
    let t = trace::read_trace(path, ReadMode::Strict)?;
    let data = Transitions::from_trace(&t).with_context(|| path.display().to_string())?;
    model::check_fit_memory(
        &spec,
        data.len(),
        data.observation_dim + data.action_dim,
        data.observation_dim,
        1,
        a.memory.bytes(),
    )?;
    let model = train_with_progress(&spec, &data, a.seed, a.health.policy())
        .with_context(|| format!("{}: training {}", path.display(), spec.name))?;
    if let Some(h) = model.training().and_then(|t| t.health.as_ref()) {
        if let Some(failures) = h.failures() {
            let kept = if h.kept_unhealthy {
                "kept unhealthy (--keep-unhealthy)"
            } else {
                "healthy"
            };
            eprintln!(
                "{}: {} retried {} time(s), {kept}: {failures}",
                path.display(),
                spec.name,
                h.retries()
            );
        }
    }
    model.save(&a.out)?;
    let (weights, json) = model::store::model_paths(&a.out);
    println!(
        "trained {} on {} transitions of {}; wrote {} and {}",
        spec.name,
        data.len(),
        path.display(),
        weights.display(),
        json.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Fits a model, health-checked, with a progress bar over epochs (epoch, train/val loss
/// summed over nets, lr).
fn train_with_progress(
    spec: &ModelSpec,
    data: &Transitions,
    seed: u64,
    policy: HealthPolicy,
) -> Result<Box<dyn SystemModel>> {
    let options = TrainOptions::default();
    let Some(epochs) = spec.config.epochs() else {
        return health::fit_one_checked(spec, data, seed, &options, policy, "", &mut |_| {});
    };
    let unit = if spec.config.family() == Family::Gp {
        "iterations"
    } else {
        "epochs"
    };
    let mut bar = Progress::new(
        epochs as u64,
        unit,
        &format!("mbrl train {}", spec.name),
        Pace::Even,
    );
    let mut report = |p: model::engine::EpochProgress<'_>| {
        let sum = |v: &[f64]| v.iter().sum::<f64>();
        let lr = p.record.lr.iter().copied().fold(f64::INFINITY, f64::min);
        bar.set_message(format!(
            "train {:.4} val {:.4} lr {lr:.1e}",
            sum(&p.record.train_loss),
            sum(&p.record.val_loss)
        ));
        // A retried fit counts its epochs again from 1.
        bar.set_position(p.epoch as u64 + 1);
    };
    let model = health::fit_one_checked(spec, data, seed, &options, policy, "", &mut report);
    bar.finish();
    model
}
