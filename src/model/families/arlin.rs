//! ARLin_σ: autoregressive ordinary least squares per dimension with a Gaussian of the
//! residual standard deviation. Solved exactly (Householder QR in f64), no regularisation.

use std::path::Path;

use anyhow::{bail, Context, Result};
use rand_chacha::ChaCha8Rng;

pub(crate) mod config;

use super::ModelFamily;
use crate::model::config::ModelSpec;
use crate::model::data::{self, Transitions};
use crate::model::engine::{EpochProgress, TrainOptions};
use crate::model::interface::{Density, DensityModel, Dynamics, Persist, Predictive, SystemModel};
use crate::model::mixture::{interleave_means, normal, MixtureColumn};
use crate::model::name::Family;
use crate::model::store::{self, f64_tensor, Sidecar, Stored};
use crate::model::training::TrainingInfo;
use crate::system::System;

/// ARLin's entry in the registry: closed-form fits, one per data set.
pub(crate) struct ArLinFamily;

impl ModelFamily for ArLinFamily {
    fn serves(&self) -> &'static [Family] {
        &[Family::Arlin]
    }

    fn fit_many(
        &self,
        spec: &ModelSpec,
        datasets: &[Transitions],
        _seeds: &[u64],
        _options: &TrainOptions,
        _progress: &mut dyn FnMut(EpochProgress<'_>),
    ) -> Result<Vec<Box<dyn SystemModel>>> {
        datasets
            .iter()
            .map(|d| Ok(Box::new(ArLin::fit(spec, d)?) as Box<dyn SystemModel>))
            .collect()
    }

    fn load(&self, mut stored: Stored) -> Result<Box<dyn SystemModel>> {
        let d = stored.sidecar.observation_dim;
        let system = stored.system;
        let fdim = data::feature_dim(system.spec());
        let coefficients = (0..d)
            .map(|j| stored.take_f64(&format!("coefficients_{j}")))
            .collect::<Result<Vec<_>>>()?;
        for (j, c) in coefficients.iter().enumerate() {
            if c.len() != 1 + fdim + j {
                bail!(
                    "coefficients_{j} has {} values, expected {}",
                    c.len(),
                    1 + fdim + j
                );
            }
        }
        let sigma = stored.take_f64("sigma")?;
        let sidecar = stored.sidecar;
        Ok(Box::new(ArLin {
            spec: sidecar.model,
            system,
            observation_dim: d,
            coefficients,
            sigma,
            source_hash: sidecar.source_hash.unwrap_or_default(),
            train_seconds: sidecar.train_seconds,
        }))
    }
}

pub(crate) struct ArLin {
    pub spec: ModelSpec,
    /// Resolved once, when the model is fitted or loaded.
    pub system: &'static dyn System,
    pub observation_dim: usize,
    /// Per dimension j: intercept, then one coefficient per feature, then per earlier y.
    pub coefficients: Vec<Vec<f64>>,
    /// Per dimension: residual standard deviation on the training data (ddof 0).
    pub sigma: Vec<f64>,
    pub source_hash: String,
    pub train_seconds: f64,
}

/// Least-squares solution of `a x ≈ b` (a: m × n row-major, m ≥ n) by Householder QR.
pub(crate) fn least_squares(a: &[f64], m: usize, n: usize, b: &[f64]) -> Result<Vec<f64>> {
    if m < n {
        bail!("least squares needs at least {n} rows, got {m}");
    }
    let mut a = a.to_vec();
    let mut b = b.to_vec();
    for k in 0..n {
        let norm = (k..m).map(|i| a[i * n + k].powi(2)).sum::<f64>().sqrt();
        if norm == 0.0 {
            bail!("least squares: column {k} is linearly dependent on the others");
        }
        let alpha = if a[k * n + k] > 0.0 { -norm } else { norm };
        let mut v: Vec<f64> = (k..m).map(|i| a[i * n + k]).collect();
        v[0] -= alpha;
        let vnorm2: f64 = v.iter().map(|x| x * x).sum();
        if vnorm2 == 0.0 {
            continue;
        }
        for j in k..n {
            let dot: f64 = (k..m).map(|i| v[i - k] * a[i * n + j]).sum();
            let f = 2.0 * dot / vnorm2;
            for i in k..m {
                a[i * n + j] -= f * v[i - k];
            }
        }
        let dot: f64 = (k..m).map(|i| v[i - k] * b[i]).sum();
        let f = 2.0 * dot / vnorm2;
        for i in k..m {
            b[i] -= f * v[i - k];
        }
    }
    let mut x = vec![0.0; n];
    for k in (0..n).rev() {
        let s: f64 = (k + 1..n).map(|j| a[k * n + j] * x[j]).sum();
        let diag = a[k * n + k];
        if diag.abs() < 1e-12 * a[0].abs().max(1.0) {
            bail!("least squares: the design matrix is rank deficient");
        }
        x[k] = (b[k] - s) / diag;
    }
    Ok(x)
}

/// The minimum-norm least-squares solution of `a x ≈ b` (LAPACK's SVD-based `gelsd` through
/// libtorch, as `numpy.linalg.lstsq`): for designs whose columns are exactly dependent, as
/// CartPole's Euler step makes the next position a linear function of the state.
pub(crate) fn least_squares_min_norm(a: &[f64], m: usize, n: usize, b: &[f64]) -> Result<Vec<f64>> {
    let a = tch::Tensor::from_slice(a).view([m as i64, n as i64]);
    let b = tch::Tensor::from_slice(b).view([m as i64, 1]);
    let (x, _, _, _) = a.f_linalg_lstsq(&b, None, "gelsd")?;
    Ok(Vec::<f64>::try_from(x.view([-1]))?)
}

/// Regressor row of dimension j: [1, s_t, y^1, …, y^{j−1}].
fn regressors(features: &[f64], previous: &[f64], out: &mut Vec<f64>) {
    out.clear();
    out.push(1.0);
    out.extend_from_slice(features);
    out.extend_from_slice(previous);
}

impl ArLin {
    pub(crate) fn fit(spec: &ModelSpec, data: &Transitions) -> Result<Self> {
        let started = std::time::Instant::now();
        let d = data.observation_dim;
        let system = data.system;
        let fdim = data::feature_dim(system.spec());
        let feats = data::features(system.spec(), &data.observations, &data.actions, d);
        let n = data.len();
        let mut coefficients = vec![];
        let mut sigma = vec![];
        let mut row = vec![];
        for j in 0..d {
            let p = 1 + fdim + j;
            let mut a = Vec::with_capacity(n * p);
            let mut b = Vec::with_capacity(n);
            for i in 0..n {
                let next = data.next_observation(i);
                regressors(&feats[i * fdim..(i + 1) * fdim], &next[..j], &mut row);
                a.extend_from_slice(&row);
                b.push(next[j]);
            }
            // Householder QR keeps the paper's numbers; an exactly dependent design (a
            // linear system such as CartPole's kinematics) gets the minimum-norm solution.
            let x =
                least_squares(&a, n, p, &b).or_else(|_| least_squares_min_norm(&a, n, p, &b))?;
            let rss: f64 = (0..n)
                .map(|i| {
                    let pred: f64 = a[i * p..(i + 1) * p]
                        .iter()
                        .zip(&x)
                        .map(|(u, v)| u * v)
                        .sum();
                    (b[i] - pred).powi(2)
                })
                .sum();
            sigma.push((rss / n as f64).sqrt().max(1e-12));
            coefficients.push(x);
        }
        Ok(ArLin {
            spec: spec.clone(),
            system,
            observation_dim: d,
            coefficients,
            sigma,
            source_hash: data.source_hash.clone(),
            train_seconds: started.elapsed().as_secs_f64(),
        })
    }

    fn predict_dim(&self, j: usize, features: &[f64], previous: &[f64]) -> f64 {
        let c = &self.coefficients[j];
        c[0] + features
            .iter()
            .chain(&previous[..j])
            .zip(&c[1..])
            .map(|(u, v)| u * v)
            .sum::<f64>()
    }

    /// Autoregressive rollout of one step; `noise` gives the standard normal for (row, dim)
    /// or None for the mean.
    fn step(
        &self,
        observations: &[f64],
        actions: &[f64],
        mut noise: Option<&mut dyn FnMut() -> f64>,
    ) -> Vec<f64> {
        let d = self.observation_dim;
        let mut out = Vec::with_capacity(observations.len());
        let mut feats = vec![];
        let spec = self.system.spec();
        let da = spec.action_dim();
        for i in 0..observations.len() / d {
            feats.clear();
            data::push_features(
                spec,
                &observations[i * d..(i + 1) * d],
                &actions[i * da..(i + 1) * da],
                &mut feats,
            );
            let start = out.len();
            for j in 0..d {
                let mean = self.predict_dim(j, &feats, &out[start..]);
                let z = noise.as_mut().map_or(0.0, |f| f());
                out.push(mean + self.sigma[j] * z);
            }
        }
        out
    }
    fn columns(&self, data: &Transitions) -> Result<Vec<MixtureColumn>> {
        let d = self.observation_dim;
        let fdim = data::feature_dim(self.system.spec());
        let feats = data::features(self.system.spec(), &data.observations, &data.actions, d);
        let columns = (0..d)
            .map(|j| {
                let means = (0..data.len())
                    .map(|i| {
                        self.predict_dim(
                            j,
                            &feats[i * fdim..(i + 1) * fdim],
                            data.next_observation(i),
                        )
                    })
                    .collect();
                MixtureColumn::gaussian(means, vec![self.sigma[j]; data.len()])
            })
            .collect();
        Ok(columns)
    }
}

impl Dynamics for ArLin {
    fn observation_dim(&self) -> usize {
        self.observation_dim
    }
    fn is_deterministic(&self) -> bool {
        self.spec.config.deterministic
    }
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        Ok(self.step(observations, actions, None))
    }
    fn sample(
        &self,
        observations: &[f64],
        actions: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        let mut next = || f64::from(normal(rng));
        Ok(self.step(observations, actions, Some(&mut next)))
    }
}

impl DensityModel for ArLin {
    fn density(&self) -> Density {
        Density::Exact
    }
    fn predictive(&self, data: &Transitions) -> Result<Predictive> {
        self.columns(data).map(Predictive::Exact)
    }
    fn teacher_forced_mean(&self, data: &Transitions) -> Result<Vec<f64>> {
        Ok(interleave_means(&self.columns(data)?))
    }
}

impl Persist for ArLin {
    fn save(&self, path: &Path) -> Result<()> {
        let mut meta = Sidecar::new(&self.spec, self.system.name(), self.observation_dim);
        meta.source_hash = Some(self.source_hash.clone());
        meta.train_seconds = self.train_seconds;
        let mut tensors: Vec<_> = self
            .coefficients
            .iter()
            .enumerate()
            .map(|(j, c)| f64_tensor(format!("coefficients_{j}"), c))
            .collect();
        tensors.push(f64_tensor("sigma", &self.sigma));
        store::write(path, &tensors, meta).with_context(|| path.display().to_string())
    }
}

impl SystemModel for ArLin {
    fn spec(&self) -> &ModelSpec {
        &self.spec
    }
    fn system(&self) -> &'static dyn System {
        self.system
    }
    fn training(&self) -> Option<&TrainingInfo> {
        None
    }
    fn training_mut(&mut self) -> Option<&mut TrainingInfo> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::test_support;

    #[test]
    fn arlin_matches_numpy_least_squares() {
        let data = test_support::acrobot_transitions("linear");
        let spec = ModelSpec::parse("arlin", &[]).unwrap();
        let arlin = ArLin::fit(&spec, &data).unwrap();
        let csv = test_support::reference_csv("acrobot", "linear");
        let reference: serde_json::Value = serde_json::from_str(&test_support::python(
            "arlin_lstsq.py",
            &[csv.to_str().unwrap()],
        ))
        .unwrap();
        assert_eq!(reference["transitions"], data.len());
        for j in 0..4 {
            let want: Vec<f64> =
                serde_json::from_value(reference["coefficients"][j].clone()).unwrap();
            assert_eq!(arlin.coefficients[j].len(), want.len());
            for (got, want) in arlin.coefficients[j].iter().zip(&want) {
                assert!(
                    (got - want).abs() <= 1e-7 * want.abs().max(1.0),
                    "dim {j}: {got} vs {want}"
                );
            }
            let sigma = reference["sigma"][j].as_f64().unwrap();
            assert!(
                (arlin.sigma[j] - sigma).abs() <= 1e-9 * sigma.max(1.0),
                "sigma {j}"
            );
        }
    }

    #[test]
    fn least_squares_recovers_an_exact_fit() {
        // y = 1 + 2 x1 − 3 x2 on 4 points
        let pts = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (2.0, 3.0)];
        let a: Vec<f64> = pts.iter().flat_map(|&(x1, x2)| [1.0, x1, x2]).collect();
        let b: Vec<f64> = pts
            .iter()
            .map(|&(x1, x2)| 1.0 + 2.0 * x1 - 3.0 * x2)
            .collect();
        let x = least_squares(&a, 4, 3, &b).unwrap();
        for (got, want) in x.iter().zip([1.0, 2.0, -3.0]) {
            assert!((got - want).abs() < 1e-12, "{x:?}");
        }
    }

    #[test]
    fn least_squares_rejects_dependent_columns() {
        let a = [1.0, 2.0, 2.0, 4.0, 3.0, 6.0];
        assert!(least_squares(&a, 3, 2, &[1.0, 2.0, 3.0]).is_err());
    }

    #[test]
    fn dependent_columns_get_the_minimum_norm_solution() {
        // Every x with x1 + 2 x2 = 1 fits exactly; the shortest is (1, 2) / 5.
        let a = [1.0, 2.0, 2.0, 4.0, 3.0, 6.0];
        let x = least_squares_min_norm(&a, 3, 2, &[1.0, 2.0, 3.0]).unwrap();
        assert!(
            (x[0] - 0.2).abs() < 1e-12 && (x[1] - 0.4).abs() < 1e-12,
            "{x:?}"
        );
    }
}
