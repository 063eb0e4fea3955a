//! The Gaussian process's keys.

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
}

impl FamilyConfig for GpConfig {
    fn epochs(&self) -> Option<usize> {
        Some(self.epochs)
    }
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
