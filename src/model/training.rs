//! The fit plumbing every trained family shares: checking and splitting a data set into
//! training and validation rows with standardisers fitted on the training rows, and cutting
//! one batched engine run back into per-model training records.

use std::ops::Range;

use anyhow::{bail, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::data::{self, Standardizer, Transitions};
use super::engine::{EpochRecord, SplitRule, Trained};

/// What training left behind, kept in the model's sidecar.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct TrainingInfo {
    /// The seed the fit was given (it draws the validation split and the initial weights).
    pub seed: u64,
    /// Content hash of the trace the training data came from.
    pub source_hash: String,
    /// Transitions in the training split.
    pub train_transitions: usize,
    /// Transitions held out for validation (0 for a fit without a validation split).
    pub val_transitions: usize,
    /// Wall-clock seconds the fit took (a batched run's time shared evenly by its models).
    pub train_seconds: f64,
    /// Re-initialisations after a NaN/inf loss, per unit (net, member or output dimension).
    pub retries: Vec<usize>,
    /// The loss of the kept weights, per unit: validation loss, or a GP's final objective.
    pub best_val_loss: Vec<f64>,
    /// Losses and learning rates of every epoch (GP: optimiser iteration), per unit.
    pub history: Vec<EpochRecord>,
    /// Where it trained (`cuda:0`); absent for the CPU, so CPU sidecars read as before.
    #[serde(default = "cpu_name", skip_serializing_if = "is_cpu_name")]
    pub trained_on: String,
    /// The health checks of this fit and of the attempts before it (`metrics::health`);
    /// absent in sidecars written before the checks existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub health: Option<FitHealth>,
}

/// The health checks a fit went through: one per attempt, the kept fit's last.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct FitHealth {
    /// One check per fit tried, in order; the last is the kept fit's.
    pub attempts: Vec<HealthCheck>,
    /// True when the last attempt failed too and was kept on request (`--keep-unhealthy`).
    pub kept_unhealthy: bool,
}

impl FitHealth {
    /// How many times the fit was retried (attempts after the first).
    pub fn retries(&self) -> usize {
        self.attempts.len().saturating_sub(1)
    }
    /// What the failed attempts failed, one clause each (`attempt 1 (seed …): …`), or None
    /// for a fit that was healthy at once.
    pub fn failures(&self) -> Option<String> {
        let failed: Vec<String> = self
            .attempts
            .iter()
            .enumerate()
            .filter_map(|(i, a)| {
                a.failed
                    .as_ref()
                    .map(|why| format!("attempt {} (seed {}): {why}", i + 1, a.seed))
            })
            .collect();
        (!failed.is_empty()).then(|| failed.join("; "))
    }
}

/// A number that JSON cannot hold (NaN, ±∞) written as null and read back as NaN, so that
/// the sidecar of a fit kept with non-finite predictions stays readable.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub(super) fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// One attempt's check, computed on the fit's own rows.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct HealthCheck {
    /// The seed this attempt was fitted with (a retry's derived seed after the first).
    pub seed: u64,
    /// The rows the check scored (all of the fit's, up to a cap).
    pub rows: usize,
    /// R2 of the teacher-forced mean, averaged over dimensions (NaN for non-finite
    /// predictions, which JSON writes as null).
    #[serde(with = "nan_as_null")]
    pub r2: f64,
    /// ARLin's R2 on the same rows (None where ARLin cannot model the system).
    pub baseline_r2: Option<f64>,
    /// LR on the same rows (None for a model without a density).
    pub lr: Option<f64>,
    /// ARLin's LR on the same rows (None where ARLin cannot model the system).
    pub baseline_lr: Option<f64>,
    /// Over continuous dimensions, the smallest median predictive standard deviation
    /// relative to the mean's median absolute error (1e12 where the error is round-off) and the
    /// largest relative to the dimension's own standard deviation (None without a density).
    pub sigma_ratio: Option<(f64, f64)>,
    /// Which check failed and by how much; None for a healthy fit.
    pub failed: Option<String>,
}

fn cpu_name() -> String {
    "cpu".to_string()
}

fn is_cpu_name(name: &str) -> bool {
    name == "cpu"
}

impl TrainingInfo {
    /// The record of one model whose units are `units` of a batched run.
    pub fn of_units(
        trained: &Trained,
        units: Range<usize>,
        split: &SplitSizes,
        seconds: f64,
    ) -> Self {
        let pick = |v: &[f64]| v[units.clone()].to_vec();
        TrainingInfo {
            seed: split.seed,
            source_hash: split.source_hash.clone(),
            train_transitions: split.train,
            val_transitions: split.val,
            train_seconds: seconds,
            retries: trained.retries[units.clone()].to_vec(),
            best_val_loss: pick(&trained.best_val_loss),
            trained_on: super::device::name(trained.device),
            history: trained
                .history
                .iter()
                .map(|r| EpochRecord {
                    epoch: r.epoch,
                    train_loss: pick(&r.train_loss),
                    val_loss: pick(&r.val_loss),
                    lr: pick(&r.lr),
                })
                .collect(),
            health: None,
        }
    }

    /// Sum over the model's units of their best validation loss (the loop's `val_loss`).
    pub fn total_best_val_loss(&self) -> f64 {
        self.best_val_loss.iter().sum()
    }
}

/// Splits rows 0..n into (train, val) by `rule`; the random rule draws from `rng`.
fn split_by(
    n: usize,
    val_fraction: f64,
    rule: SplitRule,
    rng: &mut ChaCha8Rng,
) -> (Vec<usize>, Vec<usize>) {
    match rule {
        SplitRule::Random => split_rows(n, val_fraction, rng),
        SplitRule::Stable { key } => stable_split_rows(n, val_fraction, key),
    }
}

/// Row i validates iff the uniform number hashed from (key, i) is below `val_fraction`; a row
/// keeps its role however many rows follow it. At least one row trains.
fn stable_split_rows(n: usize, val_fraction: f64, key: u64) -> (Vec<usize>, Vec<usize>) {
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for i in 0..n {
        // The top 53 bits of the derived seed as a uniform number in [0, 1).
        let u = (crate::seeds::derive_seed(key ^ 0x5b17_5ab1, i as u64) >> 11) as f64
            / (1u64 << 53) as f64;
        if u < val_fraction {
            val.push(i);
        } else {
            train.push(i);
        }
    }
    if train.is_empty() {
        train.push(val.remove(0));
    }
    (train, val)
}

/// Splits rows 0..n into (train, val) at random.
fn split_rows(n: usize, val_fraction: f64, rng: &mut ChaCha8Rng) -> (Vec<usize>, Vec<usize>) {
    let mut rows: Vec<usize> = (0..n).collect();
    rows.shuffle(rng);
    let n_val = ((n as f64) * val_fraction).round() as usize;
    let n_val = n_val.min(n.saturating_sub(1));
    let val = rows[..n_val].to_vec();
    let mut train = rows[n_val..].to_vec();
    train.sort_unstable();
    (train, val)
}

/// What a fitted model remembers of its split.
pub struct SplitSizes {
    pub seed: u64,
    pub source_hash: String,
    pub train: usize,
    pub val: usize,
}

/// A data set as every trained family sees it: checked, split at random into training and
/// validation rows, with the standardisers fitted on the training rows (identities when the
/// model trains on raw values).
pub(crate) struct Split {
    /// The data's system, resolved once.
    pub system: &'static dyn crate::system::System,
    pub train: Transitions,
    pub val: Transitions,
    pub features: Standardizer,
    pub targets: Standardizer,
    pub sizes: SplitSizes,
    /// The generator after the split (PETS draws its bootstrap resamples from it).
    pub rng: ChaCha8Rng,
}

impl Split {
    pub(crate) fn new(
        data: &Transitions,
        val_fraction: f64,
        rule: SplitRule,
        seed: u64,
        standardize: bool,
    ) -> Result<Self> {
        let system = data.system;
        if data.len() < 2 {
            bail!("need at least 2 transitions to train, got {}", data.len());
        }
        let d = data.observation_dim;
        let spec = system.spec();
        data::check_class_codes(spec, data)?;
        let discrete: Vec<bool> = data::target_classes(spec).iter().map(|&n| n > 0).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5b17_0000);
        let (train_rows, val_rows) = split_by(data.len(), val_fraction, rule, &mut rng);
        let train = data.select(&train_rows);
        let val = data.select(&val_rows);
        let fx = data::features(spec, &train.observations, &train.actions, d);
        let fdim = data::feature_dim(spec);
        let (features, targets) = if standardize {
            (
                Standardizer::fit(&fx, fdim),
                Standardizer::fit(&train.next, d).pass_through(&discrete),
            )
        } else {
            (Standardizer::identity(fdim), Standardizer::identity(d))
        };
        Ok(Split {
            system,
            features,
            targets,
            sizes: SplitSizes {
                seed,
                source_hash: data.source_hash.clone(),
                train: train.len(),
                val: val.len(),
            },
            train,
            val,
            rng,
        })
    }

    /// Standardised feature rows of `t`.
    pub(crate) fn inputs(&self, t: &Transitions) -> Vec<f32> {
        self.features.apply(&data::features(
            self.system.spec(),
            &t.observations,
            &t.actions,
            t.observation_dim,
        ))
    }

    /// Standardised target rows of `t`.
    pub(crate) fn outputs(&self, t: &Transitions) -> Vec<f32> {
        self.targets.apply(&t.next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_keeps_every_row_once_and_rounds_the_validation_share() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (train, val) = split_rows(10, 0.25, &mut rng);
        // round(2.5) = 3 validation rows; the training rows come back sorted.
        assert_eq!((train.len(), val.len()), (7, 3));
        assert!(train.windows(2).all(|w| w[0] < w[1]));
        let mut all: Vec<usize> = train.iter().chain(&val).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
        // Never every row for validation.
        let (train, _) = split_rows(2, 0.99, &mut rng);
        assert_eq!(train.len(), 1);
    }

    #[test]
    fn a_stable_split_keeps_each_rows_role_as_rows_are_appended() {
        let (train_small, val_small) = stable_split_rows(2000, 0.1, 7);
        let (train_big, val_big) = stable_split_rows(4000, 0.1, 7);
        // The first 2000 rows keep their roles; the share is near 10 %.
        assert_eq!(
            val_big
                .iter()
                .copied()
                .filter(|&i| i < 2000)
                .collect::<Vec<_>>(),
            val_small
        );
        assert!(train_small.iter().all(|i| train_big.contains(i)));
        let share = val_big.len() as f64 / 4000.0;
        assert!((0.085..0.115).contains(&share), "{share}");
        // Another key, another split; at least one row always trains.
        assert_ne!(stable_split_rows(2000, 0.1, 8).1, val_small);
        assert_eq!(stable_split_rows(3, 1.0, 7).0.len(), 1);
    }
}
