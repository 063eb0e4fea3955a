//! The Gaussian process's keys.

use std::collections::BTreeMap;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::model::settings::{choice, real, whole, FamilyConfig, Noise, Rate};

/// The Gaussian process's keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GpConfig {
    /// Adam's learning rate on the log-hyperparameters.
    #[serde(deserialize_with = "real::<_, Rate>")]
    pub lr: f64,
    /// Optimiser iterations.
    #[serde(deserialize_with = "whole::<_, 1, 100_000>")]
    pub epochs: usize,
    /// Above this many training points use the sparse (SGPR) approximation. An exact GP
    /// holds an n × n kernel matrix per dimension: 20,000 points is 3.2 GB.
    #[serde(deserialize_with = "whole::<_, 0, 20_000>")]
    pub sparse_above: usize,
    /// Inducing points of the sparse approximation (a random subset of the inputs).
    #[serde(deserialize_with = "whole::<_, 1, 20_000>")]
    pub inducing: usize,
    /// Whether the optimiser also moves the inducing inputs.
    #[serde(default, deserialize_with = "choice")]
    pub inducing_inputs: InducingInputs,
    /// Starting noise variance σ², in standardised target units (s² and the lengthscales
    /// start at 1).
    #[serde(deserialize_with = "real::<_, Noise>")]
    pub init_noise: f64,
    /// What Adam moves: the hyperparameters' logarithms, or gpytorch's raw values under its
    /// `Positive` constraint (value = softplus(raw)), which take the same step size far
    /// smaller steps on large lengthscales.
    #[serde(default, deserialize_with = "choice")]
    pub parameterization: Parameterization,
    /// Whether σ² is optimised, or stays at its starting value.
    #[serde(default, deserialize_with = "choice")]
    pub noise_fit: NoiseFit,
    /// The GP's prior mean: 0 (the standardised target's training mean), or a constant that
    /// Adam fits with the hyperparameters. Sidecars written before the key existed read as
    /// 0, which is what those GPs had.
    #[serde(default, deserialize_with = "choice")]
    pub prior_mean: PriorMean,
    /// Per system, per target dimension: where σ², s² and the lengthscales start (in
    /// standardised units), instead of `init_noise`, 1 and 1. A system without an entry
    /// fits from those defaults only when the table is empty.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub start: BTreeMap<String, GpStart>,
}

/// Starting hyperparameters of one system's GPs, one entry per target dimension, in the
/// system's observation order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpStart {
    /// Noise variance σ² of each dimension.
    pub noise: Vec<f64>,
    /// Signal variance s² of each dimension (gpytorch's `outputscale`).
    pub scale: Vec<f64>,
    /// Dimension j's ARD lengthscales, one per input: the features, then targets 0..j.
    pub lengthscales: Vec<Vec<f64>>,
}

impl GpStart {
    /// Checks the table against a system with `dims` target dimensions and `features`
    /// feature columns.
    pub(crate) fn check(&self, system: &str, dims: usize, features: usize) -> Result<()> {
        if self.noise.len() != dims || self.scale.len() != dims || self.lengthscales.len() != dims {
            bail!(
                "start.{system} needs {dims} noise, scale and lengthscales entries (one per dimension), has {}, {} and {}",
                self.noise.len(),
                self.scale.len(),
                self.lengthscales.len()
            );
        }
        for (j, l) in self.lengthscales.iter().enumerate() {
            if l.len() != features + j {
                bail!(
                    "start.{system}.lengthscales[{j}] needs {} values (the {features} features and {j} earlier targets), has {}",
                    features + j,
                    l.len()
                );
            }
        }
        let all = self
            .noise
            .iter()
            .chain(&self.scale)
            .chain(self.lengthscales.iter().flatten());
        if let Some(v) = all.into_iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            bail!("start.{system}: every starting value must be positive and finite, not {v}");
        }
        Ok(())
    }
}

impl FamilyConfig for GpConfig {
    fn epochs(&self) -> Option<usize> {
        Some(self.epochs)
    }
}

/// How the optimiser sees a positive hyperparameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parameterization {
    /// Adam on log ℓ⁻¹, log s², log σ².
    #[default]
    Log,
    /// Adam on raw values r with ℓ, s², σ² = softplus(r), gpytorch's default constraint.
    Softplus,
}

/// Whether the noise variance is a hyperparameter of the fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseFit {
    /// Optimised with the other hyperparameters.
    #[default]
    Learned,
    /// Kept at its start. The authors' gpytorch code bounds σ² below by its starting value
    /// (`GreaterThan(noise)`) and starts it there, where softplus's gradient is zero: it
    /// never moves.
    Fixed,
}

/// The prior mean of each dimension's GP, in standardised target units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorMean {
    /// Zero: far from the training inputs a prediction reverts to the training mean.
    #[default]
    Zero,
    /// A constant c per dimension, optimised with the hyperparameters from 0, as the authors'
    /// gpytorch code does (`ConstantMean`); far from the training inputs a prediction
    /// reverts to c.
    Constant,
}

/// The inducing inputs of the sparse GP after their random draw from the training inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InducingInputs {
    /// Kept where they were drawn; only the kernel's hyperparameters are optimised.
    #[default]
    Fixed,
    /// Optimised with the hyperparameters, as the authors' gpytorch `InducingPointKernel`
    /// does (its inducing points are a parameter of the model).
    Learned,
}
