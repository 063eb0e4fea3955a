//! System models: generative models of p(y_{t+1} | s_t) learned from traces.
//!
//! The layout follows what a model is made of:
//! - [`config`]: the typed name (`darmdn:10`, `pets_det`), the family's preset and `--set`
//!   overrides, resolved into a [`ModelSpec`];
//! - [`interface`]: what later stages need, one trait per need ([`Dynamics`] for planning,
//!   [`DensityModel`] for the metrics, [`Persist`] for files);
//! - [`families`]: one module per family and the registry that names them all;
//! - [`data`] (features by observable kind, standardisation), [`training`] (the split and
//!   training records every trained family shares), [`engine`] (the batched trainer),
//!   [`nets`] (the nets it trains), [`mixture`] (the predictive mixtures);
//! - [`store`]: the file format (safetensors + JSON sidecar), and nothing about families.

pub mod config;
pub mod data;
pub mod engine;
pub mod families;
pub mod interface;
pub mod mixture;
pub mod nets;
pub mod store;
pub mod training;

use std::path::Path;

use anyhow::{bail, Result};

pub use config::{
    file_stem, model_names, Family, GenerativeConfig, GpConfig, MdnConfig, ModelConfig, ModelName,
    ModelSpec, Settings, TrainerConfig,
};
pub use data::Transitions;
pub use engine::TrainOptions;
pub use interface::{Density, DensityModel, Dynamics, Persist, Predictive, SystemModel};
pub use mixture::MixtureColumn;
pub use training::TrainingInfo;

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
    families::of(spec.config.family).fit_many(spec, datasets, seeds, options, progress)
}

/// Loads a model saved by [`Persist::save`]; predictions are bit-identical to the saved
/// model's.
pub fn load(path: &Path) -> Result<Box<dyn SystemModel>> {
    let (_, json) = store::model_paths(path);
    let stored = store::read(path)?;
    let family = stored.sidecar.model.config.family;
    families::of(family)
        .load(stored)
        .map_err(|e| e.context(json.display().to_string()))
}
