//! The Gaussian-process system model: one GP per target dimension on the autoregressive
//! inputs (standardised features and the earlier standardised targets), ARD RBF kernel
//! s² · exp(−½ Σ_k (x_k − x'_k)² / ℓ_k²) plus a noise level σ².
//!
//! Hyperparameters maximise the exact marginal likelihood, or above `sparse_above` points the
//! SGPR (Titsias) bound with `inducing` points drawn at random from the inputs, by full-batch
//! Adam on their logarithms; the d dimensions of one data set are optimised as one batch (the
//! narrower inputs of early dimensions are zero-padded, and a zero column adds nothing to any
//! distance). Both cases reduce to one predictor over support points S:
//! mean = c + k(x, S) w and variance = s² − k(x, S) M k(S, x) + σ², evaluated for all queries
//! at once, a dimension at a time. The prior mean c is 0, or with `prior_mean = "constant"`
//! fitted with the hyperparameters (the authors' gpytorch `ConstantMean`).

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

pub(crate) mod config;

pub(crate) use config::{GpStart, InducingInputs, NoiseFit, Parameterization, PriorMean};

use super::{boxed, ModelFamily};
use crate::model::config::ModelSpec;
use crate::model::data::{self, Standardizer, Transitions};
use crate::model::engine::{EpochProgress, EpochRecord, SplitRule, TrainOptions};
use crate::model::interface::{Density, DensityModel, Dynamics, Persist, Predictive, SystemModel};
use crate::model::mixture::{interleave_means, normal, MixtureColumn};
use crate::model::name::Family;
use crate::model::store::{self, f64_tensor, Sidecar, Stored};
use crate::model::training::{Split, TrainingInfo};
use crate::system::System;

/// The GP's entry in the registry.
pub(crate) struct GpFamily;

impl ModelFamily for GpFamily {
    fn serves(&self) -> &'static [Family] {
        &[Family::Gp]
    }

    fn fit_many(
        &self,
        spec: &ModelSpec,
        datasets: &[Transitions],
        seeds: &[u64],
        _options: &TrainOptions,
        progress: &mut dyn FnMut(EpochProgress<'_>),
    ) -> Result<Vec<Box<dyn SystemModel>>> {
        Ok(boxed(fit_many(spec, datasets, seeds, progress)?))
    }

    fn load(&self, mut stored: Stored) -> Result<Box<dyn SystemModel>> {
        let d = stored.sidecar.observation_dim;
        let system = stored.system;
        let fdim = data::feature_dim(system.spec());
        let features = stored.take_standardizer("feature", fdim)?;
        let targets = stored.take_standardizer("target", d)?;
        let dims = (0..d)
            .map(|j| {
                // [s², σ², sparse], and the prior mean c where it was fitted (a GP with
                // c = 0 writes the three values every GP wrote before c existed).
                let hyper = stored.take_f64(&format!("gp{j}_hyper"))?;
                if hyper.len() != 3 && hyper.len() != 4 {
                    bail!("gp{j}_hyper has {} values, expected 3 or 4", hyper.len());
                }
                Ok(GpDim {
                    mean: hyper.get(3).copied().unwrap_or(0.0),
                    lengthscales: stored.take_f64(&format!("gp{j}_lengthscales"))?,
                    scale: hyper[0],
                    noise: hyper[1],
                    sparse: hyper[2] != 0.0,
                    support: stored.take_f64(&format!("gp{j}_support"))?,
                    weights: stored.take_f64(&format!("gp{j}_weights"))?,
                    cov: stored.take_f64(&format!("gp{j}_cov"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let sidecar = stored.sidecar;
        let info = sidecar.training.context("model sidecar lacks 'training'")?;
        Ok(Box::new(GpModel::assemble(
            sidecar.model,
            system,
            d,
            features,
            targets,
            dims,
            info,
        )?))
    }
}

const F64: (Kind, Device) = (Kind::Double, Device::Cpu);
/// Smallest noise variance (standardised units): keeps the exact kernel matrix invertible.
const MIN_NOISE: f64 = 1e-6;
/// Diagonal jitter of K(S, S) in the sparse bound, relative to s².
const JITTER: f64 = 1e-6;

/// One target dimension's fitted GP.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct GpDim {
    /// ARD lengthscales, one per input column (features, then earlier targets).
    pub lengthscales: Vec<f64>,
    /// Signal variance s².
    pub scale: f64,
    /// Noise variance σ².
    pub noise: f64,
    /// Prior mean c (standardised units; 0 unless `prior_mean = "constant"`).
    pub mean: f64,
    /// Support points (m × width): the training inputs, or the inducing points.
    pub support: Vec<f64>,
    /// m predictor weights: mean = c + k(x, S) w.
    pub weights: Vec<f64>,
    /// m × m: variance = s² − k(x, S) M k(S, x) + σ².
    pub cov: Vec<f64>,
    pub sparse: bool,
}

/// Tensors of one dimension's predictor, made once (planning calls it thousands of times).
struct Predictor {
    /// S / ℓ, [m, W].
    scaled_support: Tensor,
    support_sq: Tensor,
    inv_lengthscales: Tensor,
    weights: Tensor,
    cov: Tensor,
    scale: f64,
    noise: f64,
    mean: f64,
}

impl Predictor {
    fn new(g: &GpDim) -> Self {
        let w = g.lengthscales.len() as i64;
        let inv_l = Tensor::from_slice(&g.lengthscales).reciprocal();
        let support = Tensor::from_slice(&g.support).view([-1, w]);
        let scaled = &support * &inv_l;
        Predictor {
            support_sq: scaled.square().sum_dim_intlist(1i64, false, Kind::Double),
            scaled_support: scaled,
            inv_lengthscales: inv_l,
            weights: Tensor::from_slice(&g.weights).view([-1, 1]),
            cov: Tensor::from_slice(&g.cov).view([g.weights.len() as i64, -1]),
            scale: g.scale,
            noise: g.noise,
            mean: g.mean,
        }
    }

    /// Means and variances (noise included) at the rows of x [q, W].
    fn predict(&self, x: &Tensor) -> (Tensor, Tensor) {
        let xs = x * &self.inv_lengthscales;
        let sq = xs.square().sum_dim_intlist(1i64, true, Kind::Double)
            + self.support_sq.unsqueeze(0)
            - xs.matmul(&self.scaled_support.tr()) * 2.0;
        let k = (sq.clamp_min(0.0) * -0.5).exp() * self.scale;
        let mut mean = k.matmul(&self.weights).squeeze_dim(1);
        if self.mean != 0.0 {
            mean = mean + self.mean;
        }
        let explained = (k.matmul(&self.cov) * &k).sum_dim_intlist(1i64, false, Kind::Double);
        let var = (-explained + self.scale).clamp_min(0.0) + self.noise;
        (mean, var)
    }
}

pub(crate) struct GpModel {
    pub spec: ModelSpec,
    /// Resolved once, when the model is fitted or loaded.
    pub system: &'static dyn System,
    pub observation_dim: usize,
    pub features: Standardizer,
    pub targets: Standardizer,
    pub dims: Vec<GpDim>,
    pub info: TrainingInfo,
    predictors: Vec<Predictor>,
}

/// Batched squared distances between the rows of a [U, n, W] and b [U, m, W].
fn sq_dist(a: &Tensor, b: &Tensor) -> Tensor {
    let a2 = a.square().sum_dim_intlist(2i64, true, Kind::Double);
    let b2 = b
        .square()
        .sum_dim_intlist(2i64, true, Kind::Double)
        .transpose(1, 2);
    (a2 + b2 - a.bmm(&b.transpose(1, 2)) * 2.0).clamp_min(0.0)
}

fn rbf(a: &Tensor, b: &Tensor, inv_l: &Tensor, scale: &Tensor) -> Tensor {
    let il = inv_l.unsqueeze(1);
    (sq_dist(&(a * &il), &(b * &il)) * -0.5).exp() * scale.view([-1, 1, 1])
}

fn eye(u: i64, n: i64) -> Tensor {
    Tensor::eye(n, F64).unsqueeze(0).expand([u, n, n], true)
}

/// Cholesky factor of every [n, n] matrix in `k`, adding diagonal jitter where one is not
/// positive definite (up to 1e-2 relative), an error after that.
fn cholesky(k: &Tensor) -> Result<Tensor> {
    let (u, n) = (k.size()[0], k.size()[1]);
    let mut jitter = 0.0;
    for _ in 0..6 {
        let m = if jitter > 0.0 {
            let mean_diag = k.diagonal(0, 1, 2).mean_dim(1i64, true, Kind::Double);
            k + eye(u, n) * (mean_diag.unsqueeze(2) * jitter)
        } else {
            k.shallow_clone()
        };
        let (l, info) = m.linalg_cholesky_ex(false, false);
        if info.abs().max().int64_value(&[]) == 0 {
            return Ok(l);
        }
        jitter = if jitter == 0.0 { 1e-7 } else { jitter * 10.0 };
    }
    bail!("kernel matrix is not positive definite even with 1e-2 relative jitter")
}

/// The hyperparameters of U GPs being optimised, as the optimiser sees them: logarithms
/// (log ℓ⁻¹, log s², log(σ² − floor)), or gpytorch's raw values under softplus.
struct Hyper {
    raw_l: Tensor,
    raw_scale: Tensor,
    raw_noise: Tensor,
    /// The prior means c [U], where they are fitted (`prior_mean = "constant"`); None: 0.
    mean: Option<Tensor>,
    parameterization: Parameterization,
}

impl Hyper {
    fn inv_l(&self) -> Tensor {
        match self.parameterization {
            Parameterization::Log => self.raw_l.exp(),
            Parameterization::Softplus => self.raw_l.softplus().reciprocal(),
        }
    }
    fn scale(&self) -> Tensor {
        match self.parameterization {
            Parameterization::Log => self.raw_scale.exp(),
            Parameterization::Softplus => self.raw_scale.softplus(),
        }
    }
    fn noise(&self) -> Tensor {
        match self.parameterization {
            Parameterization::Log => self.raw_noise.exp() + MIN_NOISE,
            Parameterization::Softplus => self.raw_noise.softplus() + MIN_NOISE,
        }
    }
    /// The targets y [U, n] less the prior means, as a column [U, n, 1]. With a zero mean
    /// y itself, untouched, so that those fits stay the same to the bit.
    fn centred(&self, y: &Tensor) -> Tensor {
        match &self.mean {
            Some(c) => (y - c.unsqueeze(1)).unsqueeze(2),
            None => y.unsqueeze(2),
        }
    }
}

/// softplus⁻¹(v) = ln(eᵛ − 1), for v > 0.
fn inv_softplus(v: f64) -> f64 {
    v.exp_m1().ln()
}

/// Negative log marginal likelihood per point [U]: exact on x [U, n, W], y [U, n], or the
/// SGPR bound with inducing inputs z [U, m, W].
fn objective(h: &Hyper, x: &Tensor, y: &Tensor, z: Option<&Tensor>) -> Result<Tensor> {
    let (u, n) = (x.size()[0], x.size()[1]);
    let (inv_l, scale, noise) = (h.inv_l(), h.scale(), h.noise());
    let log_2pi = (2.0 * std::f64::consts::PI).ln();
    let yv = h.centred(y);
    let bound = match z {
        None => {
            let k = rbf(x, x, &inv_l, &scale) + eye(u, n) * noise.view([-1, 1, 1]);
            let l = cholesky(&k)?;
            let alpha = yv.cholesky_solve(&l, false);
            let fit = (&yv * &alpha).sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Double);
            let log_det = l
                .diagonal(0, 1, 2)
                .log()
                .sum_dim_intlist(1i64, false, Kind::Double);
            fit * -0.5 - log_det - 0.5 * n as f64 * log_2pi
        }
        Some(z) => {
            let s = sparse_terms(z, x, &yv, &inv_l, &scale, &noise)?;
            let sum = |t: Tensor| t.sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Double);
            // |Q + σ²I| = σ^{2n} |B| (determinant lemma).
            let log_det_q =
                s.l_b
                    .diagonal(0, 1, 2)
                    .log()
                    .sum_dim_intlist(1i64, false, Kind::Double)
                    * 2.0
                    + noise.log() * n as f64;
            // yᵀ(Q + σ²I)⁻¹y = yᵀy/σ² − cᵀc (Woodbury).
            let fit = sum(yv.square()) / &noise - sum(s.c.square());
            // tr(Q_ff)/σ² = tr(A Aᵀ).
            let trace_q = sum(s.aat.diagonal(0, 1, 2).unsqueeze(2));
            (log_det_q + fit) * -0.5
                - 0.5 * n as f64 * log_2pi
                - (&scale * n as f64 / &noise - trace_q) * 0.5
        }
    };
    Ok(-bound / n as f64)
}

/// The m × m quantities of the SGPR bound and predictor, in the form GPflow's SGPR uses:
/// A = L_uu⁻¹ K_uf / σ, B = I + A Aᵀ, c = L_B⁻¹ A y / σ. The posterior precision of the
/// inducing values, Σ⁻¹ = K_uu + K_uf K_fu / σ² = L_uu B L_uuᵀ, is never formed: with the
/// authors' noise floors (σ² down to 4e-6) and 1,000 inducing points its condition number
/// reaches 1e14–1e21, past what f64 holds, and its Cholesky factor gave predictive means off
/// by up to 8 standardised units on the sincos test file. B's is at most 1 + n s²/σ².
struct SparseTerms {
    l_uu: Tensor,
    /// Cholesky factor of B, [U, m, m].
    l_b: Tensor,
    /// A Aᵀ, [U, m, m].
    aat: Tensor,
    /// c = L_B⁻¹ A y / σ, [U, m, 1].
    c: Tensor,
}

fn sparse_terms(
    z: &Tensor,
    x: &Tensor,
    yv: &Tensor,
    inv_l: &Tensor,
    scale: &Tensor,
    noise: &Tensor,
) -> Result<SparseTerms> {
    let (u, m) = (z.size()[0], z.size()[1]);
    let kuu = rbf(z, z, inv_l, scale) + eye(u, m) * (scale * JITTER).view([-1, 1, 1]);
    let kuf = rbf(z, x, inv_l, scale);
    let l_uu = cholesky(&kuu)?;
    let sigma = noise.sqrt().view([-1, 1, 1]);
    let a = l_uu.linalg_solve_triangular(&kuf, false, true, false) / &sigma;
    let aat = a.bmm(&a.transpose(1, 2));
    let l_b = cholesky(&(&aat + eye(u, m)))?;
    let c = l_b.linalg_solve_triangular(&(a.bmm(yv) / &sigma), false, true, false);
    Ok(SparseTerms { l_uu, l_b, aat, c })
}

/// How `optimise` runs: its budget, rate and starting point, what it moves (the noise, the
/// inducing inputs) and in which parameterisation.
#[derive(Clone, Copy)]
struct Optimised<'a> {
    iterations: usize,
    lr: f64,
    init_noise: f64,
    /// Per unit, where σ², s² and ℓ start (None: `init_noise`, 1 and 1).
    start: Option<&'a GpStart>,
    /// Also the inducing inputs (`inducing_inputs = "learned"`).
    inducing_inputs: InducingInputs,
    noise_fit: NoiseFit,
    parameterization: Parameterization,
    prior_mean: PriorMean,
}

/// Plain Adam on the log-hyperparameters (and, when learned, the inducing inputs), the
/// units' objectives summed (they are independent). Returns the inducing inputs it ends with.
fn optimise(
    x: &Tensor,
    y: &Tensor,
    z: Option<&Tensor>,
    settings: Optimised,
    progress: &mut dyn FnMut(EpochProgress<'_>),
) -> Result<(Hyper, Option<Tensor>, Vec<EpochRecord>)> {
    let Optimised {
        iterations,
        lr,
        init_noise,
        start,
        inducing_inputs,
        noise_fit,
        parameterization,
        prior_mean,
    } = settings;
    let (u, w) = (x.size()[0], x.size()[2]);
    let h = match (parameterization, start) {
        (Parameterization::Log, None) => Hyper {
            raw_l: Tensor::zeros([u, w], F64),
            raw_scale: Tensor::zeros([u], F64),
            raw_noise: Tensor::full([u], (init_noise - MIN_NOISE).max(MIN_NOISE), F64).log(),
            mean: None,
            parameterization,
        },
        _ => {
            // Each unit's lengthscales, padded with 1 over the zero columns it does not
            // see (a zero column adds nothing to any distance, whatever its lengthscale).
            let unit = |j: usize| start.map(|s| s.lengthscales[j].as_slice()).unwrap_or(&[]);
            let mut l = vec![1.0; (u * w) as usize];
            for j in 0..u as usize {
                for (k, &v) in unit(j).iter().enumerate() {
                    l[j * w as usize + k] = v;
                }
            }
            let scale = start.map_or(vec![1.0; u as usize], |s| s.scale.clone());
            let noise = start.map_or(vec![init_noise; u as usize], |s| s.noise.clone());
            let raw = |v: f64, log_of: fn(f64) -> f64| match parameterization {
                Parameterization::Log => log_of(v),
                Parameterization::Softplus => inv_softplus(v),
            };
            Hyper {
                raw_l: Tensor::from_slice(
                    &l.iter().map(|&v| raw(v, |v| -v.ln())).collect::<Vec<_>>(),
                )
                .view([u, w]),
                raw_scale: Tensor::from_slice(
                    &scale.iter().map(|&v| raw(v, f64::ln)).collect::<Vec<_>>(),
                ),
                raw_noise: Tensor::from_slice(
                    &noise
                        .iter()
                        .map(|&v| raw((v - MIN_NOISE).max(MIN_NOISE), f64::ln))
                        .collect::<Vec<_>>(),
                ),
                mean: None,
                parameterization,
            }
        }
    };
    let h = Hyper {
        raw_l: h.raw_l.set_requires_grad(true),
        raw_scale: h.raw_scale.set_requires_grad(true),
        raw_noise: h
            .raw_noise
            .set_requires_grad(noise_fit == NoiseFit::Learned),
        // gpytorch's ConstantMean starts at 0.
        mean: (prior_mean == PriorMean::Constant)
            .then(|| Tensor::zeros([u], F64).set_requires_grad(true)),
        ..h
    };
    // A learned copy starts where the inputs were drawn. Zero-padded columns of an early
    // dimension stay zero: their gradient is zero there (both sides of every distance are).
    let z = z.map(|z| match inducing_inputs {
        InducingInputs::Fixed => z.shallow_clone(),
        InducingInputs::Learned => z.detach().copy().set_requires_grad(true),
    });
    let mut leaves = vec![&h.raw_l, &h.raw_scale];
    if noise_fit == NoiseFit::Learned {
        leaves.push(&h.raw_noise);
    }
    if let Some(c) = &h.mean {
        leaves.push(c);
    }
    if let (Some(z), InducingInputs::Learned) = (&z, inducing_inputs) {
        leaves.push(z);
    }
    let mut m: Vec<Tensor> = leaves.iter().map(|t| t.zeros_like()).collect();
    let mut v: Vec<Tensor> = leaves.iter().map(|t| t.zeros_like()).collect();
    let mut history = Vec::with_capacity(iterations);
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
    for it in 0..iterations {
        crate::interrupt::check()?;
        let loss = objective(&h, x, y, z.as_ref())?;
        let values = Vec::<f64>::try_from(loss.detach())?;
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            bail!("GP of dimension {k}: the marginal likelihood is not finite at iteration {it}");
        }
        let grads = Tensor::run_backward(&[loss.sum(Kind::Double)], &leaves, false, false);
        tch::no_grad(|| {
            let t = (it + 1) as i32;
            for (i, g) in grads.iter().enumerate() {
                m[i] = &m[i] * b1 + g * (1.0 - b1);
                v[i] = &v[i] * b2 + g.square() * (1.0 - b2);
                let m_hat = &m[i] / (1.0 - b1.powi(t));
                let v_hat = &v[i] / (1.0 - b2.powi(t));
                let mut leaf = leaves[i].shallow_clone();
                let _ = leaf.g_sub_(&(m_hat / (v_hat.sqrt() + eps) * lr));
            }
        });
        let record = EpochRecord {
            epoch: it,
            train_loss: values.clone(),
            val_loss: values,
            lr: vec![lr; u as usize],
        };
        progress(EpochProgress {
            epoch: it,
            epochs: iterations,
            record: &record,
        });
        history.push(record);
    }
    Ok((h, z.map(|z| z.detach()), history))
}

/// Support, weights and variance matrix of each unit after optimisation.
fn predictors(
    h: &Hyper,
    x: &Tensor,
    y: &Tensor,
    z: Option<&Tensor>,
) -> Result<Vec<(Tensor, Tensor, Tensor)>> {
    let _guard = tch::no_grad_guard();
    let (u, n) = (x.size()[0], x.size()[1]);
    let (inv_l, scale, noise) = (h.inv_l(), h.scale(), h.noise());
    let yv = h.centred(y);
    let (support, w, cov) = match z {
        None => {
            let k = rbf(x, x, &inv_l, &scale) + eye(u, n) * noise.view([-1, 1, 1]);
            let l = cholesky(&k)?;
            (
                x.shallow_clone(),
                yv.cholesky_solve(&l, false),
                l.cholesky_inverse(false),
            )
        }
        Some(z) => {
            let s = sparse_terms(z, x, &yv, &inv_l, &scale, &noise)?;
            // mean = k w with w = L_uu⁻ᵀ L_B⁻ᵀ c, variance = s² − k M kᵀ + σ² with
            // M = K_uu⁻¹ − Σ = L_uu⁻ᵀ (I − B⁻¹) L_uu⁻¹: both from the well-conditioned
            // factors (against the fully triangular predictor they agree to 1e-9 in the
            // mean and 4e-7 in the standard deviation on the sincos test file).
            let upper = |l: &Tensor| l.transpose(1, 2);
            let w = upper(&s.l_uu).linalg_solve_triangular(
                &upper(&s.l_b).linalg_solve_triangular(&s.c, true, true, false),
                true,
                true,
                false,
            );
            let identity = eye(u, z.size()[1]);
            let l_uu_inv = s
                .l_uu
                .linalg_solve_triangular(&identity, false, true, false);
            let cov = upper(&l_uu_inv)
                .bmm(&(identity - s.l_b.cholesky_inverse(false)))
                .bmm(&l_uu_inv);
            (z.shallow_clone(), w, cov)
        }
    };
    Ok((0..u)
        .map(|i| (support.get(i), w.get(i).squeeze_dim(1), cov.get(i)))
        .collect())
}

fn f64s(t: &Tensor) -> Result<Vec<f64>> {
    Ok(Vec::<f64>::try_from(t.contiguous().view([-1]))?)
}

/// Fits GPs with hyperparameters (ℓ, s², σ²) to raw inputs x (n × width) and targets y, as
/// one unit: the checks on synthetic data.
#[cfg(test)]
fn fit_dimension(
    x: &[f64],
    width: usize,
    y: &[f64],
    inducing: Option<&[usize]>,
    iterations: usize,
    lr: f64,
    prior_mean: PriorMean,
) -> Result<GpDim> {
    let n = y.len() as i64;
    let xt = Tensor::from_slice(x).view([1, n, width as i64]);
    let yt = Tensor::from_slice(y).view([1, n]);
    let zt = inducing.map(|rows| {
        let idx = Tensor::from_slice(&rows.iter().map(|&r| r as i64).collect::<Vec<_>>());
        xt.index_select(1, &idx)
    });
    let settings = Optimised {
        iterations,
        lr,
        init_noise: 0.1,
        start: None,
        inducing_inputs: InducingInputs::Fixed,
        noise_fit: NoiseFit::Learned,
        parameterization: Parameterization::Log,
        prior_mean,
    };
    let (h, zt, _) = optimise(&xt, &yt, zt.as_ref(), settings, &mut |_| {})?;
    let mut dims = finish(&h, &xt, &yt, zt.as_ref(), &[width])?;
    Ok(dims.remove(0))
}

fn finish(
    h: &Hyper,
    x: &Tensor,
    y: &Tensor,
    z: Option<&Tensor>,
    widths: &[usize],
) -> Result<Vec<GpDim>> {
    let preds = predictors(h, x, y, z)?;
    let inv_l = f64s(&h.inv_l().detach())?;
    let scale = f64s(&h.scale().detach())?;
    let noise = f64s(&h.noise().detach())?;
    let mean = match &h.mean {
        Some(c) => f64s(&c.detach())?,
        None => vec![0.0; noise.len()],
    };
    let w_all = x.size()[2] as usize;
    preds
        .into_iter()
        .enumerate()
        .map(|(u, (support, weights, cov))| {
            let width = widths[u];
            Ok(GpDim {
                lengthscales: inv_l[u * w_all..u * w_all + width]
                    .iter()
                    .map(|v| 1.0 / v)
                    .collect(),
                scale: scale[u],
                noise: noise[u],
                mean: mean[u],
                support: f64s(&support.narrow(1, 0, width as i64))?,
                weights: f64s(&weights)?,
                cov: f64s(&cov)?,
                sparse: z.is_some(),
            })
        })
        .collect()
}

/// Fits one GP model per data set (one after another; a data set's d dimensions as a batch).
pub(crate) fn fit_many(
    spec: &ModelSpec,
    datasets: &[Transitions],
    seeds: &[u64],
    progress: &mut dyn FnMut(EpochProgress<'_>),
) -> Result<Vec<GpModel>> {
    let cfg = spec.config.gp()?;
    let mut models = vec![];
    for (data, &seed) in datasets.iter().zip(seeds) {
        let started = Instant::now();
        let d = data.observation_dim;
        let system = data.system;
        let fdim = data::feature_dim(system.spec());
        // The shared preprocessing with no validation rows: every transition trains, in
        // order, and the standardisers are fitted on all of them.
        let split = Split::new(data, 0.0, SplitRule::Random, seed, true)?;
        let n = split.train.len();
        let xf: Vec<f64> = split
            .inputs(&split.train)
            .into_iter()
            .map(f64::from)
            .collect();
        let ys: Vec<f64> = split
            .outputs(&split.train)
            .into_iter()
            .map(f64::from)
            .collect();
        let Split {
            features, targets, ..
        } = split;
        // Unit j sees the features and targets 0..j (zero-padded to a common width).
        let w = fdim + d - 1;
        let mut x = vec![0.0; d * n * w];
        let mut y = vec![0.0; d * n];
        for j in 0..d {
            for i in 0..n {
                let row = &mut x[(j * n + i) * w..(j * n + i + 1) * w];
                row[..fdim].copy_from_slice(&xf[i * fdim..(i + 1) * fdim]);
                row[fdim..fdim + j].copy_from_slice(&ys[i * d..i * d + j]);
                y[j * n + i] = ys[i * d + j];
            }
        }
        let xt = Tensor::from_slice(&x).view([d as i64, n as i64, w as i64]);
        let yt = Tensor::from_slice(&y).view([d as i64, n as i64]);
        let zt = (n > cfg.sparse_above).then(|| {
            let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::derive_seed(seed, 0x1d0c));
            let mut rows: Vec<i64> = sample(&mut rng, n, cfg.inducing.min(n))
                .into_iter()
                .map(|r| r as i64)
                .collect();
            rows.sort_unstable();
            xt.index_select(1, &Tensor::from_slice(&rows))
        });
        let start = match cfg.start.get(system.name()) {
            Some(start) => {
                start.check(system.name(), d, fdim)?;
                Some(start)
            }
            None if cfg.start.is_empty() => None,
            None => bail!(
                "{} holds starting values for {} only, not for {}",
                spec.name,
                cfg.start.keys().cloned().collect::<Vec<_>>().join(", "),
                system.name()
            ),
        };
        let settings = Optimised {
            iterations: cfg.epochs,
            lr: cfg.lr,
            init_noise: cfg.init_noise,
            start,
            inducing_inputs: cfg.inducing_inputs,
            noise_fit: cfg.noise_fit,
            parameterization: cfg.parameterization,
            prior_mean: cfg.prior_mean,
        };
        let (h, zt, history) = optimise(&xt, &yt, zt.as_ref(), settings, progress)
            .with_context(|| format!("fitting {}", spec.name))?;
        let final_loss = {
            let _guard = tch::no_grad_guard();
            Vec::<f64>::try_from(objective(&h, &xt, &yt, zt.as_ref())?)?
        };
        let widths: Vec<usize> = (0..d).map(|j| fdim + j).collect();
        let dims = finish(&h, &xt, &yt, zt.as_ref(), &widths)?;
        let info = TrainingInfo {
            seed,
            source_hash: data.source_hash.clone(),
            train_transitions: n,
            val_transitions: 0,
            train_seconds: started.elapsed().as_secs_f64(),
            retries: vec![0; d],
            best_val_loss: final_loss,
            history,
            // Exact GPs fit in f64 on the CPU whatever --device says.
            trained_on: "cpu".to_string(),
            health: None,
        };
        models.push(GpModel::assemble(
            spec.clone(),
            system,
            d,
            features,
            targets,
            dims,
            info,
        )?);
    }
    Ok(models)
}

impl GpModel {
    pub(crate) fn assemble(
        spec: ModelSpec,
        system: &'static dyn System,
        observation_dim: usize,
        features: Standardizer,
        targets: Standardizer,
        dims: Vec<GpDim>,
        info: TrainingInfo,
    ) -> Result<Self> {
        let fdim = data::feature_dim(system.spec());
        if dims.len() != observation_dim {
            bail!(
                "{} GP dimensions for {observation_dim} observation dimensions",
                dims.len()
            );
        }
        for (j, g) in dims.iter().enumerate() {
            let m = g.weights.len();
            if g.lengthscales.len() != fdim + j
                || g.support.len() != m * (fdim + j)
                || g.cov.len() != m * m
            {
                bail!("GP dimension {j} has inconsistent shapes");
            }
        }
        let predictors = dims.iter().map(Predictor::new).collect();
        Ok(GpModel {
            spec,
            system,
            observation_dim,
            features,
            targets,
            dims,
            info,
            predictors,
        })
    }

    fn standardized_features(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        let d = self.observation_dim;
        let spec = self.system.spec();
        data::batch_rows(spec, observations, actions, d)?;
        Ok(self
            .features
            .apply(&data::features(spec, observations, actions, d))
            .into_iter()
            .map(f64::from)
            .collect())
    }

    /// Standardised means and variances of every dimension, dimension j conditioned on the
    /// given standardised earlier dimensions `earlier` (n × d, columns < j used). With
    /// `draw`, earlier dimensions are instead filled in as they are drawn (or, with a `None`
    /// generator, set to their means).
    fn chain(
        &self,
        x: &[f64],
        n: usize,
        earlier: Option<&[f64]>,
        mut draw: Option<&mut ChaCha8Rng>,
    ) -> Result<(Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<f64>)> {
        let d = self.observation_dim;
        let fdim = x.len() / n.max(1);
        let _guard = tch::no_grad_guard();
        let mut filled = vec![0.0; n * d];
        let (mut means, mut vars) = (vec![], vec![]);
        for j in 0..d {
            let w = fdim + j;
            let mut input = Vec::with_capacity(n * w);
            for i in 0..n {
                input.extend_from_slice(&x[i * fdim..(i + 1) * fdim]);
                let prev = earlier.unwrap_or(&filled);
                input.extend_from_slice(&prev[i * d..i * d + j]);
            }
            let (mean, var) =
                self.predictors[j].predict(&Tensor::from_slice(&input).view([n as i64, w as i64]));
            let (mean, var) = (f64s(&mean)?, f64s(&var)?);
            for i in 0..n {
                filled[i * d + j] = match draw.as_deref_mut() {
                    Some(rng) => mean[i] + var[i].sqrt() * f64::from(normal(rng)),
                    None => mean[i],
                };
            }
            means.push(mean);
            vars.push(var);
        }
        Ok((means, vars, filled))
    }

    fn destandardize(&self, v: &[f64]) -> Vec<f64> {
        let d = self.observation_dim;
        v.iter()
            .enumerate()
            .map(|(i, z)| z * self.targets.std[i % d] + self.targets.mean[i % d])
            .collect()
    }
}

impl Dynamics for GpModel {
    fn observation_dim(&self) -> usize {
        self.observation_dim
    }
    fn is_deterministic(&self) -> bool {
        false
    }
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        let x = self.standardized_features(observations, actions)?;
        let (_, _, y) = self.chain(&x, observations.len() / self.observation_dim, None, None)?;
        Ok(self.destandardize(&y))
    }
    /// All queries in one call per dimension: dimension j is drawn for every row at once,
    /// then feeds dimension j + 1.
    fn sample(
        &self,
        observations: &[f64],
        actions: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        let x = self.standardized_features(observations, actions)?;
        let (_, _, y) = self.chain(
            &x,
            observations.len() / self.observation_dim,
            None,
            Some(rng),
        )?;
        Ok(self.destandardize(&y))
    }
}

impl GpModel {
    fn columns(&self, data: &Transitions) -> Result<Vec<MixtureColumn>> {
        let x = self.standardized_features(&data.observations, &data.actions)?;
        let earlier: Vec<f64> = self
            .targets
            .apply(&data.next)
            .into_iter()
            .map(f64::from)
            .collect();
        let (means, vars, _) = self.chain(&x, data.len(), Some(&earlier), None)?;
        Ok(means
            .into_iter()
            .zip(vars)
            .enumerate()
            .map(|(j, (m, v))| {
                let (s, mu) = (self.targets.std[j], self.targets.mean[j]);
                MixtureColumn::gaussian(
                    m.into_iter().map(|z| z * s + mu).collect(),
                    v.into_iter().map(|v| v.sqrt() * s).collect(),
                )
            })
            .collect())
    }
}

impl DensityModel for GpModel {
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

impl Persist for GpModel {
    fn save(&self, path: &Path) -> Result<()> {
        let meta = Sidecar::trained(
            &self.spec,
            self.system.name(),
            self.observation_dim,
            &self.info,
        );
        let mut tensors = vec![];
        tensors.extend(Stored::standardizer_tensors("feature", &self.features));
        tensors.extend(Stored::standardizer_tensors("target", &self.targets));
        for (j, g) in self.dims.iter().enumerate() {
            let sparse = if g.sparse { 1.0 } else { 0.0 };
            tensors.push(f64_tensor(format!("gp{j}_lengthscales"), &g.lengthscales));
            let hyper = if g.mean == 0.0 {
                vec![g.scale, g.noise, sparse]
            } else {
                vec![g.scale, g.noise, sparse, g.mean]
            };
            tensors.push(f64_tensor(format!("gp{j}_hyper"), &hyper));
            tensors.push(f64_tensor(format!("gp{j}_support"), &g.support));
            tensors.push(f64_tensor(format!("gp{j}_weights"), &g.weights));
            tensors.push(f64_tensor(format!("gp{j}_cov"), &g.cov));
        }
        store::write(path, &tensors, meta).with_context(|| path.display().to_string())
    }
}

impl SystemModel for GpModel {
    fn spec(&self) -> &ModelSpec {
        &self.spec
    }
    fn system(&self) -> &'static dyn System {
        self.system
    }
    fn training(&self) -> Option<&TrainingInfo> {
        Some(&self.info)
    }
    fn training_mut(&mut self) -> Option<&mut TrainingInfo> {
        Some(&mut self.info)
    }
}

// SAFETY: after `assemble`, a GpModel only reads its predictors' tensors (under no_grad, no
// in-place operations), and libtorch's reference counts are atomic, so concurrent readers
// are sound.
unsafe impl Sync for GpModel {}

#[cfg(test)]
mod tests {
    use super::*;

    /// y = sin(2x) + noise on [−3, 3], with eight inducing inputs all drawn from x < 0:
    /// fixed there, the sparse GP cannot follow the function on the right; learned, they
    /// spread out, the bound improves and the predictions follow sin(2x). A zero second input
    /// column (a padded column of an early dimension) must stay zero in the learned inputs.
    #[test]
    fn learned_inducing_inputs_move_and_fit_better_than_fixed_ones() {
        use rand::Rng;
        let n = 300usize;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let xs: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
        let y: Vec<f64> = xs
            .iter()
            .map(|x| (2.0 * x).sin() + 0.1 * f64::from(normal(&mut rng)))
            .collect();
        let x: Vec<f64> = xs.iter().flat_map(|&v| [v, 0.0]).collect();
        let xt = Tensor::from_slice(&x).view([1, n as i64, 2]);
        let yt = Tensor::from_slice(&y).view([1, n as i64]);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| xs[a].total_cmp(&xs[b]));
        // Eight of the leftmost half, evenly spaced in rank.
        let left = order.iter().filter(|&&r| xs[r] < 0.0).count();
        let rows: Vec<i64> = (0..8).map(|k| order[k * left / 8] as i64).collect();
        let z0 = xt.index_select(1, &Tensor::from_slice(&rows));
        let grid: Vec<f64> = (0..61).flat_map(|i| [-3.0 + 0.1 * i as f64, 0.0]).collect();
        let grid_t = Tensor::from_slice(&grid).view([61, 2]);
        let fit = |inducing_inputs| {
            let settings = Optimised {
                iterations: 500,
                lr: 5e-2,
                init_noise: 0.1,
                start: None,
                inducing_inputs,
                noise_fit: NoiseFit::Learned,
                parameterization: Parameterization::Log,
                prior_mean: PriorMean::Zero,
            };
            let (h, z, _) = optimise(&xt, &yt, Some(&z0), settings, &mut |_| {}).unwrap();
            let z = z.unwrap();
            let loss = {
                let _guard = tch::no_grad_guard();
                Vec::<f64>::try_from(objective(&h, &xt, &yt, Some(&z)).unwrap()).unwrap()[0]
            };
            let dim = finish(&h, &xt, &yt, Some(&z), &[2]).unwrap().remove(0);
            let (mean, _) = Predictor::new(&dim).predict(&grid_t);
            let mean = f64s(&mean).unwrap();
            let rmse = (mean
                .iter()
                .zip(grid.chunks(2))
                .map(|(m, g)| (m - (2.0 * g[0]).sin()).powi(2))
                .sum::<f64>()
                / 61.0)
                .sqrt();
            (loss, rmse, f64s(&z).unwrap())
        };
        let (fixed_loss, fixed_rmse, fixed_z) = fit(InducingInputs::Fixed);
        let (learned_loss, learned_rmse, learned_z) = fit(InducingInputs::Learned);
        assert_eq!(fixed_z, f64s(&z0).unwrap(), "fixed inducing inputs moved");
        let right = learned_z.chunks(2).map(|p| p[0]).fold(f64::MIN, f64::max);
        assert!(
            right > 2.0,
            "learned inputs do not reach the right: {learned_z:?}"
        );
        assert!(learned_z.chunks(2).all(|p| p[1] == 0.0), "{learned_z:?}");
        assert!(
            learned_loss < fixed_loss - 0.5,
            "{learned_loss} vs {fixed_loss}"
        );
        assert!(
            learned_rmse < 0.05 && fixed_rmse > 5.0 * learned_rmse,
            "rmse against sin(2x): learned {learned_rmse}, fixed {fixed_rmse}"
        );
    }

    /// Draws a function from a known GP on 2-D inputs and checks that fitting recovers its
    /// hyperparameters, exactly and with the sparse bound.
    #[test]
    fn recovers_known_hyperparameters() {
        let (n, ls, scale, noise) = (400usize, [0.6f64, 1.5], 1.5f64, 0.05f64);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let x: Vec<f64> = (0..n * 2)
            .map(|_| {
                use rand::Rng;
                rng.random_range(-3.0..3.0)
            })
            .collect();
        let xt = Tensor::from_slice(&x).view([1, n as i64, 2]);
        let inv_l = Tensor::from_slice(&[1.0 / ls[0], 1.0 / ls[1]]).view([1, 2]);
        let k = rbf(&xt, &xt, &inv_l, &Tensor::from_slice(&[scale])) + eye(1, n as i64) * 1e-8;
        let l = cholesky(&k).unwrap();
        let z: Vec<f64> = (0..n).map(|_| f64::from(normal(&mut rng))).collect();
        let f = l.get(0).matmul(&Tensor::from_slice(&z));
        let f = f64s(&f).unwrap();
        let y: Vec<f64> = f
            .iter()
            .map(|v| v + noise.sqrt() * f64::from(normal(&mut rng)))
            .collect();

        let exact = fit_dimension(&x, 2, &y, None, 300, 5e-2, PriorMean::Zero).unwrap();
        let inducing: Vec<usize> = (0..n).step_by(2).collect();
        let sparse = fit_dimension(&x, 2, &y, Some(&inducing), 300, 5e-2, PriorMean::Zero).unwrap();
        for g in [&exact, &sparse] {
            let ratio = |a: f64, b: f64| a / b;
            assert!(
                (0.75..1.33).contains(&ratio(g.lengthscales[0], ls[0])),
                "{g:?}"
            );
            assert!(
                (0.7..1.43).contains(&ratio(g.lengthscales[1], ls[1])),
                "ℓ {:?}",
                g.lengthscales
            );
            assert!(
                (0.6..1.6).contains(&ratio(g.noise, noise)),
                "σ² {}",
                g.noise
            );
            assert!(
                (0.33..3.0).contains(&ratio(g.scale, scale)),
                "s² {}",
                g.scale
            );
        }
        assert!(!exact.sparse && sparse.sparse && sparse.weights.len() == n / 2);
        // The exact predictor interpolates the training targets up to the noise.
        let p = Predictor::new(&exact);
        let (mean, var) = p.predict(&xt.get(0));
        let resid = (mean - Tensor::from_slice(&y))
            .square()
            .mean(Kind::Double)
            .double_value(&[]);
        assert!(resid < 2.0 * noise, "training MSE {resid}");
        assert!(f64s(&var)
            .unwrap()
            .iter()
            .all(|&v| v >= exact.noise && v < exact.noise + scale));
    }

    #[test]
    fn the_reference_preset_holds_the_authors_settings_for_sincos_acrobot() {
        let spec = ModelSpec::parse("gp@reference", &[]).unwrap();
        let cfg = spec.config.gp().unwrap();
        assert_eq!(cfg.inducing, 1000);
        assert_eq!(cfg.inducing_inputs, InducingInputs::Learned);
        assert_eq!(cfg.parameterization, Parameterization::Softplus);
        assert_eq!(cfg.noise_fit, NoiseFit::Fixed);
        assert_eq!(cfg.prior_mean, PriorMean::Constant);
        let start = &cfg.start["acrobot_sincos"];
        let sincos = &crate::system::acrobot::AcrobotSincos;
        let (d, fdim) = (6, data::feature_dim(sincos.spec()));
        assert_eq!(fdim, 7);
        start.check("acrobot_sincos", d, fdim).unwrap();
        // The paper's preset keeps today's fit: no table, logarithms, a learned noise.
        let paper = ModelSpec::parse("gp", &[]).unwrap();
        let paper = paper.config.gp().unwrap();
        assert!(paper.start.is_empty());
        assert_eq!(paper.parameterization, Parameterization::Log);
        assert_eq!(paper.noise_fit, NoiseFit::Learned);
        assert_eq!(paper.prior_mean, PriorMean::Zero);
        // A table of the wrong shape is refused, naming the entry.
        let mut short = start.clone();
        short.lengthscales[2].pop();
        let e = short
            .check("acrobot_sincos", d, fdim)
            .unwrap_err()
            .to_string();
        assert!(e.contains("lengthscales[2] needs 9 values"), "{e}");
    }

    /// Adam's first step moves every raw value by exactly the learning rate (m̂/√v̂ = ±1), so
    /// after one iteration each lengthscale and scale is its start moved by ±lr in the raw
    /// coordinate: ℓ·e^{±lr} under logarithms, softplus(softplus⁻¹(ℓ) ± lr) under softplus.
    /// A fixed noise stays at its start.
    #[test]
    fn starts_land_in_their_units_and_a_fixed_noise_stays() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let n = 60;
        let x: Vec<f64> = (0..4 * n).map(|_| f64::from(normal(&mut rng))).collect();
        let y: Vec<f64> = (0..2 * n)
            .map(|i| (x[i * 2]).sin() + 0.1 * f64::from(normal(&mut rng)))
            .collect();
        // Two units of width 2; the first sees one column (the second is zero padding).
        let mut xs = x.clone();
        for i in 0..n {
            xs[i * 2 + 1] = 0.0;
        }
        let xt = Tensor::from_slice(&xs).view([2, n as i64, 2]);
        let yt = Tensor::from_slice(&y).view([2, n as i64]);
        let start = GpStart {
            noise: vec![4e-6, 5e-2],
            scale: vec![0.5, 2.5],
            lengthscales: vec![vec![2.78], vec![21.48, 1.0]],
        };
        let lr = 5e-2;
        for parameterization in [Parameterization::Log, Parameterization::Softplus] {
            let run = |iterations| {
                let settings = Optimised {
                    iterations,
                    lr,
                    init_noise: 0.1,
                    start: Some(&start),
                    inducing_inputs: InducingInputs::Fixed,
                    noise_fit: NoiseFit::Fixed,
                    parameterization,
                    prior_mean: PriorMean::Zero,
                };
                let (h, _, _) = optimise(&xt, &yt, None, settings, &mut |_| {}).unwrap();
                let l: Vec<f64> = f64s(&h.inv_l().detach())
                    .unwrap()
                    .iter()
                    .map(|v| 1.0 / v)
                    .collect();
                (
                    l,
                    f64s(&h.scale().detach()).unwrap(),
                    f64s(&h.noise().detach()).unwrap(),
                )
            };
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
            let (l0, s0, n0) = run(0);
            assert!(
                close(l0[0], 2.78) && close(l0[2], 21.48) && close(l0[3], 1.0),
                "{l0:?}"
            );
            assert!(close(s0[0], 0.5) && close(s0[1], 2.5), "{s0:?}");
            assert!(close(n0[0], 4e-6) && close(n0[1], 5e-2), "{n0:?}");
            let (l1, s1, n1) = run(1);
            assert_eq!(n1, n0, "a fixed noise moved");
            let moved = |from: f64, to: f64| {
                let candidates = match parameterization {
                    Parameterization::Log => [from * lr.exp(), from / lr.exp()],
                    Parameterization::Softplus => {
                        let softplus = |r: f64| r.exp().ln_1p();
                        let r = inv_softplus(from);
                        [softplus(r + lr), softplus(r - lr)]
                    }
                };
                candidates.iter().any(|&c| close(to, c))
            };
            for (k, &from) in [2.78, 21.48, 1.0].iter().enumerate() {
                let at = [0, 2, 3][k];
                assert!(
                    moved(from, l1[at]),
                    "{parameterization:?} ℓ[{at}]: {from} → {}",
                    l1[at]
                );
            }
            for (j, &from) in [0.5, 2.5].iter().enumerate() {
                assert!(
                    moved(from, s1[j]),
                    "{parameterization:?} s²[{j}]: {from} → {}",
                    s1[j]
                );
            }
        }
    }

    /// A constant prior mean, on 1-D data offset by 3 from the zero the targets are not
    /// standardised to here. Adam's first step moves c by lr·ĝ/(|ĝ| + ε), where
    /// ĝ = ∂ log p / ∂c / n = 1ᵀ(K + σ²I)⁻¹(y − c) / n at the start, computed here from a
    /// kernel matrix built by hand; after the fit, far from the data, the prediction is c itself (the zero-mean GP
    /// predicts 0 there), and c has moved towards the offset.
    #[test]
    fn a_constant_prior_mean_is_fitted_and_far_predictions_revert_to_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 80usize;
        let x: Vec<f64> = (0..n)
            .map(|i| -2.0 + 4.0 * i as f64 / (n - 1) as f64)
            .collect();
        let y: Vec<f64> = x
            .iter()
            .map(|v| 3.0 + (2.0 * v).sin() + 0.05 * f64::from(normal(&mut rng)))
            .collect();
        // The start of fit_dimension: ℓ = 1, s² = 1, σ² = 0.1.
        let k = |a: f64, b: f64| (-0.5 * (a - b) * (a - b)).exp();
        let gram: Vec<f64> = (0..n * n)
            .map(|ij| k(x[ij / n], x[ij % n]) + if ij / n == ij % n { 0.1 } else { 0.0 })
            .collect();
        let alpha = Tensor::linalg_solve(
            &Tensor::from_slice(&gram).view([n as i64, n as i64]),
            &Tensor::from_slice(&y).view([n as i64, 1]),
            true,
        );
        let slope = alpha.sum(Kind::Double).double_value(&[]);
        let lr = 5e-2;
        // The objective is per point, so its gradient in c is −slope/n, and Adam's first
        // step is lr·ĝ/(|ĝ| + 1e-8) with ĝ = slope/n: its size checks the gradient too.
        let g = slope / n as f64;
        let one = fit_dimension(&x, 1, &y, None, 1, lr, PriorMean::Constant).unwrap();
        assert!(
            (one.mean - lr * g / (g.abs() + 1e-8)).abs() < 1e-13,
            "c after one step: {} (slope {slope})",
            one.mean
        );
        let constant = fit_dimension(&x, 1, &y, None, 300, lr, PriorMean::Constant).unwrap();
        let zero = fit_dimension(&x, 1, &y, None, 300, lr, PriorMean::Zero).unwrap();
        assert_eq!(zero.mean, 0.0);
        assert!(
            constant.mean > 1.5 && constant.mean < 4.5,
            "c = {}",
            constant.mean
        );
        let far = Tensor::from_slice(&[50.0f64, -50.0]).view([2, 1]);
        let (at_c, _) = Predictor::new(&constant).predict(&far);
        let (at_0, _) = Predictor::new(&zero).predict(&far);
        for v in f64s(&at_c).unwrap() {
            assert!(
                (v - constant.mean).abs() < 1e-9,
                "{v} vs c = {}",
                constant.mean
            );
        }
        for v in f64s(&at_0).unwrap() {
            assert!(v.abs() < 1e-9, "{v}");
        }
        // Near the data both fit it.
        let near = Tensor::from_slice(&x).view([n as i64, 1]);
        for g in [&constant, &zero] {
            let (mean, _) = Predictor::new(g).predict(&near);
            let rmse = (mean - Tensor::from_slice(&y))
                .square()
                .mean(Kind::Double)
                .double_value(&[])
                .sqrt();
            assert!(rmse < 0.1, "rmse {rmse} with c = {}", g.mean);
        }
    }
}
