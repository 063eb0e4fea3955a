//! System models: generative models of p(y_{t+1} | s_t) learned from traces.
//!
//! Every family implements [`SystemModel`]: exact per-dimension predictive mixtures for scoring
//! (teacher-forced), batched autoregressive sampling for planning, mean prediction, and
//! save/load. A model is named like on the command line (`darmdn:10`, `pets_det`, …); its
//! hyperparameters come from a TOML preset (`src/model/presets/`) plus `--set key=value`.

pub mod data;
pub mod engine;
pub mod generative;
pub mod gp;
pub mod linear;
pub mod mixture;
pub mod nets;
pub mod neural;
pub mod store;

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

pub use data::Transitions;
pub use mixture::MixtureColumn;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    Arlin,
    Darnn,
    Dmdn,
    Darmdn,
    Pets,
    Gp,
    Vae,
    Realnvp,
}

/// Hyperparameters of one model; every field can be overridden with `--set key=value`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub family: Family,
    /// Samples are the mean (the `_det` variants): no density, one particle suffices.
    pub deterministic: bool,
    /// Mixture components D (DMDN, DARMDN; 1 for the Gaussian families).
    pub components: usize,
    /// Hidden layers (DARMDN: the input layer plus two per residual block).
    pub layers: usize,
    pub width: usize,
    pub lr: f64,
    pub epochs: usize,
    pub batch: usize,
    /// Fraction of the transitions drawn at random for validation (best-weights selection).
    pub val_fraction: f64,
    pub dropout: f64,
    /// Ensemble members, each trained on its own bootstrap resample (PETS).
    pub members: usize,
    pub plateau_factor: f64,
    pub plateau_patience: usize,
    pub plateau_cooldown: usize,
    pub min_lr: f64,
    /// Re-initialisations allowed per net after a NaN/inf loss before training fails.
    pub retries: usize,
    /// L2 weight decay added to the gradient, as torch.optim.Adam's `weight_decay` (RealNVP).
    #[serde(default)]
    pub weight_decay: f64,
    /// Latent dimension of the conditional VAE.
    #[serde(default)]
    pub latent: usize,
    /// Affine coupling layers of RealNVP.
    #[serde(default)]
    pub couplings: usize,
    /// Draws per input behind the kernel density estimates of the sampling-only models
    /// (VAE, RealNVP per-dimension marginals) and their Monte Carlo means.
    #[serde(default)]
    pub kde_samples: usize,
    /// GP: above this many training points use the sparse (SGPR) approximation.
    #[serde(default)]
    pub sparse_above: usize,
    /// GP: inducing points of the sparse approximation (a random subset of the inputs).
    #[serde(default)]
    pub inducing: usize,
    /// GP: starting noise variance σ², in standardised target units (s² and the lengthscales
    /// start at 1).
    #[serde(default)]
    pub init_noise: f64,
}

/// Model names accepted on the command line (`:D` sets the components where it applies).
pub const MODEL_NAMES: [&str; 12] = [
    "arlin",
    "darnn",
    "darnn_det",
    "dmdn:D",
    "dmdn_det:D",
    "darmdn:D",
    "darmdn_det:D",
    "pets",
    "pets_det",
    "gp",
    "vae",
    "realnvp",
];

fn preset_text(base: &str) -> Option<&'static str> {
    Some(match base {
        "arlin" => include_str!("presets/arlin.toml"),
        "darnn" => include_str!("presets/darnn.toml"),
        "darnn_det" => include_str!("presets/darnn_det.toml"),
        "dmdn" => include_str!("presets/dmdn.toml"),
        "dmdn_det" => include_str!("presets/dmdn_det.toml"),
        "darmdn" => include_str!("presets/darmdn.toml"),
        "darmdn_det" => include_str!("presets/darmdn_det.toml"),
        "pets" => include_str!("presets/pets.toml"),
        "pets_det" => include_str!("presets/pets_det.toml"),
        "gp" => include_str!("presets/gp.toml"),
        "vae" => include_str!("presets/vae.toml"),
        "realnvp" => include_str!("presets/realnvp.toml"),
        _ => return None,
    })
}

/// A model name resolved to its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelSpec {
    /// As given: `darmdn:10`, `pets`, …
    pub name: String,
    pub config: ModelConfig,
}

impl ModelSpec {
    /// Resolves `name` (e.g. `darmdn:10`) with `overrides` (`key=value`) applied on the preset.
    pub fn parse(name: &str, overrides: &[String]) -> Result<Self> {
        let (base, components) = match name.split_once(':') {
            Some((b, d)) => {
                let d: usize = d.parse().ok().filter(|&d| d >= 1).with_context(|| {
                    format!("model '{name}': components after ':' must be a positive integer")
                })?;
                (b, Some(d))
            }
            None => (name, None),
        };
        let text = preset_text(base).with_context(|| {
            format!("unknown model '{name}' (known: {})", MODEL_NAMES.join(", "))
        })?;
        let mut table: toml::Table = text.parse().context("preset is not valid TOML")?;
        let by_components = table.remove("by_components");
        if let Some(d) = components {
            if !matches!(base, "dmdn" | "dmdn_det" | "darmdn" | "darmdn_det") {
                bail!("model '{name}': only dmdn and darmdn take a number of components");
            }
            table.insert("components".into(), toml::Value::Integer(d as i64));
        }
        let d = table
            .get("components")
            .and_then(toml::Value::as_integer)
            .unwrap_or(1);
        if let Some(extra) = by_components
            .as_ref()
            .and_then(|t| t.get(&d.to_string()))
            .and_then(toml::Value::as_table)
        {
            for (k, v) in extra {
                table.insert(k.clone(), v.clone());
            }
        }
        for o in overrides {
            let (key, value) = o
                .split_once('=')
                .with_context(|| format!("--set '{o}': expected key=value"))?;
            let key = key.trim();
            if !table.contains_key(key) {
                bail!(
                    "--set '{o}': unknown key '{key}' (keys: {})",
                    table.keys().cloned().collect::<Vec<_>>().join(", ")
                );
            }
            let value: toml::Value = format!("v = {}", value.trim())
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.trim().to_string()));
            // Integers are accepted where floats are expected (`lr=1` is fine).
            let value = match (&table[key], value) {
                (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(i as f64),
                (_, v) => v,
            };
            table.insert(key.to_string(), value);
        }
        let config: ModelConfig = table
            .try_into()
            .with_context(|| format!("model '{name}': invalid configuration"))?;
        config
            .validate()
            .with_context(|| format!("model '{name}'"))?;
        Ok(ModelSpec {
            name: name.to_string(),
            config,
        })
    }
}

impl ModelConfig {
    fn validate(&self) -> Result<()> {
        let neural = !matches!(self.family, Family::Arlin | Family::Gp);
        if neural && (self.layers == 0 || self.width == 0 || self.batch == 0 || self.epochs == 0) {
            bail!("layers, width, batch and epochs must be at least 1");
        }
        if self.family == Family::Darmdn && self.layers % 2 == 0 {
            bail!("darmdn needs an odd number of layers (input layer + 2 per residual block)");
        }
        if neural && !(self.lr > 0.0 && self.lr.is_finite()) {
            bail!("lr must be positive");
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            bail!("val_fraction must be in [0, 1)");
        }
        if !(0.0..1.0).contains(&self.dropout) {
            bail!("dropout must be in [0, 1)");
        }
        if self.components == 0 || self.members == 0 {
            bail!("components and members must be at least 1");
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            bail!("weight_decay must be non-negative");
        }
        match self.family {
            Family::Vae if self.latent == 0 || self.kde_samples < 2 => {
                bail!("vae needs latent ≥ 1 and kde_samples ≥ 2")
            }
            Family::Realnvp if self.couplings == 0 || self.kde_samples < 2 => {
                bail!("realnvp needs couplings ≥ 1 and kde_samples ≥ 2")
            }
            Family::Gp if self.inducing == 0 || self.epochs == 0 => {
                bail!("gp needs inducing ≥ 1 and epochs (optimiser iterations) ≥ 1")
            }
            Family::Gp if !(self.lr > 0.0 && self.lr.is_finite()) => bail!("lr must be positive"),
            Family::Gp if !(self.init_noise > 0.0 && self.init_noise.is_finite()) => {
                bail!("init_noise must be positive")
            }
            _ => {}
        }
        Ok(())
    }
}

/// What every system model offers the later stages.
pub trait SystemModel: Send {
    fn spec(&self) -> &ModelSpec;
    fn system(&self) -> &str;
    fn observation_dim(&self) -> usize;
    /// True for the `_det` variants: no density, samples are the mean.
    fn is_deterministic(&self) -> bool {
        self.spec().config.deterministic
    }
    /// How [`SystemModel::predictive`] gets its densities, as the metric table says it:
    /// `exact`, `kde` (Gaussian kernel density estimate over samples) or `none`.
    fn density_kind(&self) -> &'static str {
        if self.is_deterministic() {
            "none"
        } else {
            "exact"
        }
    }
    /// Per-dimension predictive mixtures of y_{t+1} given s_t and the *true* earlier
    /// dimensions (teacher forcing), one column per observation dimension. None when the
    /// model has no density.
    fn predictive(&self, data: &Transitions) -> Result<Option<Vec<MixtureColumn>>>;
    /// Mean of y_{t+1} given s_t and the true earlier dimensions (n × d, row-major); for the
    /// `_det` variants the mean they predict with.
    fn teacher_forced_mean(&self, data: &Transitions) -> Result<Vec<f64>>;
    /// Mean prediction of the next observations of N rows (`observations`: N × d).
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>>;
    /// One draw of the next observations of N rows, dimension by dimension, from the model's
    /// own generator (see [`SystemModel::reseed`]): the same seed gives the same draws.
    fn sample(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>>;
    /// Restarts the sampling generator from `seed`.
    fn reseed(&self, _seed: u64) {}
    /// Writes `PATH.safetensors` and the `PATH.json` sidecar.
    fn save(&self, path: &Path) -> Result<()>;
}

/// Trains a model of `spec` on `data`.
pub fn fit(spec: &ModelSpec, data: &Transitions, seed: u64) -> Result<Box<dyn SystemModel>> {
    Ok(
        fit_many(spec, std::slice::from_ref(data), &[seed], &mut |_| {})?
            .into_iter()
            .next()
            .expect("one model per data set"),
    )
}

/// Trains one model of `spec` per data set (cross-validation folds), batched where the family
/// allows; `seeds[k]` seeds data set k, so a set trained alone gives the same model.
/// `progress` hears every epoch (GP: every optimiser iteration).
pub fn fit_many(
    spec: &ModelSpec,
    datasets: &[Transitions],
    seeds: &[u64],
    progress: &mut dyn FnMut(engine::EpochProgress<'_>),
) -> Result<Vec<Box<dyn SystemModel>>> {
    if datasets.len() != seeds.len() {
        bail!("fit_many needs one seed per data set");
    }
    fn boxed<M: SystemModel + 'static>(v: Vec<M>) -> Vec<Box<dyn SystemModel>> {
        v.into_iter()
            .map(|m| Box::new(m) as Box<dyn SystemModel>)
            .collect()
    }
    Ok(match spec.config.family {
        Family::Arlin => datasets
            .iter()
            .map(|d| Ok(Box::new(linear::ArLin::fit(spec, d)?) as Box<dyn SystemModel>))
            .collect::<Result<_>>()?,
        Family::Gp => boxed(gp::fit_many(spec, datasets, seeds, progress)?),
        Family::Vae | Family::Realnvp => {
            boxed(generative::fit_many(spec, datasets, seeds, progress)?)
        }
        _ => boxed(neural::fit_many(spec, datasets, seeds, progress)?),
    })
}

pub use store::load;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_resolve_with_components_and_overrides() {
        let d10 = ModelSpec::parse("darmdn:10", &[]).unwrap().config;
        assert_eq!((d10.components, d10.width, d10.lr), (10, 100, 1e-3));
        let d1 = ModelSpec::parse("darmdn:1", &[]).unwrap().config;
        assert_eq!((d1.components, d1.width), (1, 50));
        let pets = ModelSpec::parse("pets", &[]).unwrap().config;
        assert_eq!((pets.members, pets.components, pets.width), (5, 1, 200));
        let set = ModelSpec::parse("dmdn:3", &["epochs=7".into(), "lr=1".into()])
            .unwrap()
            .config;
        assert_eq!((set.components, set.epochs, set.lr), (3, 7, 1.0));
        let det = ModelSpec::parse("darnn_det", &[]).unwrap().config;
        assert!(det.deterministic && det.batch == 200 && det.val_fraction == 0.05);
    }

    #[test]
    fn bad_names_and_overrides_are_errors() {
        let msg = |r: Result<ModelSpec>| format!("{:#}", r.unwrap_err());
        assert!(msg(ModelSpec::parse("gpt", &[])).contains("unknown model 'gpt'"));
        assert!(msg(ModelSpec::parse("darmdn:x", &[])).contains("positive integer"));
        assert!(msg(ModelSpec::parse("pets:3", &[])).contains("only dmdn and darmdn"));
        assert!(msg(ModelSpec::parse("dmdn", &["wdith=3".into()])).contains("unknown key 'wdith'"));
        assert!(msg(ModelSpec::parse("dmdn", &["epochs=-1".into()])).contains("invalid"));
        assert!(msg(ModelSpec::parse("darmdn", &["layers=2".into()])).contains("odd"));
    }
}
