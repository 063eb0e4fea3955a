//! Whether a fit trained: the health check every fit passes before it is written or used, and
//! the fit that retries a failed one from a derived seed.
//!
//! The check scores the model on its own training rows with the same formulas as the metric
//! table (R2 of the teacher-forced mean, LR against the targets' own Gaussian), beside ARLin's
//! least squares fitted on the same rows. A net that did not train (DMDN(10) on one fold of
//! the raw linear Acrobot data: R2 0.011 on its own rows where the other nine folds reach
//! 0.77–0.98 and ARLin 0.70) is caught here instead of being averaged into a table or handed
//! to a planner. `docs/health.md` says where each threshold comes from.

use std::borrow::Cow;

use anyhow::Result;

use super::{density_scores, mean_std};
use crate::model::{
    self, engine::EpochProgress, FitHealth, HealthCheck, ModelSpec, SystemModel, TrainOptions,
    Transitions,
};
use crate::seeds::derive_seed;

/// The check scores at most this many of a fit's rows (evenly spaced): every row of the
/// paper's data sets (4,500 transitions a fold), a bounded cost on a user's million.
pub(crate) const MAX_CHECK_ROWS: usize = 20_000;

/// R2 on the fit's own rows may fall at most this far below ARLin's on the same rows. The
/// healthy fits of the committed Table 4 runs fall at most 0.135 below (DARMDN(1) on the raw
/// linear data, whose one Gaussian cannot follow an angle that wraps); the failed DMDN(10)
/// fold falls 0.68 below.
pub(crate) const R2_SHORTFALL: f64 = 0.25;

/// LR on the fit's own rows must reach this, or ARLin's LR where that is lower (data that
/// even the least squares cannot predict): the model must beat the targets' own Gaussian by
/// a margin. The committed healthy fits' lowest is 2.4 (ARLin), their lowest net 8.3 (VAE).
pub(crate) const MIN_LR: f64 = 1.2;

/// The median predictive standard deviation of a continuous dimension must be at least the
/// first of these times the median absolute error of the model's mean on the same rows
/// (a calibrated Gaussian's is 1.48 times; below, the
/// predictive collapsed onto its mean: every error an outlier) and at most the second times
/// the dimension's own standard deviation (above, it is wider than knowing nothing).
pub(crate) const SIGMA_BOUNDS: (f64, f64) = (1e-2, 3.0);

/// The σ-to-error ratio recorded for a dimension whose mean is exact (round-off errors).
const SIGMA_RATIO_CAP: f64 = 1e12;

/// How many fits a failed fit may take in all (the first and its retries).
pub(crate) const DEFAULT_ATTEMPTS: usize = 3;

/// [`DEFAULT_ATTEMPTS`], for serde's `default = …` of the files that hold a policy.
pub(crate) fn default_attempts() -> usize {
    DEFAULT_ATTEMPTS
}

/// The stream of [`derive_seed`] that retry `attempt` (1, 2, …) of a fit seeded `seed`
/// draws from: the same run retries the same way.
const RETRY_STREAM: u64 = 0x6ea1_7000;

/// How many attempts a fit gets and what happens when the last fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HealthPolicy {
    /// Fits in all, at least 1.
    pub attempts: usize,
    /// Keep (and mark) the last attempt's model when it fails, instead of failing.
    pub keep_unhealthy: bool,
}

impl HealthPolicy {
    /// What the benchmarks fit with: checked once (a healthy fit pays only the check, so
    /// figures stay comparable), never retried, and kept whatever it says: a benchmark times
    /// fits, it does not judge them.
    pub const TIMING: HealthPolicy = HealthPolicy {
        attempts: 1,
        keep_unhealthy: true,
    };
}

impl Default for HealthPolicy {
    fn default() -> Self {
        HealthPolicy {
            attempts: DEFAULT_ATTEMPTS,
            keep_unhealthy: false,
        }
    }
}

/// The error of a fit that never passed its check: the data set (`fold 3`, `epoch 7`, or
/// empty), the model, how many fits were tried and what the last one failed. A type of its
/// own, so that hosts can tell it from bad input (the Python package raises
/// `microbrl.UnhealthyFitError`).
#[derive(Debug, Clone, PartialEq)]
pub struct UnhealthyFit {
    /// The data set the fit was on (`fold 3`, `epoch 7`); empty when there is only one.
    pub at: String,
    /// The model's spec name.
    pub model: String,
    /// Fits tried, the first included.
    pub attempts: usize,
    /// What the last attempt's check failed on.
    pub why: String,
}

impl std::fmt::Display for UnhealthyFit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if !self.at.is_empty() {
            write!(f, "{}: ", self.at)?;
        }
        write!(
            f,
            "{} failed its health check after {} attempt(s): {} (--keep-unhealthy keeps it, marked)",
            self.model, self.attempts, self.why
        )
    }
}

impl std::error::Error for UnhealthyFit {}

/// ARLin's scores on the rows a check scores, the bar a fit is held to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Baseline {
    pub r2: f64,
    pub lr: f64,
}

/// The evenly spaced rows (at most [`MAX_CHECK_ROWS`]) of `data` that a check scores.
fn check_rows(data: &Transitions) -> Cow<'_, Transitions> {
    let n = data.len();
    if n <= MAX_CHECK_ROWS {
        return Cow::Borrowed(data);
    }
    let rows: Vec<usize> = (0..MAX_CHECK_ROWS)
        .map(|i| i * n / MAX_CHECK_ROWS)
        .collect();
    Cow::Owned(data.select(&rows))
}

/// R2 (averaged over dimensions), LR and the σ ratios of `m` on `rows`.
fn scores(
    m: &dyn SystemModel,
    rows: &Transitions,
) -> Result<(f64, Option<f64>, Option<(f64, f64)>)> {
    let d = rows.observation_dim;
    let n = rows.len();
    let truth = super::targets_by_dimension(rows);
    let mean = m.teacher_forced_mean(rows)?;
    let r2_all = super::r2_by_dimension(&mean, &truth).iter().sum::<f64>() / d as f64;
    let finite_mean = mean.iter().all(|v| v.is_finite());
    let r2_all = if finite_mean { r2_all } else { f64::NAN };
    let predictive = m.predictive(rows)?;
    let Some(columns) = predictive.columns() else {
        return Ok((r2_all, None, None));
    };
    let (_, all) = density_scores(columns, &truth);
    // Per continuous dimension: the median predictive σ against the mean's median absolute
    // error on the same rows (collapse: the predictive never covers the truth; the median,
    // because a mixture's mean can be far off on the few rows where its modes split) and
    // against the dimension's own standard deviation (explosion: wider than knowing
    // nothing). An exact fit of a deterministic dimension has both σ and error near 0, and is
    // not collapsed.
    let mut ratio: Option<(f64, f64)> = None;
    for (j, (column, y)) in columns.iter().zip(&truth).enumerate() {
        if column.discrete {
            continue;
        }
        let (_, own) = mean_std(y);
        let mut errors: Vec<f64> = (0..n).map(|i| (mean[i * d + j] - y[i]).abs()).collect();
        errors.sort_by(f64::total_cmp);
        let error = errors[n / 2];
        let mut sd: Vec<f64> = (0..n).map(|i| column.std(i)).collect();
        sd.sort_by(f64::total_cmp);
        let median = sd[n / 2];
        // Errors below 1e-9 of the dimension's spread are round-off: nothing to cover (the
        // ratio is capped so that the sidecar's JSON holds a number).
        let to_error = if error > 1e-9 * own {
            (median / error).min(SIGMA_RATIO_CAP)
        } else {
            SIGMA_RATIO_CAP
        };
        let to_own = if own > 0.0 { median / own } else { 0.0 };
        ratio = Some(match ratio {
            None => (to_error, to_own),
            Some((lo, hi)) => (lo.min(to_error), hi.max(to_own)),
        });
    }
    // Non-finite predictions fail the finite check; their ratios mean nothing.
    let ratio = ratio.filter(|(a, b)| a.is_finite() && b.is_finite());
    let lr = if columns
        .iter()
        .all(|c| c.means.iter().chain(&c.sigmas).all(|v| v.is_finite()))
    {
        all.lr
    } else {
        f64::NAN
    };
    Ok((r2_all, Some(lr), ratio))
}

/// ARLin fitted and scored on the check rows of `data`, or None where ARLin cannot model the
/// system (binary and categorical observables) or its least squares has no solution.
pub(crate) fn baseline(data: &Transitions) -> Option<Baseline> {
    let spec = ModelSpec::parse("arlin", &[]).ok()?;
    let arlin = model::fit(&spec, data, 0).ok()?;
    let (r2, lr, _) = scores(arlin.as_ref(), &check_rows(data)).ok()?;
    Some(Baseline { r2, lr: lr? })
}

/// The health check of `m`, fitted on `data` with `seed`, against `baseline`.
pub(crate) fn check(
    m: &dyn SystemModel,
    data: &Transitions,
    seed: u64,
    baseline: Option<Baseline>,
) -> Result<HealthCheck> {
    let rows = check_rows(data);
    let (r2_own, lr, sigma_ratio) = scores(m, &rows)?;
    let mut failed = None;
    if !r2_own.is_finite() || lr.is_some_and(|v| v.is_nan()) {
        failed = Some("its predictions are not finite on its own rows".to_string());
    } else if let Some(b) = baseline.filter(|b| r2_own < b.r2 - R2_SHORTFALL) {
        failed = Some(format!(
            "R2 {r2_own:.3} on its own rows, more than {R2_SHORTFALL} below ARLin's {:.3} on the same rows",
            b.r2
        ));
    } else if let Some(lr) = lr {
        let floor = baseline.map_or(MIN_LR, |b| MIN_LR.min(b.lr));
        if lr < floor {
            failed = Some(format!(
                "LR {lr:.2} on its own rows, below {floor:.2} (the targets' own Gaussian scores 1)"
            ));
        } else if let Some((to_error, to_own)) = sigma_ratio {
            let (min, max) = SIGMA_BOUNDS;
            if to_error < min {
                failed = Some(format!(
                    "a predicted σ collapsed: median {to_error:.1e} times the mean's median absolute error on its own rows (floor {min:.0e})"
                ));
            } else if to_own > max {
                failed = Some(format!(
                    "a predicted σ exploded: median {to_own:.1} times its dimension's own standard deviation (ceiling {max})"
                ));
            }
        }
    }
    Ok(HealthCheck {
        seed,
        rows: rows.len(),
        r2: r2_own,
        baseline_r2: baseline.map(|b| b.r2),
        lr,
        baseline_lr: baseline.map(|b| b.lr),
        sigma_ratio,
        failed,
    })
}

/// The seed of retry `attempt` (1, 2, …) of a fit first seeded `seed`.
pub(crate) fn retry_seed(seed: u64, attempt: usize) -> u64 {
    derive_seed(seed, RETRY_STREAM + attempt as u64)
}

/// [`model::fit_many`] followed by the health check of every model; a failed fit is trained
/// again from [`retry_seed`] (the failed ones of a batch together) until it passes or
/// `policy.attempts` are spent. `label(k)` names data set k in the error (`fold 3`,
/// `epoch 7`, or nothing). Every model's record gets its checks (`TrainingInfo::health`). A closed-form
/// family does not depend on its seed, so a failed ARLin fit is not retried.
pub(crate) fn fit_checked(
    spec: &ModelSpec,
    datasets: &[Transitions],
    seeds: &[u64],
    options: &TrainOptions,
    policy: HealthPolicy,
    label: &dyn Fn(usize) -> String,
    progress: &mut dyn FnMut(EpochProgress<'_>),
) -> Result<Vec<Box<dyn SystemModel>>> {
    let mut models = model::fit_many(spec, datasets, seeds, options, progress)?;
    let baselines: Vec<Option<Baseline>> = datasets.iter().map(baseline).collect();
    let mut checks: Vec<Vec<HealthCheck>> = vec![];
    for (k, m) in models.iter().enumerate() {
        checks.push(vec![check(
            m.as_ref(),
            &datasets[k],
            seeds[k],
            baselines[k],
        )?]);
    }
    let seeded = spec.config.family() != model::Family::Arlin;
    for attempt in 1..policy.attempts.max(1) {
        let failed: Vec<usize> = (0..models.len())
            .filter(|&k| checks[k].last().is_some_and(|c| c.failed.is_some()))
            .collect();
        if failed.is_empty() || !seeded {
            break;
        }
        crate::interrupt::check()?;
        let sets: Vec<Transitions> = failed.iter().map(|&k| datasets[k].clone()).collect();
        let retry_seeds: Vec<u64> = failed
            .iter()
            .map(|&k| retry_seed(seeds[k], attempt))
            .collect();
        let refits = model::fit_many(spec, &sets, &retry_seeds, options, progress)?;
        for ((&k, m), seed) in failed.iter().zip(refits).zip(retry_seeds) {
            checks[k].push(check(m.as_ref(), &datasets[k], seed, baselines[k])?);
            models[k] = m;
        }
    }
    for (k, (m, attempts)) in models.iter_mut().zip(checks).enumerate() {
        let unhealthy = attempts.last().and_then(|c| c.failed.clone());
        if let Some(why) = &unhealthy {
            if !policy.keep_unhealthy {
                return Err(UnhealthyFit {
                    at: label(k),
                    model: spec.name.to_string(),
                    attempts: attempts.len(),
                    why: why.clone(),
                }
                .into());
            }
        }
        if let Some(info) = m.training_mut() {
            info.health = Some(FitHealth {
                attempts,
                kept_unhealthy: unhealthy.is_some(),
            });
        }
    }
    Ok(models)
}

/// `fit_checked` of one data set.
pub fn fit_one_checked(
    spec: &ModelSpec,
    data: &Transitions,
    seed: u64,
    options: &TrainOptions,
    policy: HealthPolicy,
    label: &str,
    progress: &mut dyn FnMut(EpochProgress<'_>),
) -> Result<Box<dyn SystemModel>> {
    let mut models = fit_checked(
        spec,
        std::slice::from_ref(data),
        &[seed],
        options,
        policy,
        &|_| label.to_string(),
        progress,
    )?;
    Ok(models.remove(0))
}
