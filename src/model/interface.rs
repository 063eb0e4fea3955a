//! What the later stages need of a system model, one trait per need: planning and simulated
//! futures need [`Dynamics`], the static metrics need [`DensityModel`], the model files need
//! [`Persist`]. A trained model offers all three as a [`SystemModel`]; the true dynamics of a
//! simulator offer only [`Dynamics`].

use std::fmt;
use std::path::Path;

use anyhow::Result;

use crate::system::System;
use rand_chacha::ChaCha8Rng;

use super::config::ModelSpec;
use super::data::Transitions;
use super::mixture::MixtureColumn;
use super::training::TrainingInfo;

/// One step of a system's dynamics over a batch of N rows, as the planners and the simulated
/// futures use it. Sampling draws from the generator the caller passes, so a shared model has
/// no hidden state: the same generator state gives the same draws, from any thread.
pub trait Dynamics: Send + Sync {
    /// d, the number of observation dimensions a row has, in and out.
    fn observation_dim(&self) -> usize;
    /// True when a step is a function of its inputs (the `_det` variants, the true dynamics):
    /// one particle is enough.
    fn is_deterministic(&self) -> bool;
    /// Mean prediction of the next observations of N rows (`observations`: N × d row-major,
    /// `actions`: N × action_dim).
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>>;
    /// One draw of the next observations of N rows, dimension by dimension.
    fn sample(
        &self,
        observations: &[f64],
        actions: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>>;
    /// The next observations a rollout uses: the mean for a deterministic model, else a
    /// draw (the generator is untouched by a deterministic model).
    fn step(
        &self,
        observations: &[f64],
        actions: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        if self.is_deterministic() {
            self.predict_mean(observations, actions)
        } else {
            self.sample(observations, actions, rng)
        }
    }
}

/// How a model's predictive densities are obtained, as the metric tables name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Density {
    /// Closed-form mixtures.
    Exact,
    /// A Gaussian kernel density estimate over the model's own samples (VAE, RealNVP).
    Kde,
    /// No density: a deterministic model.
    None,
}

impl Density {
    /// The name the metric tables use: `exact`, `kde` or `none`.
    pub fn as_str(self) -> &'static str {
        match self {
            Density::Exact => "exact",
            Density::Kde => "kde",
            Density::None => "none",
        }
    }
}

impl fmt::Display for Density {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Per-dimension predictive distributions of y_{t+1} given s_t and the *true* earlier
/// dimensions (teacher forcing), one column per observation dimension.
#[derive(Debug, Clone, PartialEq)]
pub enum Predictive {
    /// The model's closed-form mixtures, one column per dimension.
    Exact(Vec<MixtureColumn>),
    /// Gaussian kernel density estimates over the model's own samples, as mixtures, one
    /// column per dimension.
    Kde(Vec<MixtureColumn>),
    /// A deterministic model has no density.
    None,
}

impl Predictive {
    /// How these densities were obtained.
    pub fn density(&self) -> Density {
        match self {
            Predictive::Exact(_) => Density::Exact,
            Predictive::Kde(_) => Density::Kde,
            Predictive::None => Density::None,
        }
    }
    /// The per-dimension columns; None for a deterministic model.
    pub fn columns(&self) -> Option<&[MixtureColumn]> {
        match self {
            Predictive::Exact(c) | Predictive::Kde(c) => Some(c),
            Predictive::None => None,
        }
    }
}

/// What the static metrics need: teacher-forced densities and means.
pub trait DensityModel {
    /// How [`DensityModel::predictive`] gets its densities.
    fn density(&self) -> Density;
    /// The teacher-forced predictive distribution of every row of `data`, one column per
    /// observation dimension ([`Predictive::None`] for a deterministic model).
    fn predictive(&self, data: &Transitions) -> Result<Predictive>;
    /// Mean of y_{t+1} given s_t and the true earlier dimensions (n × d, row-major); for the
    /// `_det` variants the mean they predict with.
    fn teacher_forced_mean(&self, data: &Transitions) -> Result<Vec<f64>>;
    /// Exact joint log p(next | observation, action) per row, where the model has one that
    /// is not a product of its per-dimension columns (RealNVP); None otherwise.
    fn joint_log_density(
        &self,
        _observations: &[f64],
        _actions: &[f64],
        _next: &[f64],
    ) -> Result<Option<Vec<f64>>> {
        Ok(None)
    }
}

/// Writing a model to `PATH.safetensors` and its `PATH.json` sidecar.
pub trait Persist {
    /// Writes `PATH.safetensors` and `PATH.json` (`path` with or without either extension),
    /// replacing the pair only once both are written.
    fn save(&self, path: &Path) -> Result<()>;
}

/// A trained system model: its identity, how it was trained, and the three interfaces.
pub trait SystemModel: Dynamics + DensityModel + Persist {
    /// The name and resolved configuration the model was trained with.
    fn spec(&self) -> &ModelSpec;
    /// The system of the training data.
    fn system(&self) -> &'static dyn System;
    /// What training left behind (None for the closed-form ARLin).
    fn training(&self) -> Option<&TrainingInfo>;
    /// The same record, for what is learnt of the fit after it (its health checks).
    fn training_mut(&mut self) -> Option<&mut TrainingInfo>;
}
