//! The typed values of model settings: every key of a family's configuration struct names
//! its accepted range or choices once, on the field, through the `deserialize_with` helpers
//! here, and the trainer's keys shared by every family of nets ([`TrainerConfig`]).
//!
//! The helpers' errors say only what the value must be ("must be a whole number in
//! 1..=64"); `model::config` adds the key and the value the user wrote, so a preset, a
//! sidecar and a `--set` are checked by the same code.

use std::fmt;

use anyhow::Result;
use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer, Serialize};

/// A whole number in `MIN..=MAX`: wide enough for any model of this field, narrow enough
/// that a typo (`components=1000000`) is refused before anything is allocated.
pub(crate) fn whole<'de, D: Deserializer<'de>, const MIN: usize, const MAX: usize>(
    d: D,
) -> Result<usize, D::Error> {
    match toml::Value::deserialize(d)?.as_integer() {
        Some(v) if v >= MIN as i64 && v <= MAX as i64 => Ok(v as usize),
        _ => Err(D::Error::custom(format!(
            "must be a whole number in {MIN}..={MAX}"
        ))),
    }
}

/// The interval a real-valued key accepts.
pub(crate) trait Interval {
    const MIN: f64;
    const MAX: f64;
    /// `MIN` itself is excluded.
    const OPEN_MIN: bool;
    /// `MAX` itself is excluded.
    const OPEN_MAX: bool;
}

/// Defines the marker types of [`Interval`].
macro_rules! intervals {
    ($($(#[$doc:meta])* $name:ident = $open_min:literal $min:literal, $max:literal $open_max:literal;)*) => {
        $($(#[$doc])* pub(crate) struct $name;
        impl Interval for $name {
            const MIN: f64 = $min;
            const MAX: f64 = $max;
            const OPEN_MIN: bool = $open_min;
            const OPEN_MAX: bool = $open_max;
        })*
    };
}

intervals! {
    /// (0, 1e6]: a learning rate, allowed up to where it can only diverge (not a resource).
    Rate = true 0.0, 1e6 false;
    /// [0, 1): dropout and validation fractions.
    Fraction = false 0.0, 1.0 true;
    /// (0, 1]: the plateau schedule's factor.
    Factor = true 0.0, 1.0 false;
    /// [0, 1]: floors and decays.
    Unit = false 0.0, 1.0 false;
    /// (0, 100]: a starting noise variance in standardised units.
    Noise = true 0.0, 100.0 false;
}

/// A finite real in the interval `I` (whole numbers are accepted: `lr=1`).
pub(crate) fn real<'de, D: Deserializer<'de>, I: Interval>(d: D) -> Result<f64, D::Error> {
    let value = toml::Value::deserialize(d)?;
    let v = value
        .as_float()
        .or_else(|| value.as_integer().map(|i| i as f64));
    let inside = |v: f64| {
        v.is_finite()
            && if I::OPEN_MIN { v > I::MIN } else { v >= I::MIN }
            && if I::OPEN_MAX { v < I::MAX } else { v <= I::MAX }
    };
    match v {
        Some(v) if inside(v) => Ok(v),
        _ => Err(D::Error::custom(format!(
            "must be a number in {}{}, {}{}",
            if I::OPEN_MIN { "(" } else { "[" },
            I::MIN,
            I::MAX,
            if I::OPEN_MAX { ")" } else { "]" }
        ))),
    }
}

/// `true` or `false`, nothing else.
pub(crate) fn flag<'de, D: Deserializer<'de>>(d: D) -> Result<bool, D::Error> {
    toml::Value::deserialize(d)?
        .as_bool()
        .ok_or_else(|| D::Error::custom("must be true or false"))
}

/// One of the names of a choice enum (its serde spelling); the error lists them, as serde's
/// own derive knows them.
pub(crate) fn choice<'de, D: Deserializer<'de>, T: DeserializeOwned>(d: D) -> Result<T, D::Error> {
    let value = toml::Value::deserialize(d)?;
    // A non-string is looked up as a name no enum has, so its error lists the choices too.
    let name = value.as_str().unwrap_or("\u{0}");
    T::deserialize(serde::de::value::StrDeserializer::<Choices>::new(name)).map_err(|e| {
        match e.expected {
            Some(names) => D::Error::custom(format!("must be one of {}", names.join(", "))),
            None => D::Error::custom(e.message),
        }
    })
}

/// The error [`choice`] deserialises with: it keeps the names serde's derive expected.
#[derive(Debug)]
struct Choices {
    expected: Option<&'static [&'static str]>,
    message: String,
}

impl fmt::Display for Choices {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Choices {}

impl serde::de::Error for Choices {
    fn custom<T: fmt::Display>(message: T) -> Self {
        Choices {
            expected: None,
            message: message.to_string(),
        }
    }
    fn unknown_variant(_: &str, expected: &'static [&'static str]) -> Self {
        Choices {
            expected: Some(expected),
            message: String::new(),
        }
    }
}

/// What every family's configuration struct offers beyond its keys; the defaults fit a
/// family without a trainer (ARLin).
pub trait FamilyConfig {
    /// The trainer's shared keys, for a family trained by the gradient engine.
    fn trainer(&self) -> Option<&TrainerConfig> {
        None
    }
    /// The same keys, mutable, so that a run can override them (epochs, learning rate);
    /// None for a family without a trainer.
    fn trainer_mut(&mut self) -> Option<&mut TrainerConfig> {
        None
    }
    /// Training epochs (GP: optimiser iterations); None for a closed-form fit.
    fn epochs(&self) -> Option<usize> {
        self.trainer().map(|t| t.epochs)
    }
    /// Checks across keys that a key's own range cannot express.
    fn validate(&self) -> Result<()> {
        Ok(())
    }
}

/// Implements [`FamilyConfig`] for configuration structs whose `trainer` field holds the
/// trainer's keys and that need no check across keys.
macro_rules! trained_by_engine {
    ($($config:ty),* $(,)?) => {$(
        impl $crate::model::settings::FamilyConfig for $config {
            fn trainer(&self) -> Option<&$crate::model::settings::TrainerConfig> {
                Some(&self.trainer)
            }
            fn trainer_mut(&mut self) -> Option<&mut $crate::model::settings::TrainerConfig> {
                Some(&mut self.trainer)
            }
        }
    )*};
}
pub(crate) use trained_by_engine;

fn yes() -> bool {
    true
}

/// The batched trainer's settings, shared by every family of nets (flattened into each
/// family's configuration). Keys added after the first sidecars default to the behaviour
/// they had before, so old sidecars still load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainerConfig {
    /// Initial learning rate of every net, in (0, 1e6].
    #[serde(deserialize_with = "real::<_, Rate>")]
    pub lr: f64,
    /// Passes over the training transitions, 1 to 100 000.
    #[serde(deserialize_with = "whole::<_, 1, 100_000>")]
    pub epochs: usize,
    /// Transitions per minibatch (capped at the training set's size).
    #[serde(deserialize_with = "whole::<_, 1, 1_000_000>")]
    pub batch: usize,
    /// Fraction of the transitions drawn at random for validation (best-weights selection).
    #[serde(deserialize_with = "real::<_, Fraction>")]
    pub val_fraction: f64,
    /// What the plateau schedule multiplies the learning rate by when it cuts it, in (0, 1].
    #[serde(deserialize_with = "real::<_, Factor>")]
    pub plateau_factor: f64,
    /// Epochs without a validation improvement the schedule tolerates; one more cuts the rate.
    #[serde(deserialize_with = "whole::<_, 0, 100_000>")]
    pub plateau_patience: usize,
    /// Epochs after a cut during which the schedule counts no epoch as bad.
    #[serde(deserialize_with = "whole::<_, 0, 100_000>")]
    pub plateau_cooldown: usize,
    /// When the plateau schedule counts a validation loss as an improvement.
    #[serde(default, deserialize_with = "choice")]
    pub plateau_rule: PlateauRule,
    /// Floor the plateau schedule never cuts the learning rate below, in [0, 1].
    #[serde(deserialize_with = "real::<_, Unit>")]
    pub min_lr: f64,
    /// Re-initialisations allowed per net after a NaN/inf loss before training fails.
    #[serde(deserialize_with = "whole::<_, 0, 100>")]
    pub retries: usize,
    /// End the fit at the first epoch where every net's learning rate is at `min_lr`: from
    /// there on the schedule can no longer change, and the epochs left are at the smallest
    /// step size (`reports/stop_at_floor.md` measures what they still change).
    #[serde(default, deserialize_with = "flag")]
    pub stop_at_floor: bool,
    /// Standardise inputs and targets with the training rows' mean and standard deviation
    /// (the default, as the paper describes); false trains on raw values, as the authors'
    /// DARMDN code does.
    #[serde(default = "yes", deserialize_with = "flag")]
    pub standardize: bool,
    /// Adam with the AMSGrad maximum of the second moments (the default); false is plain
    /// Adam, as the authors' DARNN code trains.
    #[serde(default = "yes", deserialize_with = "flag")]
    pub amsgrad: bool,
    /// Which epoch's weights a fit keeps.
    #[serde(default, deserialize_with = "choice")]
    pub keep_weights: KeepWeights,
    /// Skip an epoch's last, incomplete minibatch (`DataLoader(drop_last=True)`, as the
    /// authors' DARMDN code trains) instead of filling it from the start of the epoch's
    /// permutation (the default; sidecars from before the key read as that).
    #[serde(default, deserialize_with = "flag")]
    pub drop_last: bool,
}

/// Which epoch's weights a fit keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeepWeights {
    /// Each net's weights of its best validation epoch (the paper's protocol).
    #[default]
    BestValidation,
    /// The weights after the last epoch: the authors' RealNVP code returns its model as
    /// trained (`mbrltools.pytorch_utils.train` without `return_best_model`).
    LastEpoch,
}

/// The plateau schedule's improvement test, relative threshold 1e-4 either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlateauRule {
    /// Better than best − 1e-4·|best|: a real relative improvement whatever the loss's sign
    /// (our default; the negative log-likelihoods of density nets are often negative).
    #[default]
    SignAware,
    /// PyTorch's ReduceLROnPlateau (mode min, threshold_mode rel): better than
    /// best·(1 − 1e-4), which for a negative best also accepts a slightly *worse* loss, so the
    /// rate is cut less often. The authors' code trains with it.
    Torch,
}

/// The hidden activation of the plain MLPs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// The paper's (Table 6).
    #[default]
    Tanh,
    /// max(x, 0.01·x), PyTorch's default slope: the authors' DARNN code.
    LeakyRelu,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize)]
    struct Probe {
        #[serde(default, deserialize_with = "whole::<_, 1, 64>")]
        layers: usize,
        #[serde(default, deserialize_with = "real::<_, Fraction>")]
        dropout: f64,
        #[serde(default, deserialize_with = "choice")]
        rule: PlateauRule,
        #[serde(default, deserialize_with = "flag")]
        on: bool,
    }

    fn probe(src: &str) -> Result<Probe, String> {
        toml::from_str(src).map_err(|e| e.message().to_string())
    }

    #[test]
    fn values_are_checked_against_their_field_and_say_what_they_must_be() {
        let p = probe("layers = 3\ndropout = 0\nrule = 'torch'\non = true").unwrap();
        assert_eq!(
            (p.layers, p.dropout, p.rule, p.on),
            (3, 0.0, PlateauRule::Torch, true)
        );
        assert_eq!(
            probe("layers = 65").unwrap_err(),
            "must be a whole number in 1..=64"
        );
        assert_eq!(
            probe("layers = 2.0").unwrap_err(),
            "must be a whole number in 1..=64"
        );
        assert_eq!(
            probe("dropout = 1").unwrap_err(),
            "must be a number in [0, 1)"
        );
        assert_eq!(
            probe("dropout = nan").unwrap_err(),
            "must be a number in [0, 1)"
        );
        assert_eq!(
            probe("rule = 'pytorch'").unwrap_err(),
            "must be one of sign_aware, torch"
        );
        assert_eq!(
            probe("rule = 3").unwrap_err(),
            "must be one of sign_aware, torch"
        );
        assert_eq!(probe("on = 'yes'").unwrap_err(), "must be true or false");
    }
}
