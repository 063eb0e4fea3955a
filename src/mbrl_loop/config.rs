//! A loop run's definition: `run.json`'s text form ([`LoopConfig`], names as the user gave
//! them, so that old run folders stay readable whatever the parsers learn) and the run with
//! those names resolved once ([`LoopRun`]: the system, the model's spec, the planner's), which
//! is what the loop runs. Resolving checks the whole definition.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::metrics::health;
use crate::model::{ClipObservations, ModelSpec, WrapAngles};
use crate::planning::PlannerSpec;
use crate::system::{self, System};

/// The run's definition, saved as `run.json`; `--resume` reads it back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopConfig {
    /// The system's name, as `--system` gave it.
    pub system: String,
    /// The model's name, as `--model` gave it (e.g. `darmdn:10`).
    pub model: String,
    /// The `--set KEY=VALUE` overrides of the model's preset, in the order given.
    pub overrides: Vec<String>,
    /// The planner's name, as `--planner` gave it (e.g. `rs:100`).
    pub planner: String,
    /// Epochs per seed, at least 2; epoch 1 runs the random policy.
    pub epochs: usize,
    /// Steps per epoch's episode (fewer where a terminating system ends it early).
    pub steps: usize,
    /// The seeds, each run on its own.
    pub seeds: Vec<u64>,
    /// Log the planner's predicted trajectories at every step to an MCAP file in the seed's
    /// folder (for debugging).
    pub log_plans: bool,
    /// Whether the planner's predicted angles are wrapped (runs from before the option have
    /// none in their run.json: `auto`, which is what they did).
    #[serde(default)]
    pub wrap_angles: WrapAngles,
    /// Whether the planner's predicted bounded observables are clipped (absent: off, what
    /// runs before the option did).
    #[serde(default, skip_serializing_if = "ClipObservations::is_off")]
    pub clip_observations: ClipObservations,
    /// Warm start: every fit after the first starts from the previous epoch's saved weights
    /// and trains for this many epochs; all fits split their rows stably. None (and runs from
    /// before the option) train from scratch, the paper's protocol.
    #[serde(default)]
    pub warm_start: Option<usize>,
    /// The initial learning rate of the warm-started fits (None: the preset's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start_lr: Option<f64>,
    /// The first epoch whose fit warm-starts; the fits before it train from scratch with the
    /// preset's budget (None: 3, right after the first fit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start_from: Option<usize>,
    /// Fits an epoch's model may take when its health check fails (`metrics::health`);
    /// absent: the default, which runs from before the check also get.
    #[serde(
        default = "health::default_attempts",
        skip_serializing_if = "is_default_fit_attempts"
    )]
    pub fit_attempts: usize,
    /// Plan with the last attempt of a fit that never passed its check (marked in
    /// `epochs.parquet`) instead of stopping the seed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub keep_unhealthy: bool,
}

fn is_default_fit_attempts(n: &usize) -> bool {
    *n == health::DEFAULT_ATTEMPTS
}

/// How the fits from epoch `from` on start: from the previous epoch's model, for `epochs`
/// epochs, at `lr` (None: the preset's learning rate).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarmStart {
    /// Training epochs of each warm-started fit.
    pub epochs: usize,
    /// The warm-started fits' initial learning rate (None: the preset's).
    pub lr: Option<f64>,
    /// The first loop epoch whose fit warm-starts (at least [`FIRST_WARM_EPOCH`]).
    pub from: usize,
}

/// The first epoch that can warm-start: epoch 1 is random and epoch 2's fit is the first.
pub const FIRST_WARM_EPOCH: usize = 3;

impl LoopConfig {
    /// How the run's fits are health-checked.
    pub fn health(&self) -> health::HealthPolicy {
        health::HealthPolicy {
            attempts: self.fit_attempts,
            keep_unhealthy: self.keep_unhealthy,
        }
    }

    /// The run's warm start, if it has one.
    pub fn warm(&self) -> Option<WarmStart> {
        self.warm_start.map(|epochs| WarmStart {
            epochs,
            lr: self.warm_start_lr,
            from: self.warm_start_from.unwrap_or(FIRST_WARM_EPOCH),
        })
    }

    /// Resolves the run's names (system, model and `--set`, planner) and checks the whole
    /// definition: the one place a run's text becomes the things it runs.
    pub fn resolve(&self) -> Result<LoopRun> {
        if let Some(lr) = self.warm_start_lr {
            if self.warm_start.is_none() {
                bail!("--warm-start-lr needs --warm-start");
            }
            if !(lr > 0.0 && lr.is_finite()) {
                bail!("--warm-start-lr must be positive, got {lr}");
            }
        }
        if let Some(from) = self.warm_start_from {
            if self.warm_start.is_none() {
                bail!("--warm-start-from needs --warm-start");
            }
            if from < FIRST_WARM_EPOCH {
                bail!(
                    "--warm-start-from must be at least {FIRST_WARM_EPOCH} (epoch 1 is random, epoch 2 is the first fit), got {from}"
                );
            }
        }
        let system = system::by_name(&self.system)?;
        if let Some(why) = system.planning_refused() {
            bail!("the loop plans with a learned model: {why}");
        }
        let model = ModelSpec::parse(&self.model, &self.overrides)?;
        let planner = PlannerSpec::parse(&self.planner)?;
        if planner.on_true_dynamics {
            bail!(
                "the loop plans with its learned model: use rs:N, cem:N, icem:N or mppi:N, not {}",
                self.planner
            );
        }
        if let Some(budget) = self.warm_start {
            if !model.config.family().trains_by_gradient() {
                bail!(
                    "--warm-start needs a model trained by gradient steps (darmdn, darnn, dmdn, pets, vae, realnvp), not {}",
                    self.model
                );
            }
            if budget == 0 {
                bail!("--warm-start needs at least 1 training epoch");
            }
        }
        if self.epochs < 2 {
            bail!(
                "--epochs must be at least 2 (epoch 1 is the random policy), got {}",
                self.epochs
            );
        }
        if self.steps == 0 || self.seeds.is_empty() {
            bail!("--steps and --seeds must not be empty");
        }
        Ok(LoopRun {
            config: self.clone(),
            system,
            model,
            planner,
        })
    }
}

/// A run's definition with its names resolved: made once, by [`LoopConfig::resolve`], where
/// the run enters (the CLI, a sweep's cells), and handed to everything that runs it.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopRun {
    /// The text form, as `run.json` holds it.
    pub config: LoopConfig,
    /// The system the loop runs on, resolved from `config.system`.
    pub system: &'static dyn System,
    /// The model trained at every epoch, parsed from `config.model` and its overrides.
    pub model: ModelSpec,
    /// The planner that acts with the learned model, parsed from `config.planner`.
    pub planner: PlannerSpec,
}

/// `0..3` → `[0, 1, 2]`; `0,4,7` → `[0, 4, 7]`; `5` → `[5]`.
pub fn parse_seeds(s: &str) -> Result<Vec<u64>> {
    if let Some((a, b)) = s.split_once("..") {
        let (a, b): (u64, u64) = (a.trim().parse()?, b.trim().parse()?);
        if b <= a {
            bail!("--seeds {s}: empty range");
        }
        return Ok((a..b).collect());
    }
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<u64>()
                .with_context(|| format!("--seeds {s}: '{x}' is not a seed"))
        })
        .collect()
}
