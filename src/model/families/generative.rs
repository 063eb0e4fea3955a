//! The sampling-first system models: the conditional VAE and the conditional RealNVP.
//!
//! Both model the whole next observation given s_t (not dimension by dimension). RealNVP has
//! an exact joint density; the VAE has none. For the per-dimension metrics both are scored
//! through Gaussian kernel density estimates over `kde_samples` draws per input (Silverman
//! bandwidth), which the metric table records as `density = kde`. They train through the
//! batched engine, so the K cross-validation folds run as one stack of nets.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

pub(crate) mod config;

pub(crate) use config::{
    FirstKept, FlowNormStats, GenerativeArchitecture, Reconstruction, ScaleOutput, VaeValidation,
};

use super::{boxed, ModelFamily};
use crate::model::config::ModelSpec;
use crate::model::data::{self, Standardizer, Transitions};
use crate::model::engine::{
    self, uniform_fan_in, Arch, EpochProgress, GroupData, Layout, TrainOptions,
};
use crate::model::interface::{Density, DensityModel, Dynamics, Persist, Predictive, SystemModel};
use crate::model::mixture::{normal, MixtureColumn};
use crate::model::name::Family;
use crate::model::store::{self, Sidecar, Stored};
use crate::model::training::{Split, TrainingInfo};
use crate::system::System;

/// The VAE's and RealNVP's entry in the registry.
pub(crate) struct GenerativeFamily;

impl ModelFamily for GenerativeFamily {
    fn serves(&self) -> &'static [Family] {
        &[Family::Vae, Family::Realnvp]
    }

    fn fit_many(
        &self,
        spec: &ModelSpec,
        datasets: &[Transitions],
        seeds: &[u64],
        options: &TrainOptions,
        progress: &mut dyn FnMut(EpochProgress<'_>),
    ) -> Result<Vec<Box<dyn SystemModel>>> {
        Ok(boxed(fit_many(spec, datasets, seeds, options, progress)?))
    }

    fn load(&self, mut stored: Stored) -> Result<Box<dyn SystemModel>> {
        let d = stored.sidecar.observation_dim;
        let system = stored.system;
        let fdim = data::feature_dim(system.spec());
        let features = stored.take_standardizer("feature", fdim)?;
        let targets = stored.take_standardizer("target", d)?;
        let params = stored.take("params")?;
        let buffers = stored.take("buffers")?;
        let sidecar = stored.sidecar;
        let info = sidecar.training.context("model sidecar lacks 'training'")?;
        Ok(Box::new(GenerativeModel::assemble(
            sidecar.model,
            system,
            d,
            params,
            buffers,
            features,
            targets,
            info,
        )?))
    }
}

const BN_EPS: f64 = 1e-5;
const BN_MOMENTUM: f64 = 0.1;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum GenKind {
    Vae,
    RealNvp,
}

#[derive(Clone, Copy)]
enum Act {
    Tanh,
    Relu,
}

/// The stackable network of either family: parameters of U units laid out flat.
pub(crate) struct GenNet {
    pub kind: GenKind,
    /// Conditioning width (the features of s_t).
    pub cond_dim: usize,
    pub target_dim: usize,
    hidden: usize,
    latent: usize,
    couplings: usize,
    reconstruction: Reconstruction,
    vae_validation: VaeValidation,
    flow_norm_stats: FlowNormStats,
    scale_output: ScaleOutput,
    first_kept: FirstKept,
    /// RealNVP's L2 weight decay (0 for the VAE).
    weight_decay: f64,
    params: Layout,
    buffers: Layout,
    /// Reparameterisation noise of the VAE in training, one generator per group so that a
    /// group's run does not depend on the others in its batch.
    noise: std::sync::Mutex<Vec<ChaCha8Rng>>,
}

fn add_mlp(l: &mut Layout, prefix: &str, input: usize, hidden: usize, width: usize, out: usize) {
    let mut fan_in = input;
    for i in 0..hidden {
        l.add(&format!("{prefix}_w{i}"), &[fan_in as i64, width as i64]);
        l.add(&format!("{prefix}_b{i}"), &[1, width as i64]);
        fan_in = width;
    }
    l.add(&format!("{prefix}_wout"), &[fan_in as i64, out as i64]);
    l.add(&format!("{prefix}_bout"), &[1, out as i64]);
}

impl GenNet {
    pub(crate) fn new(
        kind: GenKind,
        cond_dim: usize,
        target_dim: usize,
        cfg: &GenerativeArchitecture,
    ) -> Self {
        let (hidden, width) = (cfg.layers, cfg.width);
        let mut params = Layout::default();
        let mut buffers = Layout::default();
        let d = target_dim;
        match kind {
            GenKind::Vae => {
                let z = cfg.latent;
                add_mlp(&mut params, "enc", d + cond_dim, hidden, width, 2 * z);
                add_mlp(&mut params, "dec", z + cond_dim, hidden, width, d);
            }
            GenKind::RealNvp => {
                for c in 0..cfg.couplings {
                    add_mlp(
                        &mut params,
                        &format!("c{c}_s"),
                        d + cond_dim,
                        hidden,
                        width,
                        d,
                    );
                    add_mlp(
                        &mut params,
                        &format!("c{c}_t"),
                        d + cond_dim,
                        hidden,
                        width,
                        d,
                    );
                    params.add(&format!("bn{c}_log_gamma"), &[1, d as i64]);
                    params.add(&format!("bn{c}_beta"), &[1, d as i64]);
                    buffers.add(&format!("bn{c}_mean"), &[1, d as i64]);
                    buffers.add(&format!("bn{c}_var"), &[1, d as i64]);
                }
            }
        }
        GenNet {
            kind,
            cond_dim,
            target_dim,
            hidden,
            latent: cfg.latent,
            couplings: cfg.couplings,
            reconstruction: cfg.reconstruction,
            vae_validation: cfg.vae_validation,
            flow_norm_stats: cfg.flow_norm_stats,
            scale_output: cfg.scale_output,
            first_kept: cfg.first_kept,
            weight_decay: cfg.weight_decay,
            params,
            buffers,
            noise: std::sync::Mutex::new(vec![]),
        }
    }

    fn p<'a>(&self, params: &'a [Tensor], name: &str) -> &'a Tensor {
        &params[self.params.index(name)]
    }

    fn mlp(&self, params: &[Tensor], prefix: &str, x: &Tensor, act: Act) -> Tensor {
        let mut h = x.shallow_clone();
        for i in 0..self.hidden {
            let w = self.p(params, &format!("{prefix}_w{i}"));
            let b = self.p(params, &format!("{prefix}_b{i}"));
            let z = b.baddbmm(&h, w, 1.0, 1.0);
            h = match act {
                Act::Tanh => z.tanh(),
                Act::Relu => z.relu(),
            };
        }
        let w = self.p(params, &format!("{prefix}_wout"));
        self.p(params, &format!("{prefix}_bout"))
            .baddbmm(&h, w, 1.0, 1.0)
    }

    /// Coupling c keeps the dimensions where its mask is 1 and transforms the others.
    fn mask(&self, c: usize, device: Device) -> Tensor {
        let first = match self.first_kept {
            FirstKept::Even => 0,
            FirstKept::Odd => 1,
        };
        let m: Vec<f32> = (0..self.target_dim)
            .map(|j| (j + c + first).is_multiple_of(2) as i32 as f32)
            .collect();
        Tensor::from_slice(&m)
            .view([1, 1, self.target_dim as i64])
            .to_device(device)
    }

    /// Scale and shift of coupling c from the kept dimensions `kept` and the condition.
    fn coupling(
        &self,
        params: &[Tensor],
        c: usize,
        kept: &Tensor,
        cond: &Tensor,
    ) -> (Tensor, Tensor) {
        let free = 1.0 - self.mask(c, kept.device());
        let input = Tensor::cat(&[kept, cond], 2);
        let log_scale = self.mlp(params, &format!("c{c}_s"), &input, Act::Tanh);
        let s = match self.scale_output {
            ScaleOutput::Tanh => log_scale.tanh(),
            ScaleOutput::Linear => log_scale,
        } * &free;
        let t = self.mlp(params, &format!("c{c}_t"), &input, Act::Relu) * &free;
        (s, t)
    }

    fn bn_stats(&self, buffers: &[Tensor], c: usize) -> (Tensor, Tensor) {
        (
            buffers[self.buffers.index(&format!("bn{c}_mean"))].shallow_clone(),
            buffers[self.buffers.index(&format!("bn{c}_var"))].shallow_clone(),
        )
    }

    /// y [U, B, d] → (z, log |det ∂z/∂y| [U, B]) given the condition [U, B, cond_dim]. In
    /// training the batch-norm layers use (and update the running copies of) batch statistics.
    pub(crate) fn flow_forward(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        y: &Tensor,
        cond: &Tensor,
        train: bool,
    ) -> (Tensor, Tensor) {
        let mut h = y.shallow_clone();
        let mut log_det = Tensor::zeros([y.size()[0], y.size()[1]], (Kind::Float, y.device()));
        for c in 0..self.couplings {
            let m = self.mask(c, h.device());
            let kept = &h * &m;
            let (s, t) = self.coupling(params, c, &kept, cond);
            h = &kept + (1.0 - &m) * (&h * s.exp() + t);
            log_det += s.sum_dim_intlist(2i64, false, Kind::Float);
            let log_gamma = self.p(params, &format!("bn{c}_log_gamma"));
            let beta = self.p(params, &format!("bn{c}_beta"));
            let (mut run_mean, mut run_var) = self.bn_stats(buffers, c);
            let (mean, var) = if train {
                let mean = h.mean_dim(1i64, true, Kind::Float);
                let var = (&h - &mean).square().mean_dim(1i64, true, Kind::Float);
                let n = h.size()[1] as f64;
                tch::no_grad(|| match self.flow_norm_stats {
                    FlowNormStats::RunningAverage => {
                        let _ = run_mean.lerp_(&mean.detach(), BN_MOMENTUM);
                        let unbiased = var.detach() * (n / (n - 1.0).max(1.0));
                        let _ = run_var.lerp_(&unbiased, BN_MOMENTUM);
                    }
                    FlowNormStats::LastBatch => {
                        run_mean.copy_(&mean.detach());
                        run_var.copy_(&var.detach());
                    }
                });
                (mean, var)
            } else {
                (run_mean, run_var)
            };
            let var_eps = var + BN_EPS;
            h = (&h - mean) * var_eps.rsqrt() * log_gamma.exp() + beta;
            log_det += (log_gamma - var_eps.log() * 0.5).sum_dim_intlist(2i64, false, Kind::Float);
        }
        (h, log_det)
    }

    /// z → y, the inverse of [`GenNet::flow_forward`] with running batch-norm statistics.
    pub(crate) fn flow_inverse(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        z: &Tensor,
        cond: &Tensor,
    ) -> Tensor {
        let mut h = z.shallow_clone();
        for c in (0..self.couplings).rev() {
            let log_gamma = self.p(params, &format!("bn{c}_log_gamma"));
            let beta = self.p(params, &format!("bn{c}_beta"));
            let (mean, var) = self.bn_stats(buffers, c);
            h = (&h - beta) * (-log_gamma).exp() * (var + BN_EPS).sqrt() + mean;
            let m = self.mask(c, h.device());
            let kept = &h * &m;
            let (s, t) = self.coupling(params, c, &kept, cond);
            h = &kept + (1.0 - &m) * ((&h - t) * (-s).exp());
        }
        h
    }

    /// Exact log p(y | cond) [U, B] (standardised units), eval-mode batch norm.
    pub(crate) fn log_prob(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        y: &Tensor,
        cond: &Tensor,
    ) -> Tensor {
        self.flow_log_prob(params, buffers, y, cond, false)
    }

    fn flow_log_prob(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        y: &Tensor,
        cond: &Tensor,
        train: bool,
    ) -> Tensor {
        let (z, log_det) = self.flow_forward(params, buffers, y, cond, train);
        let d = self.target_dim as f64;
        z.square().sum_dim_intlist(2i64, false, Kind::Float) * -0.5
            - 0.5 * d * (2.0 * std::f64::consts::PI).ln()
            + log_det
    }

    /// VAE decoder: z [U, B, latent] and the condition → y.
    fn decode(&self, params: &[Tensor], z: &Tensor, cond: &Tensor) -> Tensor {
        self.mlp(params, "dec", &Tensor::cat(&[z, cond], 2), Act::Tanh)
    }

    /// Per-row VAE loss [U, B]: squared error summed (or averaged, `reconstruction`) over
    /// y's dimensions + KL. Training draws z by reparameterisation; evaluation decodes the
    /// posterior mean, so that the validation loss that picks the best weights is not noisy
    /// (or, with `vae_validation = "prior_draw"`, a draw from the prior, as the authors do).
    fn vae_rows(&self, params: &[Tensor], x: &Tensor, y: &Tensor, train: bool) -> Tensor {
        let l = self.latent as i64;
        let h = self.mlp(params, "enc", &Tensor::cat(&[y, x], 2), Act::Tanh);
        let mu = h.narrow(2, 0, l);
        let log_var = h.narrow(2, l, l);
        let z = if train {
            &mu + (&log_var * 0.5).exp() * self.training_noise(x, l)
        } else {
            match self.vae_validation {
                VaeValidation::PosteriorMean => mu.shallow_clone(),
                VaeValidation::PriorDraw => self.training_noise(x, l),
            }
        };
        let y_hat = self.decode(params, &z, x);
        let squared = (y - y_hat).square();
        let recon = match self.reconstruction {
            Reconstruction::Sum => squared.sum_dim_intlist(2i64, false, Kind::Float),
            Reconstruction::Mean => squared.mean_dim(2i64, false, Kind::Float),
        };
        let kl = (mu.square() + log_var.exp() - 1.0 - &log_var).sum_dim_intlist(
            2i64,
            false,
            Kind::Float,
        ) * 0.5;
        recon + kl
    }

    /// Standard normal draws [G, B, l] from each group's training generator (the batch of x).
    fn training_noise(&self, x: &Tensor, l: i64) -> Tensor {
        let (g, b) = (x.size()[0], x.size()[1]);
        let mut noise = self.noise.lock().expect("training noise lock");
        if noise.is_empty() {
            noise.push(ChaCha8Rng::seed_from_u64(0));
        }
        let groups = noise.len();
        let mut eps = Vec::with_capacity((g * b * l) as usize);
        for u in 0..g as usize {
            let rng = &mut noise[u % groups];
            eps.extend((0..b * l).map(|_| normal(rng)));
        }
        Tensor::from_slice(&eps)
            .view([g, b, l])
            .to_device(x.device())
    }

    /// Standardised draws y [1, n, d] for conditions [1, n, cond_dim] from the standard
    /// normals `noise` (n × latent for the VAE, n × d for RealNVP).
    fn draw(&self, params: &[Tensor], buffers: &[Tensor], cond: &Tensor, noise: &[f32]) -> Tensor {
        let n = cond.size()[1];
        let width = match self.kind {
            GenKind::Vae => self.latent,
            GenKind::RealNvp => self.target_dim,
        } as i64;
        let z = Tensor::from_slice(noise).view([1, n, width]);
        match self.kind {
            GenKind::Vae => self.decode(params, &z, cond),
            GenKind::RealNvp => self.flow_inverse(params, buffers, &z, cond),
        }
    }

    fn noise_width(&self) -> usize {
        match self.kind {
            GenKind::Vae => self.latent,
            GenKind::RealNvp => self.target_dim,
        }
    }
}

impl Arch for GenNet {
    fn weight_decay(&self) -> f64 {
        self.weight_decay
    }
    fn units_per_group(&self) -> usize {
        1
    }
    fn params(&self) -> &Layout {
        &self.params
    }
    fn buffers(&self) -> &Layout {
        &self.buffers
    }
    fn input_dim(&self) -> usize {
        self.cond_dim
    }
    fn target_dim(&self) -> usize {
        self.target_dim
    }
    fn init_unit(&self, _unit: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.params.total() as usize);
        for i in 0..self.params.len() {
            let shape = self.params.shape(i);
            let count: i64 = shape.iter().product();
            let name = self.params.name(i);
            if name.starts_with("bn") {
                // log γ = 0, β = 0: the flow starts as the identity's affine part.
                out.extend(std::iter::repeat_n(0.0, count as usize));
                continue;
            }
            // Weights are [fan_in, out]; a bias shares the fan-in of its weight.
            let fan_in = if name.contains("_w") {
                shape[0] as usize
            } else {
                let w = name.replace("_b", "_w");
                self.params.shape(self.params.index(&w))[0] as usize
            };
            uniform_fan_in(rng, count as usize, fan_in, &mut out);
        }
        out
    }
    fn seed_groups(&self, seeds: &[u64]) {
        *self.noise.lock().expect("training noise lock") = seeds
            .iter()
            .map(|&s| ChaCha8Rng::seed_from_u64(crate::seeds::derive_seed(s, 0x7ae0)))
            .collect();
    }
    fn init_buffers_unit(&self) -> Vec<f32> {
        let mut out = vec![];
        for i in 0..self.buffers.len() {
            let count: i64 = self.buffers.shape(i).iter().product();
            let v = if self.buffers.name(i).ends_with("_var") {
                1.0
            } else {
                0.0
            };
            out.extend(std::iter::repeat_n(v, count as usize));
        }
        out
    }
    fn losses(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        y: &Tensor,
        weight: Option<&Tensor>,
        train: bool,
    ) -> Tensor {
        let rows = match self.kind {
            GenKind::Vae => self.vae_rows(params, x, y, train),
            GenKind::RealNvp => -self.flow_log_prob(params, buffers, y, x, train),
        };
        engine::mean_rows(rows, weight)
    }
}

/// Silverman's rule-of-thumb bandwidth factor for n one-dimensional samples, as scipy's
/// `gaussian_kde(bw_method="silverman")`: (n · 3/4)^(−1/5), times the sample standard deviation.
pub(crate) fn silverman_factor(n: usize) -> f64 {
    (n as f64 * 0.75).powf(-0.2)
}

/// Per-dimension Gaussian KDEs of `draws` (n inputs × s draws × d, row-major by input then
/// draw), one mixture column per dimension with s equal-weight components each. `floor`
/// bounds each dimension's bandwidth from below (all draws equal would give a zero width).
pub(crate) fn kde_columns(
    draws: &[f64],
    n: usize,
    s: usize,
    d: usize,
    floor: &[f64],
) -> Vec<MixtureColumn> {
    let factor = silverman_factor(s);
    (0..d)
        .map(|j| {
            let mut means = Vec::with_capacity(n * s);
            let mut sigmas = Vec::with_capacity(n * s);
            for i in 0..n {
                let v: Vec<f64> = (0..s).map(|k| draws[(i * s + k) * d + j]).collect();
                let mean = v.iter().sum::<f64>() / s as f64;
                let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (s as f64 - 1.0);
                let h = (factor * var.sqrt()).max(floor[j]);
                means.extend_from_slice(&v);
                sigmas.extend(std::iter::repeat_n(h, s));
            }
            MixtureColumn {
                k: s,
                weights: vec![1.0 / s as f64; n * s],
                means,
                sigmas,
                discrete: false,
            }
        })
        .collect()
}

pub(crate) struct GenerativeModel {
    pub spec: ModelSpec,
    /// Resolved once, when the model is fitted or loaded.
    pub system: &'static dyn System,
    pub observation_dim: usize,
    pub net: GenNet,
    /// [1, P] and [1, Q]: one unit.
    pub params: Tensor,
    pub buffers: Tensor,
    pub features: Standardizer,
    pub targets: Standardizer,
    pub info: TrainingInfo,
    param_views: Vec<Tensor>,
    buffer_views: Vec<Tensor>,
}

fn kind_of(family: Family) -> Result<GenKind> {
    Ok(match family {
        Family::Vae => GenKind::Vae,
        Family::Realnvp => GenKind::RealNvp,
        other => bail!("{other:?} is not a VAE or RealNVP"),
    })
}

/// Fits one VAE or RealNVP per data set in one batched engine run (see
/// [`super::fit_many`]).
pub(crate) fn fit_many(
    spec: &ModelSpec,
    datasets: &[Transitions],
    seeds: &[u64],
    options: &TrainOptions,
    progress: &mut dyn FnMut(EpochProgress<'_>),
) -> Result<Vec<GenerativeModel>> {
    let kind = kind_of(spec.config.family())?;
    let cfg = spec.config.generative()?;
    let system = datasets.first().context("no data set to fit")?.system;
    let d = datasets[0].observation_dim;
    let fdim = data::feature_dim(system.spec());
    let net = GenNet::new(kind, fdim, d, &cfg);
    let started = Instant::now();
    let mut groups = vec![];
    let mut prepared = vec![];
    for (data, &seed) in datasets.iter().zip(seeds) {
        let sp = Split::new(
            data,
            cfg.trainer.val_fraction,
            options.split,
            seed,
            cfg.trainer.standardize,
        )?;
        groups.push(GroupData {
            x_train: sp.inputs(&sp.train),
            y_train: sp.targets.apply(&sp.train.next),
            x_val: sp.inputs(&sp.val),
            y_val: sp.targets.apply(&sp.val.next),
            seed,
        });
        let Split {
            features,
            targets,
            sizes,
            ..
        } = sp;
        prepared.push((features, targets, sizes));
    }
    let trained = engine::train(&net, &groups, &cfg.trainer, options, progress)?;
    let seconds = started.elapsed().as_secs_f64() / datasets.len() as f64;
    let mut models = vec![];
    for (k, (features, targets, sizes)) in prepared.into_iter().enumerate() {
        let info = TrainingInfo::of_units(&trained, k..k + 1, &sizes, seconds);
        models.push(GenerativeModel::assemble(
            spec.clone(),
            system,
            d,
            trained.params.narrow(0, k as i64, 1).copy(),
            trained.buffers.narrow(0, k as i64, 1).copy(),
            features,
            targets,
            info,
        )?);
    }
    Ok(models)
}

impl GenerativeModel {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        spec: ModelSpec,
        system: &'static dyn System,
        observation_dim: usize,
        params: Tensor,
        buffers: Tensor,
        features: Standardizer,
        targets: Standardizer,
        info: TrainingInfo,
    ) -> Result<Self> {
        let kind = kind_of(spec.config.family())?;
        let fdim = data::feature_dim(system.spec());
        let net = GenNet::new(kind, fdim, observation_dim, &spec.config.generative()?);
        if params.size() != [1, net.params.total()] {
            bail!(
                "params have shape {:?}, the configuration needs [1, {}]",
                params.size(),
                net.params.total()
            );
        }
        if params.size()[0] != buffers.size()[0] || buffers.size()[1] != net.buffers.total() {
            bail!(
                "buffers have shape {:?}, expected [1, {}]",
                buffers.size(),
                net.buffers.total()
            );
        }
        let param_views = net.params.views(&params);
        let buffer_views = net.buffers.views(&buffers);
        Ok(GenerativeModel {
            spec,
            system,
            observation_dim,
            net,
            params,
            buffers,
            features,
            targets,
            info,
            param_views,
            buffer_views,
        })
    }

    fn condition(&self, observations: &[f64], actions: &[f64], repeat: usize) -> Result<Tensor> {
        let d = self.observation_dim;
        let spec = self.system.spec();
        data::batch_rows(spec, observations, actions, d)?;
        let x = self
            .features
            .apply(&data::features(spec, observations, actions, d));
        let f = self.net.cond_dim;
        let n = observations.len() / d;
        let mut rows = Vec::with_capacity(n * repeat * f);
        for i in 0..n {
            for _ in 0..repeat {
                rows.extend_from_slice(&x[i * f..(i + 1) * f]);
            }
        }
        Ok(Tensor::from_slice(&rows).view([1, (n * repeat) as i64, f as i64]))
    }

    /// `repeat` draws per row (row-major: row, draw, dimension), in observation units.
    fn draws(
        &self,
        observations: &[f64],
        actions: &[f64],
        repeat: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        let cond = self.condition(observations, actions, repeat)?;
        let count = observations.len() / self.observation_dim * repeat * self.net.noise_width();
        let noise: Vec<f32> = (0..count).map(|_| normal(rng)).collect();
        let y = tch::no_grad(|| {
            self.net
                .draw(&self.param_views, &self.buffer_views, &cond, &noise)
        });
        let y = Vec::<f32>::try_from(y.contiguous().view([-1]))?;
        let d = self.observation_dim;
        let out: Vec<f64> = y
            .iter()
            .enumerate()
            .map(|(i, &z)| f64::from(z) * self.targets.std[i % d] + self.targets.mean[i % d])
            .collect();
        if let Some(i) = out.iter().position(|v| !v.is_finite()) {
            bail!(
                "{}: a draw is not finite (row {})",
                self.spec.name,
                i / d / repeat
            );
        }
        Ok(out)
    }

    /// Draws for the metrics from a generator fixed by the training seed, so that scoring a
    /// model twice gives the same numbers whatever sampling happened in between.
    fn scoring_draws(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(crate::seeds::derive_seed(self.info.seed, 0x6de));
        self.draws(observations, actions, self.kde_samples(), &mut rng)
    }

    fn kde(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<MixtureColumn>> {
        let s = self.kde_samples();
        let draws = self.scoring_draws(observations, actions)?;
        let floor: Vec<f64> = self.targets.std.iter().map(|s| s * 1e-6).collect();
        Ok(kde_columns(
            &draws,
            observations.len() / self.observation_dim,
            s,
            self.observation_dim,
            &floor,
        ))
    }

    /// Exact log p(next | observation, action) of RealNVP, in observation units.
    pub(crate) fn log_density(
        &self,
        observations: &[f64],
        actions: &[f64],
        next: &[f64],
    ) -> Result<Vec<f64>> {
        if self.net.kind != GenKind::RealNvp {
            bail!("{} has no exact density", self.spec.name);
        }
        let cond = self.condition(observations, actions, 1)?;
        let d = self.observation_dim;
        let y = Tensor::from_slice(&self.targets.apply(next)).view([
            1,
            (observations.len() / d) as i64,
            d as i64,
        ]);
        let lp = tch::no_grad(|| {
            self.net
                .log_prob(&self.param_views, &self.buffer_views, &y, &cond)
        });
        let log_jac: f64 = self.targets.std.iter().map(|s| s.ln()).sum();
        Ok(Vec::<f32>::try_from(lp.view([-1]))?
            .into_iter()
            .map(|v| f64::from(v) - log_jac)
            .collect())
    }
}

impl GenerativeModel {
    fn kde_samples(&self) -> usize {
        self.spec
            .config
            .generative()
            .expect("a generative model has generative settings")
            .kde_samples
    }
}

impl Dynamics for GenerativeModel {
    fn observation_dim(&self) -> usize {
        self.observation_dim
    }
    fn is_deterministic(&self) -> bool {
        false
    }
    /// The Monte Carlo mean of the scoring draws (the KDE's own mean).
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        let s = self.kde_samples();
        let d = self.observation_dim;
        let draws = self.scoring_draws(observations, actions)?;
        Ok((0..observations.len() / d)
            .flat_map(|i| {
                let draws = &draws;
                (0..d).map(move |j| {
                    (0..s).map(|k| draws[(i * s + k) * d + j]).sum::<f64>() / s as f64
                })
            })
            .collect())
    }
    fn sample(
        &self,
        observations: &[f64],
        actions: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        self.draws(observations, actions, 1, rng)
    }
}

impl DensityModel for GenerativeModel {
    fn density(&self) -> Density {
        Density::Kde
    }
    fn predictive(&self, data: &Transitions) -> Result<Predictive> {
        self.kde(&data.observations, &data.actions)
            .map(Predictive::Kde)
    }
    fn teacher_forced_mean(&self, data: &Transitions) -> Result<Vec<f64>> {
        self.predict_mean(&data.observations, &data.actions)
    }
    fn joint_log_density(
        &self,
        observations: &[f64],
        actions: &[f64],
        next: &[f64],
    ) -> Result<Option<Vec<f64>>> {
        match self.net.kind {
            GenKind::RealNvp => self.log_density(observations, actions, next).map(Some),
            GenKind::Vae => Ok(None),
        }
    }
}

impl Persist for GenerativeModel {
    fn save(&self, path: &Path) -> Result<()> {
        let meta = Sidecar::trained(
            &self.spec,
            self.system.name(),
            self.observation_dim,
            &self.info,
        );
        let tensors =
            store::net_tensors(&self.params, &self.buffers, &self.features, &self.targets);
        store::write(path, &tensors, meta).with_context(|| path.display().to_string())
    }
}

impl SystemModel for GenerativeModel {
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

// SAFETY: after `assemble`, a GenerativeModel only reads its tensors (draws and densities run
// under no_grad with no in-place operations; the training-only noise sits behind a mutex),
// and libtorch's reference counts are atomic, so concurrent readers are sound.
unsafe impl Sync for GenerativeModel {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::settings::KeepWeights;

    fn small(kind: &str, d: usize, cond: usize) -> (GenNet, GenerativeArchitecture) {
        let config = ModelSpec::parse(kind, &[]).unwrap().config;
        let k = kind_of(config.family()).unwrap();
        let cfg = config.generative().unwrap().clone();
        (GenNet::new(k, cond, d, &cfg), cfg)
    }

    #[test]
    fn flow_inverse_undoes_forward() {
        let (net, _) = small("realnvp", 3, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let p = Tensor::from_slice(&net.init_unit(0, &mut rng)).view([1, -1]);
        // Non-trivial batch-norm statistics, so the inverse has something to undo.
        let b = Tensor::from_slice(&net.init_buffers_unit()).view([1, -1]) * 1.5 + 0.2;
        let (pv, bv) = (net.params.views(&p), net.buffers.views(&b));
        let y = Tensor::randn([1, 64, 3], (Kind::Float, tch::Device::Cpu));
        let c = Tensor::randn([1, 64, 2], (Kind::Float, tch::Device::Cpu));
        let (z, _) = net.flow_forward(&pv, &bv, &y, &c, false);
        let back = net.flow_inverse(&pv, &bv, &z, &c);
        let err: f64 = (back - y).abs().max().double_value(&[]);
        assert!(err < 1e-4, "inverse error {err}");
    }

    /// Trains a 2-D flow on a correlated, shifted Gaussian and sums its density on a grid.
    #[test]
    fn flow_density_integrates_to_one_on_a_grid() {
        let (_, mut cfg) = small("realnvp", 2, 1);
        cfg.trainer.epochs = 30;
        let net = GenNet::new(GenKind::RealNvp, 1, 2, &cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 1000;
        let (mut x, mut y) = (vec![], vec![]);
        for _ in 0..n {
            let c = normal(&mut rng);
            let (a, b) = (normal(&mut rng), normal(&mut rng));
            x.push(c);
            y.extend_from_slice(&[0.5 * c + 0.6 * a, 0.8 * a + 0.4 * b * b - 0.3]);
        }
        let group = GroupData {
            x_train: x.clone(),
            y_train: y.clone(),
            x_val: x[..100].to_vec(),
            y_val: y[..200].to_vec(),
            seed: 5,
        };
        let trained = engine::train(
            &net,
            &[group],
            &cfg.trainer,
            &TrainOptions::default(),
            &mut |_| {},
        )
        .unwrap();
        let (pv, bv) = (
            net.params.views(&trained.params),
            net.buffers.views(&trained.buffers),
        );
        for cond in [-1.0f32, 0.0, 1.5] {
            let (lo, hi, k) = (-8.0f32, 8.0f32, 321);
            let step = (hi - lo) / (k - 1) as f32;
            let mut grid = Vec::with_capacity(k * k * 2);
            for a in 0..k {
                for b in 0..k {
                    grid.extend_from_slice(&[lo + a as f32 * step, lo + b as f32 * step]);
                }
            }
            let yg = Tensor::from_slice(&grid).view([1, (k * k) as i64, 2]);
            let cg = Tensor::full(
                [1, (k * k) as i64, 1],
                f64::from(cond),
                (Kind::Float, tch::Device::Cpu),
            );
            let lp = tch::no_grad(|| net.log_prob(&pv, &bv, &yg, &cg));
            let mass = lp.exp().sum(Kind::Double).double_value(&[]) * f64::from(step * step);
            assert!((mass - 1.0).abs() < 0.02, "condition {cond}: mass {mass}");
        }
        let first = trained.history.first().unwrap().val_loss[0];
        let last = trained.best_val_loss[0];
        assert!(last < first - 0.3, "NLL did not drop: {first} → {last}");
    }

    /// Zero weights and biases everywhere, so that every MLP outputs its output bias; `set`
    /// fills named entries.
    fn constant_params(net: &GenNet, set: &[(&str, f64)]) -> Tensor {
        let p = Tensor::zeros([1, net.params.total()], (Kind::Float, Device::Cpu));
        for (name, v) in set {
            let _ = net.params.view(&p, net.params.index(name)).fill_(*v);
        }
        p
    }

    fn rows_of(t: &Tensor) -> Vec<f64> {
        Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
    }

    /// The authors' coupling (`@reference`): an unbounded log-scale and a first mask that
    /// keeps the odd dimensions, against the closed form of one coupling whose scale net
    /// outputs 2 everywhere and whose shift is 0.
    #[test]
    fn the_reference_coupling_keeps_the_odd_dimensions_and_an_unbounded_log_scale() {
        let (d, n) = (4usize, 6i64);
        let y = Tensor::randn([1, n, d as i64], (Kind::Float, Device::Cpu));
        let c = Tensor::zeros([1, n, 1], (Kind::Float, Device::Cpu));
        for (first_kept, scale_output, transformed, log_scale) in [
            (FirstKept::Even, ScaleOutput::Tanh, [1, 3], 2f64.tanh()),
            (FirstKept::Odd, ScaleOutput::Linear, [0, 2], 2.0),
        ] {
            let (_, mut cfg) = small("realnvp", d, 1);
            cfg.couplings = 1;
            cfg.first_kept = first_kept;
            cfg.scale_output = scale_output;
            let net = GenNet::new(GenKind::RealNvp, 1, d, &cfg);
            let p = constant_params(&net, &[("c0_s_bout", 2.0)]);
            let b = Tensor::from_slice(&net.init_buffers_unit()).view([1, -1]);
            let (pv, bv) = (net.params.views(&p), net.buffers.views(&b));
            let (z, log_det) = tch::no_grad(|| net.flow_forward(&pv, &bv, &y, &c, false));
            // Batch norm with mean 0, variance 1, γ = 1, β = 0 divides by √(1 + ε).
            let norm = (1.0 + BN_EPS).sqrt();
            let (yv, zv) = (rows_of(&y), rows_of(&z));
            for (i, (&yi, &zi)) in yv.iter().zip(&zv).enumerate() {
                let scale = if transformed.contains(&(i % d)) {
                    log_scale.exp()
                } else {
                    1.0
                };
                let want = yi * scale / norm;
                assert!(
                    (zi - want).abs() < 1e-5 * want.abs().max(1.0),
                    "{i}: {zi} vs {want}"
                );
            }
            let want = 2.0 * log_scale - 0.5 * d as f64 * (1.0 + BN_EPS).ln();
            for ld in rows_of(&log_det) {
                assert!((ld - want).abs() < 1e-5, "log det {ld} vs {want}");
            }
        }
    }

    /// `flow_norm_stats`: a training pass leaves the running average (momentum 0.1, unbiased
    /// variance) or, as the authors' momentum-0 BatchNormFlow, the batch's own mean and biased
    /// variance. One identity coupling (all weights 0), so the statistics are the batch's.
    #[test]
    fn the_flow_keeps_running_or_last_batch_statistics() {
        let (d, n) = (3usize, 7usize);
        let y = Tensor::randn([1, n as i64, d as i64], (Kind::Float, Device::Cpu)) * 2.0 + 0.5;
        let c = Tensor::zeros([1, n as i64, 1], (Kind::Float, Device::Cpu));
        let yv = rows_of(&y);
        let mean: Vec<f64> = (0..d)
            .map(|j| (0..n).map(|i| yv[i * d + j]).sum::<f64>() / n as f64)
            .collect();
        let ss: Vec<f64> = (0..d)
            .map(|j| {
                (0..n)
                    .map(|i| (yv[i * d + j] - mean[j]).powi(2))
                    .sum::<f64>()
            })
            .collect();
        for stats in [FlowNormStats::RunningAverage, FlowNormStats::LastBatch] {
            let (_, mut cfg) = small("realnvp", d, 1);
            cfg.couplings = 1;
            cfg.flow_norm_stats = stats;
            let net = GenNet::new(GenKind::RealNvp, 1, d, &cfg);
            let p = constant_params(&net, &[]);
            let b = Tensor::from_slice(&net.init_buffers_unit()).view([1, -1]);
            let (pv, bv) = (net.params.views(&p), net.buffers.views(&b));
            let _ = tch::no_grad(|| net.flow_forward(&pv, &bv, &y, &c, true));
            let (m, v) = (rows_of(&bv[0]), rows_of(&bv[1]));
            for j in 0..d {
                let (want_m, want_v) = match stats {
                    FlowNormStats::RunningAverage => {
                        (0.1 * mean[j], 0.9 + 0.1 * ss[j] / (n - 1) as f64)
                    }
                    FlowNormStats::LastBatch => (mean[j], ss[j] / n as f64),
                };
                assert!(
                    (m[j] - want_m).abs() < 1e-5,
                    "{stats:?} mean {j}: {} vs {want_m}",
                    m[j]
                );
                assert!(
                    (v[j] - want_v).abs() < 1e-4,
                    "{stats:?} var {j}: {} vs {want_v}",
                    v[j]
                );
            }
        }
    }

    /// `reconstruction` and `vae_validation` against closed forms.
    #[test]
    fn the_reference_vae_averages_its_reconstruction_and_validates_on_a_prior_draw() {
        let (d, n) = (3usize, 5i64);
        let y = Tensor::randn([1, n, d as i64], (Kind::Float, Device::Cpu));
        let x = Tensor::randn([1, n, 2], (Kind::Float, Device::Cpu));
        // Zero encoder: μ = 0 and log σ² = 0, so KL = 0; the decoder outputs its bias 0.5.
        let yv = rows_of(&y);
        for (recon, per) in [
            (Reconstruction::Sum, 1.0),
            (Reconstruction::Mean, 1.0 / 3.0),
        ] {
            let (_, mut cfg) = small("vae", d, 2);
            cfg.reconstruction = recon;
            let net = GenNet::new(GenKind::Vae, 2, d, &cfg);
            let p = constant_params(&net, &[("dec_bout", 0.5)]);
            let rows = rows_of(&tch::no_grad(|| {
                net.vae_rows(&net.params.views(&p), &x, &y, false)
            }));
            for (i, r) in rows.iter().enumerate() {
                let sq: f64 = (0..d).map(|j| (yv[i * d + j] - 0.5).powi(2)).sum();
                assert!(
                    (r - sq * per).abs() < 1e-5,
                    "{recon:?} row {i}: {r} vs {}",
                    sq * per
                );
            }
        }
        // The posterior is the prior (μ = 0, σ = 1): a training pass decodes μ + σ·ε = ε, and a
        // prior-draw validation pass decodes ε from the same generator, so the losses agree bit
        // for bit; the posterior mean decodes z = 0 instead.
        let mut losses = vec![];
        for validation in [VaeValidation::PriorDraw, VaeValidation::PosteriorMean] {
            let (_, mut cfg) = small("vae", d, 2);
            cfg.vae_validation = validation;
            let net = GenNet::new(GenKind::Vae, 2, d, &cfg);
            // Small enough hidden weights that no tanh saturates: z reaches the output.
            let mut weights: Vec<(String, f64)> = (0..cfg.layers)
                .map(|i| (format!("dec_w{i}"), if i == 0 { 0.3 } else { 0.02 }))
                .collect();
            weights.push(("dec_wout".into(), 0.7));
            let weights: Vec<(&str, f64)> = weights.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            let p = constant_params(&net, &weights);
            let pv = net.params.views(&p);
            net.seed_groups(&[9]);
            let train = rows_of(&tch::no_grad(|| net.vae_rows(&pv, &x, &y, true)));
            net.seed_groups(&[9]);
            let val = rows_of(&tch::no_grad(|| net.vae_rows(&pv, &x, &y, false)));
            losses.push((train, val));
        }
        assert_eq!(losses[0].0, losses[0].1, "prior draw = training pass");
        assert_eq!(losses[0].0, losses[1].0, "same training pass");
        assert_ne!(
            losses[1].0, losses[1].1,
            "the posterior mean decodes another z"
        );
    }

    /// `keep_weights`: the last epoch's weights (the authors' RealNVP) or the best
    /// validation epoch's, each with the validation loss that its history recorded.
    #[test]
    fn a_fit_keeps_the_best_or_the_last_epochs_weights() {
        let (_, mut cfg) = small("vae", 2, 1);
        cfg.trainer.epochs = 25;
        cfg.trainer.lr = 3e-2;
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (x, y): (Vec<f32>, Vec<f32>) = (0..300)
            .map(|_| {
                let c = normal(&mut rng);
                (c, c * 0.8 + 0.3 * normal(&mut rng))
            })
            .unzip();
        let y: Vec<f32> = y.iter().flat_map(|&v| [v, -v]).collect();
        let group = GroupData {
            x_train: x[..240].to_vec(),
            y_train: y[..480].to_vec(),
            x_val: x[240..].to_vec(),
            y_val: y[480..].to_vec(),
            seed: 3,
        };
        let mut kept = vec![];
        for keep in [KeepWeights::BestValidation, KeepWeights::LastEpoch] {
            cfg.trainer.keep_weights = keep;
            let net = GenNet::new(GenKind::Vae, 1, 2, &cfg);
            let t = engine::train(
                &net,
                std::slice::from_ref(&group),
                &cfg.trainer,
                &TrainOptions::default(),
                &mut |_| {},
            )
            .unwrap();
            let history: Vec<f64> = t.history.iter().map(|r| r.val_loss[0]).collect();
            let want = match keep {
                KeepWeights::BestValidation => {
                    history.iter().copied().fold(f64::INFINITY, f64::min)
                }
                KeepWeights::LastEpoch => *history.last().unwrap(),
            };
            assert_eq!(t.best_val_loss[0], want, "{keep:?}: {history:?}");
            // The kept weights give that validation loss again.
            let xv = Tensor::from_slice(&group.x_val).view([1, -1, 1]);
            let yv = Tensor::from_slice(&group.y_val).view([1, -1, 2]);
            let again = tch::no_grad(|| {
                engine::mean_rows(
                    net.vae_rows(&net.params.views(&t.params), &xv, &yv, false),
                    None,
                )
            })
            .double_value(&[0]);
            assert!((again - want).abs() < 1e-5, "{keep:?}: {again} vs {want}");
            kept.push((t.params, history));
        }
        let history = &kept[0].1;
        let best = history.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(
            best < *history.last().unwrap(),
            "the last epoch should not be the best here: {history:?}"
        );
        assert!(
            !kept[0].0.equal(&kept[1].0),
            "the last epoch's weights are another epoch's"
        );
    }

    #[test]
    fn kde_columns_are_normalised_positive_densities() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (n, s, d) = (3, 30, 2);
        let draws: Vec<f64> = (0..n * s * d)
            .map(|i| f64::from(normal(&mut rng)) * (1 + i % 2) as f64)
            .collect();
        let cols = kde_columns(&draws, n, s, d, &[1e-9, 1e-9]);
        for col in &cols {
            for i in 0..n {
                let (lo, hi, k) = (-20.0, 20.0, 8001);
                let step = (hi - lo) / (k - 1) as f64;
                let mass: f64 = (0..k)
                    .map(|t| col.density(i, lo + t as f64 * step))
                    .sum::<f64>()
                    * step;
                assert!((mass - 1.0).abs() < 1e-6, "mass {mass}");
                assert!(col.density(i, 0.3) > 0.0 && col.density(i, 15.0) >= 0.0);
                assert!((col.cdf(i, 1e3) - 1.0).abs() < 1e-12);
            }
        }
        // Silverman's factor as scipy computes it for 30 one-dimensional points.
        assert!((silverman_factor(30) - 0.53650).abs() < 1e-4);
        // Identical draws fall back to the floor width instead of a zero-width kernel.
        let same = kde_columns(&[1.0; 30], 1, 30, 1, &[0.01]);
        assert_eq!(same[0].sigmas[0], 0.01);
    }
}
