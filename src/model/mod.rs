//! System models: generative models of p(y_{t+1} | s_t) learned from traces.
//!
//! The layout follows what a model is made of:
//! - `name`: the typed name (`darmdn:10`, `pets_det`); `config`: the family's preset
//!   and `--set` overrides, resolved into a [`ModelSpec`] whose settings are the family's
//!   own struct (in its module under `families`); `settings`: the typed values those
//!   structs are made of, and the trainer's shared keys;
//! - `interface`: what later stages need, one trait per need ([`Dynamics`] for planning,
//!   [`DensityModel`] for the metrics, [`Persist`] for files);
//! - `families`: one module per family and the registry that names them all;
//! - `data` (features by observable kind, standardisation), `training` (the split and
//!   training records every trained family shares), `engine` (the batched trainer),
//!   `nets` (the nets it trains), `mixture` (the predictive mixtures);
//! - `device`: where training runs (`--device cpu|cuda|auto`);
//! - `store`: the file format (safetensors + JSON sidecar), and nothing about families;
//! - `wrapped`: predicted angles wrapped into [−π, π), for any model.

pub(crate) mod config;
pub(crate) mod data;
pub(crate) mod device;
pub(crate) mod engine;
pub(crate) mod families;
pub(crate) mod interface;
pub(crate) mod mixture;
pub(crate) mod name;
pub(crate) mod nets;
pub(crate) mod presets;
pub(crate) mod settings;
pub(crate) mod store;
#[cfg(test)]
pub(crate) mod test_support;
pub(crate) mod training;
pub(crate) mod workers;
pub(crate) mod wrapped;

use std::path::Path;

use anyhow::{bail, Result};

use crate::system::System;

pub use config::{FamilyConfig, ModelConfig, ModelSpec, Settings};
pub use data::Transitions;
pub use engine::{EpochProgress, InitialWeights, SplitRule, TrainOptions};
pub use interface::{Density, DensityModel, Dynamics, Persist, Predictive, SystemModel};
pub use mixture::MixtureColumn;
pub use name::{file_stem, model_names, Family, ModelName};
pub use settings::{PlateauRule, TrainerConfig};
pub use store::model_paths;
pub use training::{FitHealth, HealthCheck, TrainingInfo};
pub use wrapped::{ClipObservations, Constrained, WrapAngles};

/// About how many bytes fitting `sets` models of `config` at once takes, each on `rows`
/// transitions with `inputs` input and `outputs` output dimensions: a bound to refuse
/// requests that could never fit (a width of 10 000, an exact GP on a million points) before
/// anything is allocated, not a prediction of the peak. Nets count parameters, gradients and
/// Adam's two moments (f32), activations of one minibatch kept for the backward pass, and
/// the stacked data; an exact GP its n × n kernel, Cholesky factor and their gradients per
/// output dimension (f64), a sparse one the n × m and m × m matrices.
pub fn fit_memory(
    config: &ModelConfig,
    rows: usize,
    inputs: usize,
    outputs: usize,
    sets: usize,
) -> u64 {
    let (n, i, o, k) = (rows as u64, inputs as u64, outputs as u64, sets as u64);
    let data = k * n * (i + o) * 8;
    let net = |layers: u64, width: u64, heads: u64, units: u64, batch: u64| {
        let params = i * width + layers.saturating_sub(1) * width * width + width * heads;
        let activations = batch * width * layers * 3;
        units * (params * 4 * 4 + activations * 4)
    };
    if let Ok(c) = config.mdn() {
        // Means, standard deviations and weights per component and output.
        let heads = o * c.components as u64 * 3;
        return data
            + net(
                c.layers as u64,
                c.width as u64,
                heads,
                k * c.members as u64,
                c.trainer.batch as u64,
            );
    }
    if let Ok(c) = config.generative() {
        let blocks = (c.couplings.max(1) + 1) as u64;
        return data
            + net(
                c.layers as u64,
                c.width as u64,
                2 * (o + c.latent as u64),
                k * blocks,
                c.trainer.batch as u64,
            );
    }
    if let Ok(c) = config.gp() {
        let per_dim = if rows <= c.sparse_above {
            n * n * 8 * 4
        } else {
            let m = c.inducing.min(rows) as u64;
            (n * m + m * m) * 8 * 4
        };
        return data + k * o * per_dim;
    }
    // ARLin: the normal equations per data set.
    data + k * (i + 1) * (i + 1) * 8 * 4
}

/// Refuses a fit whose [`fit_memory`] estimate exceeds `max_bytes`, naming the estimate.
pub fn check_fit_memory(
    spec: &ModelSpec,
    rows: usize,
    inputs: usize,
    outputs: usize,
    sets: usize,
    max_bytes: u64,
) -> Result<()> {
    let need = fit_memory(&spec.config, rows, inputs, outputs, sets);
    if need > max_bytes {
        bail!(
            "fitting {} ({sets} model(s) on {rows} transitions) would take about {}, over --max-memory {}",
            spec.name,
            crate::stats::size_text(need),
            crate::stats::size_text(max_bytes)
        );
    }
    Ok(())
}

/// Trains a model of `spec` on `data`.
pub fn fit(spec: &ModelSpec, data: &Transitions, seed: u64) -> Result<Box<dyn SystemModel>> {
    Ok(fit_many(
        spec,
        std::slice::from_ref(data),
        &[seed],
        &TrainOptions::default(),
        &mut |_| {},
    )?
    .into_iter()
    .next()
    .expect("one model per data set"))
}

/// Trains one model of `spec` per data set (cross-validation folds), batched where the family
/// allows; `seeds[k]` seeds data set k, so a set trained alone gives the same model.
/// `progress` hears every epoch (GP: every optimiser iteration).
pub fn fit_many(
    spec: &ModelSpec,
    datasets: &[Transitions],
    seeds: &[u64],
    options: &TrainOptions,
    progress: &mut dyn FnMut(engine::EpochProgress<'_>),
) -> Result<Vec<Box<dyn SystemModel>>> {
    if datasets.is_empty() || datasets.len() != seeds.len() {
        bail!("fit_many needs one seed per data set");
    }
    let system = datasets[0].system;
    if datasets.iter().any(|d| *d.system != *system) {
        bail!("all data sets of one fit must be of one system");
    }
    check_system_support(spec.config.family(), system)?;
    if options.initial.is_some() && !spec.config.family().trains_by_gradient() {
        bail!(
            "{} is not trained by gradient steps and cannot start from earlier weights (warm start is for darmdn, darnn, dmdn, pets, vae and realnvp)",
            spec.config.family()
        );
    }
    families::of(spec.config.family()).fit_many(spec, datasets, seeds, options, progress)
}

/// The weights a warm-started fit of `spec` on `system` starts from: those of the model saved
/// at `path`, which must be of the same family and architecture (the epoch budget may
/// differ).
pub fn starting_weights(path: &Path, spec: &ModelSpec, system: &str) -> Result<InitialWeights> {
    let (_, json) = store::model_paths(path);
    let mut stored = store::read(path)?;
    let earlier = &stored.sidecar;
    if earlier.system != system || earlier.model.name != spec.name {
        bail!(
            "{}: a {} model of {}, cannot warm-start a {} model of {system}",
            json.display(),
            earlier.model.name,
            earlier.system,
            spec.name
        );
    }
    let params = stored.take("params")?;
    let buffers = stored.take("buffers")?;
    Ok(InitialWeights { params, buffers })
}

/// Only DARNN and DARMDN predict binary and categorical observables (with Bernoulli and
/// softmax heads on their per-dimension units); every other family models real values and
/// refuses such a system, naming the observable.
pub fn check_system_support(family: Family, system: &dyn System) -> Result<()> {
    if matches!(family, Family::Darnn | Family::Darmdn) {
        return Ok(());
    }
    let spec = system.spec();
    if let Some(o) = spec.observables.iter().find(|o| o.kind.is_discrete()) {
        bail!(
            "{family} predicts real values only and cannot model the {} observable '{}' of {}: use darmdn or darnn, which give it a Bernoulli or softmax head",
            o.kind.label(),
            o.name,
            system.name()
        );
    }
    Ok(())
}

/// Loads a model saved by [`Persist::save`]; predictions are bit-identical to the saved
/// model's.
pub fn load(path: &Path) -> Result<Box<dyn SystemModel>> {
    let (_, json) = store::model_paths(path);
    let stored = store::read(path)?;
    let family = stored.sidecar.model.config.family();
    families::of(family)
        .load(stored)
        .map_err(|e| e.context(json.display().to_string()))
}
