//! The sampling families' keys (conditional VAE, RealNVP), each its own struct, their
//! choices, and the one net shape both build ([`GenerativeArchitecture`]).

use serde::{Deserialize, Serialize};

use crate::model::settings::{choice, real, trained_by_engine, whole, TrainerConfig, Unit};

/// The conditional VAE's keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VaeConfig {
    #[serde(deserialize_with = "whole::<_, 1, 64>")]
    pub layers: usize,
    #[serde(deserialize_with = "whole::<_, 1, 10_000>")]
    pub width: usize,
    /// Latent dimension.
    #[serde(deserialize_with = "whole::<_, 1, 1024>")]
    pub latent: usize,
    /// Draws per input behind the kernel density estimates and their Monte Carlo means.
    #[serde(deserialize_with = "whole::<_, 2, 10_000>")]
    pub kde_samples: usize,
    /// How the reconstruction error adds up over dimensions.
    #[serde(default, deserialize_with = "choice")]
    pub reconstruction: Reconstruction,
    /// What the validation loss decodes.
    #[serde(default, deserialize_with = "choice")]
    pub vae_validation: VaeValidation,
    #[serde(flatten)]
    pub trainer: TrainerConfig,
}

/// The conditional RealNVP's keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RealnvpConfig {
    #[serde(deserialize_with = "whole::<_, 1, 64>")]
    pub layers: usize,
    #[serde(deserialize_with = "whole::<_, 1, 10_000>")]
    pub width: usize,
    /// Affine coupling layers.
    #[serde(deserialize_with = "whole::<_, 1, 64>")]
    pub couplings: usize,
    /// L2 weight decay added to the gradient, as torch.optim.Adam's `weight_decay`.
    #[serde(deserialize_with = "real::<_, Unit>")]
    pub weight_decay: f64,
    /// Draws per input behind the kernel density estimates and their Monte Carlo means.
    #[serde(deserialize_with = "whole::<_, 2, 10_000>")]
    pub kde_samples: usize,
    /// The batch-norm flow statistics outside training.
    #[serde(default, deserialize_with = "choice")]
    pub flow_norm_stats: FlowNormStats,
    /// What bounds a coupling's log-scale.
    #[serde(default, deserialize_with = "choice")]
    pub scale_output: ScaleOutput,
    /// Which target dimensions the first coupling keeps (passes unchanged).
    #[serde(default, deserialize_with = "choice")]
    pub first_kept: FirstKept,
    #[serde(flatten)]
    pub trainer: TrainerConfig,
}

trained_by_engine!(VaeConfig, RealnvpConfig);

/// The shape either sampling net is built from, whichever family's keys it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerativeArchitecture {
    pub layers: usize,
    pub width: usize,
    /// Latent dimension of the VAE (0 for RealNVP).
    pub latent: usize,
    /// Coupling layers of RealNVP (0 for the VAE).
    pub couplings: usize,
    pub kde_samples: usize,
    pub reconstruction: Reconstruction,
    pub vae_validation: VaeValidation,
    pub flow_norm_stats: FlowNormStats,
    pub scale_output: ScaleOutput,
    pub first_kept: FirstKept,
    /// RealNVP's weight decay (0 for the VAE).
    pub weight_decay: f64,
    pub trainer: TrainerConfig,
}

impl From<&VaeConfig> for GenerativeArchitecture {
    fn from(c: &VaeConfig) -> Self {
        GenerativeArchitecture {
            layers: c.layers,
            width: c.width,
            latent: c.latent,
            couplings: 0,
            kde_samples: c.kde_samples,
            reconstruction: c.reconstruction,
            vae_validation: c.vae_validation,
            flow_norm_stats: FlowNormStats::default(),
            scale_output: ScaleOutput::default(),
            first_kept: FirstKept::default(),
            weight_decay: 0.0,
            trainer: c.trainer.clone(),
        }
    }
}

impl From<&RealnvpConfig> for GenerativeArchitecture {
    fn from(c: &RealnvpConfig) -> Self {
        GenerativeArchitecture {
            layers: c.layers,
            width: c.width,
            latent: 0,
            couplings: c.couplings,
            kde_samples: c.kde_samples,
            reconstruction: Reconstruction::default(),
            vae_validation: VaeValidation::default(),
            flow_norm_stats: c.flow_norm_stats,
            scale_output: c.scale_output,
            first_kept: c.first_kept,
            weight_decay: c.weight_decay,
            trainer: c.trainer.clone(),
        }
    }
}

/// How the VAE's reconstruction error adds up over the target's dimensions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reconstruction {
    /// Squared error summed over dimensions: the Gaussian log-likelihood's own weighting
    /// against the KL term.
    #[default]
    Sum,
    /// Averaged over dimensions, as `F.mse_loss` in the authors' code: the KL term weighs
    /// d times more.
    Mean,
}

/// What the VAE's validation loss (which picks the kept epoch) decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VaeValidation {
    /// The posterior mean of z given (y, s): a noiseless loss.
    #[default]
    PosteriorMean,
    /// A draw of z from the prior N(0, I), as the authors' code scores its validation set
    /// (it decodes `model.sample(x)`, then adds the posterior's KL).
    PriorDraw,
}

/// The statistics RealNVP's batch-norm flow layers use outside training (sampling, density,
/// validation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowNormStats {
    /// A running average of the training batches' statistics (momentum 0.1, unbiased
    /// variance), as torch's BatchNorm1d keeps.
    #[default]
    RunningAverage,
    /// The last training batch's mean and biased variance: the authors' `BatchNormFlow`
    /// keeps its running statistics with momentum 0.
    LastBatch,
}

/// The output of RealNVP's scale nets, the log-scale of a coupling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleOutput {
    /// tanh of the net's output: every coupling scales by a factor in (1/e, e).
    #[default]
    Tanh,
    /// The net's linear output, unbounded, as the authors' `CouplingLayer` (its scale net
    /// ends in a Linear layer).
    Linear,
}

/// Which target dimensions RealNVP's first coupling keeps; the couplings alternate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FirstKept {
    /// Dimensions 0, 2, 4, …
    #[default]
    Even,
    /// Dimensions 1, 3, 5, …: the authors' first mask is `arange(d) % 2`.
    Odd,
}
