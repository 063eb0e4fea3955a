//! The mixture-density families' keys (DARNN, DMDN, DARMDN, PETS), each its own struct,
//! and the one net shape they all build ([`MdnArchitecture`]).

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::model::nets::MdnArchitecture;
use crate::model::settings::{
    choice, flag, real, trained_by_engine, whole, Activation, FamilyConfig, Fraction, TrainerConfig,
};

/// The hidden layers every mixture-density family reads (DARMDN's `layers` counts the
/// input layer plus two per residual block, so it is odd).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HiddenLayers {
    #[serde(deserialize_with = "whole::<_, 1, 64>")]
    pub layers: usize,
    #[serde(deserialize_with = "whole::<_, 1, 10_000>")]
    pub width: usize,
    #[serde(deserialize_with = "real::<_, Fraction>")]
    pub dropout: f64,
}

/// DARNN's keys: a deterministic regression net per dimension, with the residual σ of each
/// dimension as its density.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DarnnConfig {
    #[serde(flatten)]
    pub hidden: HiddenLayers,
    /// The hidden activation (tanh, the paper's; leaky ReLU, the authors' code).
    #[serde(default, deserialize_with = "choice")]
    pub activation: Activation,
    /// An extra last hidden layer of this width before the output (0: none), as the
    /// authors' DARNN code has.
    #[serde(default, deserialize_with = "whole::<_, 0, 10_000>")]
    pub last_hidden_width: usize,
    #[serde(flatten)]
    pub trainer: TrainerConfig,
}

/// DMDN(D)'s keys: one joint D-component Gaussian mixture over every dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DmdnConfig {
    #[serde(deserialize_with = "whole::<_, 1, { crate::model::name::MAX_COMPONENTS }>")]
    pub components: usize,
    #[serde(flatten)]
    pub hidden: HiddenLayers,
    /// The residual batch-norm trunk and per-dimension μ/σ heads of the authors' code
    /// instead of the plain tanh MLP (false, the paper's Table 6).
    #[serde(default, deserialize_with = "flag")]
    pub residual: bool,
    #[serde(flatten)]
    pub trainer: TrainerConfig,
}

/// DARMDN(D)'s keys: a 1-D D-component mixture per dimension, on residual blocks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DarmdnConfig {
    #[serde(deserialize_with = "whole::<_, 1, { crate::model::name::MAX_COMPONENTS }>")]
    pub components: usize,
    #[serde(flatten)]
    pub hidden: HiddenLayers,
    #[serde(flatten)]
    pub trainer: TrainerConfig,
}

/// PETS's keys: an ensemble of joint Gaussians, each member on its own bootstrap resample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PetsConfig {
    #[serde(deserialize_with = "whole::<_, 1, 100>")]
    pub members: usize,
    #[serde(flatten)]
    pub hidden: HiddenLayers,
    #[serde(flatten)]
    pub trainer: TrainerConfig,
}

trained_by_engine!(DarnnConfig, DmdnConfig, PetsConfig);

impl FamilyConfig for DarmdnConfig {
    fn trainer(&self) -> Option<&TrainerConfig> {
        Some(&self.trainer)
    }
    fn trainer_mut(&mut self) -> Option<&mut TrainerConfig> {
        Some(&mut self.trainer)
    }
    fn validate(&self) -> Result<()> {
        if self.hidden.layers.is_multiple_of(2) {
            bail!("darmdn needs an odd number of layers (input layer + 2 per residual block)");
        }
        Ok(())
    }
}

/// The plain net of `hidden`: one component, one member, no family's extras.
fn plain(hidden: &HiddenLayers, trainer: &TrainerConfig) -> MdnArchitecture {
    MdnArchitecture {
        components: 1,
        layers: hidden.layers,
        width: hidden.width,
        dropout: hidden.dropout,
        members: 1,
        residual: false,
        activation: Activation::default(),
        last_hidden_width: 0,
        trainer: trainer.clone(),
    }
}

impl From<&DarnnConfig> for MdnArchitecture {
    fn from(c: &DarnnConfig) -> Self {
        MdnArchitecture {
            activation: c.activation,
            last_hidden_width: c.last_hidden_width,
            ..plain(&c.hidden, &c.trainer)
        }
    }
}

impl From<&DmdnConfig> for MdnArchitecture {
    fn from(c: &DmdnConfig) -> Self {
        MdnArchitecture {
            components: c.components,
            residual: c.residual,
            ..plain(&c.hidden, &c.trainer)
        }
    }
}

impl From<&DarmdnConfig> for MdnArchitecture {
    fn from(c: &DarmdnConfig) -> Self {
        MdnArchitecture {
            components: c.components,
            ..plain(&c.hidden, &c.trainer)
        }
    }
}

impl From<&PetsConfig> for MdnArchitecture {
    fn from(c: &PetsConfig) -> Self {
        MdnArchitecture {
            members: c.members,
            ..plain(&c.hidden, &c.trainer)
        }
    }
}
