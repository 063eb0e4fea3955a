//! The neural system models (DARNN, DMDN, DARMDN, PETS and their `_det` variants): fitting
//! through the batched engine, teacher-forced predictive mixtures, and batched sampling.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

pub(crate) mod config;

use super::{boxed, ModelFamily};
use crate::model::config::ModelSpec;
use crate::model::data::{self, Standardizer, Transitions};
use crate::model::engine::{self, Arch, EpochProgress, GroupData, TrainOptions};
use crate::model::interface::{Density, DensityModel, Dynamics, Persist, Predictive, SystemModel};
use crate::model::mixture::{interleave_means, normal, MixtureColumn};
use crate::model::name::Family;
use crate::model::nets::{Heads, MdnArchitecture, Net, NetKind, Pass};
use crate::model::store::{self, Sidecar, Stored};
use crate::model::training::{Split, TrainingInfo};
use crate::system::System;

/// The net each family trains: a regression net per dimension (DARNN), one joint mixture
/// (DMDN, and each PETS member; DMDN's on the residual trunk with `residual = true`), or a
/// 1-D mixture per dimension (DARMDN).
fn net_kind(family: Family, cfg: &MdnArchitecture) -> Result<NetKind> {
    Ok(match family {
        Family::Darnn => NetKind::Regression,
        Family::Dmdn if cfg.residual => NetKind::JointResidual,
        Family::Dmdn | Family::Pets => NetKind::JointMixture,
        Family::Darmdn => NetKind::DimMixture,
        other => bail!("{other} is not a mixture-density net"),
    })
}

/// The net of `family` for `system`'s data, with class heads for its discrete observables;
/// the joint mixtures (DMDN, PETS) have no per-dimension unit to carry one and refuse them.
fn net_for(
    family: Family,
    system: &dyn System,
    observation_dim: usize,
    cfg: &MdnArchitecture,
) -> Result<Net> {
    let kind = net_kind(family, cfg)?;
    let spec = system.spec();
    let classes = data::target_classes(spec);
    if matches!(kind, NetKind::JointMixture | NetKind::JointResidual) {
        if let Some(o) = spec.observables.iter().find(|o| o.kind.is_discrete()) {
            bail!(
                "{family} models every dimension with one joint Gaussian mixture and cannot predict the {} observable '{}': use darmdn or darnn, whose per-dimension units have class heads",
                o.kind.label(),
                o.name
            );
        }
    }
    Ok(Net::new(
        kind,
        data::feature_dim(spec),
        observation_dim,
        cfg,
        &classes,
    ))
}

/// The mixture-density nets' entry in the registry.
pub(crate) struct MdnFamily;

impl ModelFamily for MdnFamily {
    fn serves(&self) -> &'static [Family] {
        &[Family::Darnn, Family::Dmdn, Family::Darmdn, Family::Pets]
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
        let spec = stored.sidecar.model.clone();
        let net = net_for(spec.config.family(), system, d, &spec.config.mdn()?)?;
        let params = stored.take("params")?;
        let buffers = stored.take("buffers")?;
        if params.size().len() != 2 || params.size()[1] != net.params().total() {
            bail!(
                "params have shape {:?}, the configuration needs [_, {}]",
                params.size(),
                net.params().total()
            );
        }
        if buffers.size()[1] != net.buffers().total() {
            bail!(
                "buffers have shape {:?}, expected [_, {}]",
                buffers.size(),
                net.buffers().total()
            );
        }
        let residual_sigma = stored.take_f64("residual_sigma")?;
        let sidecar = stored.sidecar;
        let info = sidecar.training.context("model sidecar lacks 'training'")?;
        Ok(Box::new(NeuralModel::assemble(
            spec,
            system,
            d,
            params,
            buffers,
            features,
            targets,
            residual_sigma,
            info,
        )?))
    }
}

pub(crate) struct NeuralModel {
    pub spec: ModelSpec,
    /// Resolved once, when the model is fitted or loaded.
    pub system: &'static dyn System,
    pub observation_dim: usize,
    pub net: Net,
    /// [U, P]: this model's units (d_y nets, or the ensemble members).
    pub params: Tensor,
    pub buffers: Tensor,
    pub features: Standardizer,
    pub targets: Standardizer,
    /// DARNN: residual standard deviation per dimension, in standardised units.
    pub residual_sigma: Vec<f64>,
    pub info: TrainingInfo,
    /// Per-entry views of `params`/`buffers`, for all units and for each unit alone, made
    /// once: planning calls the nets thousands of times.
    views: Views,
}

struct Views {
    params: Vec<Tensor>,
    buffers: Vec<Tensor>,
    /// All units, with eval-mode batch norm folded into the linear layers before it.
    folded_params: Vec<Tensor>,
    /// Per unit, with eval-mode batch norm folded into the linear layers before it.
    folded_unit_params: Vec<Vec<Tensor>>,
    unit_buffers: Vec<Vec<Tensor>>,
}

impl Views {
    fn new(net: &Net, params: &Tensor, buffers: &Tensor) -> Self {
        let p = net.params().views(params);
        let b = net.buffers().views(buffers);
        let units = params.size()[0];
        let narrow = |v: &[Tensor], u: i64| v.iter().map(|t| t.narrow(0, u, 1)).collect::<Vec<_>>();
        let folded = tch::no_grad(|| net.fold_batch_norm(&p, &b));
        Views {
            folded_unit_params: (0..units).map(|u| narrow(&folded, u)).collect(),
            unit_buffers: (0..units).map(|u| narrow(&b, u)).collect(),
            folded_params: folded,
            params: p,
            buffers: b,
        }
    }
}

/// Rows from which a product's row comes out the same whatever the number of rows (see
/// [`NeuralModel::sample_member_per_row`]).
const SAME_ROWS_FROM: usize = 4;

fn to_tensor(rows: &[f32], width: usize) -> Tensor {
    Tensor::from_slice(rows).view([1, (rows.len() / width) as i64, width as i64])
}

fn f32s(t: &Tensor) -> Result<Vec<f32>> {
    Ok(Vec::<f32>::try_from(t.contiguous().view([-1]))?)
}

fn softmax_rows(values: &mut [f32], width: usize) {
    for row in values.chunks_mut(width) {
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for v in row.iter_mut() {
            *v = (*v - max).exp();
            sum += *v;
        }
        for v in row.iter_mut() {
            *v /= sum;
        }
    }
}

/// Index of the component that the uniform `u` falls in (weights summing to ~1).
fn categorical(weights: &[f32], u: f32) -> usize {
    let mut acc = 0.0;
    for (k, w) in weights.iter().enumerate() {
        acc += w;
        if u < acc {
            return k;
        }
    }
    weights.len() - 1
}

/// Index of the largest value (the first of ties).
fn argmax(values: &[f32]) -> usize {
    values
        .iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (k, &v)| {
            if v > best.1 {
                (k, v)
            } else {
                best
            }
        })
        .0
}

fn to_f64(t: &Tensor) -> Result<Vec<f64>> {
    Ok(Vec::<f64>::try_from(
        t.to_kind(Kind::Double).contiguous().view([-1]),
    )?)
}

/// Fits one model per data set, all in one batched training run. `seeds[k]` seeds data set
/// k's split, bootstrap, initialisation and minibatches, so a data set trained alone with the
/// same seed gives the same model.
pub(crate) fn fit_many(
    spec: &ModelSpec,
    datasets: &[Transitions],
    seeds: &[u64],
    options: &TrainOptions,
    progress: &mut dyn FnMut(EpochProgress<'_>),
) -> Result<Vec<NeuralModel>> {
    let family = spec.config.family();
    let cfg = spec.config.mdn()?;
    if datasets.is_empty() || datasets.len() != seeds.len() {
        bail!("fit_many needs one seed per data set");
    }
    let system = datasets[0].system;
    let d = datasets[0].observation_dim;
    let net = net_for(family, system, d, &cfg)?;
    let members = cfg.members;
    let started = Instant::now();

    let mut groups = Vec::new();
    let mut prepared = Vec::new();
    for (data, &seed) in datasets.iter().zip(seeds) {
        let sp = Split::new(
            data,
            cfg.trainer.val_fraction,
            options.split,
            seed,
            cfg.trainer.standardize,
        )?;
        let xv = sp.inputs(&sp.val);
        let yv = sp.targets.apply(&sp.val.next);
        let Split {
            train,
            features,
            targets,
            sizes,
            mut rng,
            ..
        } = sp;
        for m in 0..members {
            let rows: Vec<usize> = if members > 1 {
                (0..train.len())
                    .map(|_| rng.random_range(0..train.len()))
                    .collect()
            } else {
                (0..train.len()).collect()
            };
            let boot = train.select(&rows);
            groups.push(GroupData {
                x_train: features.apply(&data::features(
                    system.spec(),
                    &boot.observations,
                    &boot.actions,
                    d,
                )),
                y_train: targets.apply(&boot.next),
                x_val: xv.clone(),
                y_val: yv.clone(),
                seed: crate::seeds::derive_seed(seed, m as u64),
            });
        }
        prepared.push((features, targets, train, sizes));
    }
    let trained = engine::train(&net, &groups, &cfg.trainer, options, progress)?;
    let seconds = started.elapsed().as_secs_f64() / datasets.len() as f64;
    let units_per_model = (net_units(&net) * members) as i64;

    let mut models = Vec::new();
    for (k, (features, targets, train, sizes)) in prepared.into_iter().enumerate() {
        let range = k as i64 * units_per_model..(k as i64 + 1) * units_per_model;
        let info = TrainingInfo::of_units(
            &trained,
            range.start as usize..range.end as usize,
            &sizes,
            seconds,
        );
        let mut model = NeuralModel::assemble(
            spec.clone(),
            system,
            d,
            trained
                .params
                .narrow(0, range.start, units_per_model)
                .copy(),
            trained
                .buffers
                .narrow(0, range.start, units_per_model)
                .copy(),
            features,
            targets,
            vec![],
            info,
        )?;
        if net.kind == NetKind::Regression {
            model.residual_sigma = model.training_residual_sigma(&train)?;
        }
        models.push(model);
    }
    Ok(models)
}

fn net_units(net: &Net) -> usize {
    if net.autoregressive() {
        net.target_dim
    } else {
        1
    }
}

impl NeuralModel {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        spec: ModelSpec,
        system: &'static dyn System,
        observation_dim: usize,
        params: Tensor,
        buffers: Tensor,
        features: Standardizer,
        targets: Standardizer,
        residual_sigma: Vec<f64>,
        info: TrainingInfo,
    ) -> Result<Self> {
        let net = net_for(
            spec.config.family(),
            system,
            observation_dim,
            &spec.config.mdn()?,
        )?;
        let views = Views::new(&net, &params, &buffers);
        Ok(NeuralModel {
            spec,
            system,
            observation_dim,
            net,
            params,
            buffers,
            features,
            targets,
            residual_sigma,
            info,
            views,
        })
    }

    fn members(&self) -> i64 {
        self.params.size()[0] / net_units(&self.net) as i64
    }

    /// Standardised feature rows (n × fdim) of (observation, action) rows.
    fn standardized_features(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f32>> {
        let d = self.observation_dim;
        let spec = self.system.spec();
        data::batch_rows(spec, observations, actions, d)?;
        Ok(self
            .features
            .apply(&data::features(spec, observations, actions, d)))
    }

    /// Standardised features [1, n, fdim] of (observation, action) rows.
    fn feature_tensor(&self, observations: &[f64], actions: &[f64]) -> Result<Tensor> {
        Ok(to_tensor(
            &self.standardized_features(observations, actions)?,
            self.net.feature_dim,
        ))
    }

    fn destandardize(&self, v: &[f32]) -> Result<Vec<f64>> {
        let d = self.observation_dim;
        Ok(v.iter()
            .enumerate()
            .map(|(i, &z)| f64::from(z) * self.targets.std[i % d] + self.targets.mean[i % d])
            .collect())
    }

    /// RMS teacher-forced residual of each DARNN unit on its training data (standardised).
    fn training_residual_sigma(&self, train: &Transitions) -> Result<Vec<f64>> {
        let x = self.feature_tensor(&train.observations, &train.actions)?;
        let y = to_tensor(&self.targets.apply(&train.next), self.observation_dim);
        let (means, _) = tch::no_grad(|| self.teacher_forced_heads(&x, &y));
        match means {
            Heads::Mean(m) => {
                let r = (m.squeeze_dim(2) - y.squeeze_dim(0).transpose(0, 1))
                    .square()
                    .mean_dim(1i64, false, Kind::Double)
                    .sqrt();
                Ok(to_f64(&r)?.into_iter().map(|s| s.max(1e-6)).collect())
            }
            _ => unreachable!("regression heads"),
        }
    }

    /// Heads of all units given the true targets (teacher forcing): x [1, n, fdim], y [1, n, d];
    /// with class heads, the units' raw class-head outputs too.
    fn teacher_forced_heads(&self, x: &Tensor, y: &Tensor) -> (Heads, Option<Tensor>) {
        if self.net.autoregressive() {
            let full = Tensor::cat(&[x, y], 2);
            self.net.forward_with_classes(
                &self.views.params,
                &self.views.buffers,
                &self.net.unit_inputs(&full),
                Pass::Eval,
            )
        } else {
            let m = self.members();
            self.net.forward_with_classes(
                &self.views.params,
                &self.views.buffers,
                &x.expand([m, -1, -1], false),
                Pass::Eval,
            )
        }
    }

    /// Mixture over all members × components: (log w [n, C], μ [n, C, d], log σ [n, C, d]).
    fn joint_mixture(&self, heads: Heads) -> (Tensor, Tensor, Tensor) {
        let Heads::Joint {
            logits,
            mu,
            log_sigma,
        } = heads
        else {
            unreachable!("joint heads")
        };
        let log_w = logits.log_softmax(-1, Kind::Float);
        let (m, n, c, d) = (mu.size()[0], mu.size()[1], mu.size()[2], mu.size()[3]);
        let log_w = (log_w - (m as f64).ln())
            .permute([1, 0, 2])
            .reshape([n, m * c]);
        let mu = mu.permute([1, 0, 2, 3]).reshape([n, m * c, d]);
        let log_sigma = log_sigma.permute([1, 0, 2, 3]).reshape([n, m * c, d]);
        (log_w, mu, log_sigma)
    }

    /// Next observations (standardised) of a one-net or ensemble mixture (DMDN, PETS) from
    /// standardised features: a draw from the mixture over every member's components, or
    /// without a generator its mean. Every member is evaluated on every row.
    fn joint_next_std(&self, x: &[f32], mut rng: Option<&mut ChaCha8Rng>) -> Result<Vec<f32>> {
        let d = self.observation_dim;
        let fdim = self.net.feature_dim;
        let n = x.len() / fdim;
        let m = self.members();
        let _guard = tch::no_grad_guard();
        let heads = self.net.forward(
            &self.views.folded_params,
            &self.views.buffers,
            &to_tensor(x, fdim).expand([m, -1, -1], false),
            Pass::Folded,
        );
        let (log_w, mu, log_sigma) = self.joint_mixture(heads);
        let c = mu.size()[1] as usize;
        let (w, mu, ls) = (
            f32s(&log_w.softmax(-1, Kind::Float))?,
            f32s(&mu)?,
            f32s(&log_sigma)?,
        );
        let mut y = vec![0f32; n * d];
        for i in 0..n {
            let row = &w[i * c..(i + 1) * c];
            if let Some(rng) = rng.as_deref_mut() {
                let k = categorical(row, rng.random::<f32>());
                for j in 0..d {
                    let at = (i * c + k) * d + j;
                    y[i * d + j] = mu[at] + ls[at].exp() * normal(rng);
                }
            } else {
                for j in 0..d {
                    y[i * d + j] = (0..c).map(|k| row[k] * mu[(i * c + k) * d + j]).sum();
                }
            }
        }
        Ok(y)
    }

    /// A draw from an ensemble of single-Gaussian members (PETS), each row from one member:
    /// the rows' members are drawn first and each member's net runs only on its own rows
    /// (one batched call, rows grouped by member and padded to the largest group; the drawn
    /// member alone when all rows drew the same one), so n rows cost about n member
    /// evaluations instead of n × members. The generator is read in the order
    /// of [`Self::joint_next_std`] (a member, then d normals, row by row) and the members'
    /// weights are its exact 1/m, so the draws are the same; the tests hold the two paths
    /// equal bit for bit.
    fn sample_member_per_row(&self, x: &[f32], rng: &mut ChaCha8Rng) -> Result<Vec<f32>> {
        let d = self.observation_dim;
        let fdim = self.net.feature_dim;
        let n = x.len() / fdim;
        let m = self.members() as usize;
        if n == 0 {
            return Ok(Vec::new());
        }
        // The all-members path's weights: the softmax of m equal log-weights, 1/m exactly.
        let weights = vec![1.0 / m as f32; m];
        let mut member = Vec::with_capacity(n);
        let mut noise = Vec::with_capacity(n * d);
        for _ in 0..n {
            member.push(categorical(&weights, rng.random::<f32>()));
            noise.extend((0..d).map(|_| normal(rng)));
        }
        let mut group_size = vec![0usize; m];
        for &e in &member {
            group_size[e] += 1;
        }
        let _guard = tch::no_grad_guard();
        let run = |params: &[Tensor],
                   buffers: &[Tensor],
                   units: usize,
                   rows: usize,
                   input: &[f32]|
         -> Result<(Vec<f32>, Vec<f32>)> {
            let input = Tensor::from_slice(input).view([units as i64, rows as i64, fdim as i64]);
            match self.net.forward(params, buffers, &input, Pass::Folded) {
                // [units, rows, 1, d], row-major.
                Heads::Joint { mu, log_sigma, .. } => Ok((f32s(&mu)?, f32s(&log_sigma)?)),
                _ => unreachable!("joint heads"),
            }
        };
        let (mu, ls) = if group_size[member[0]] == n {
            // Every row drew the same member (one row, or a few that drew alike): only its
            // weights are read, which is most of what a step of a few rows costs. Its rows
            // are all rows, in order, as many as the all-members path's products had.
            let e = member[0];
            run(
                &self.views.folded_unit_params[e],
                &self.views.unit_buffers[e],
                1,
                n,
                x,
            )?
        } else {
            // One batched call of all members, each on its rows padded to the largest group.
            // Measured against one call per drawn member, at 16 to 256 rows: as fast or
            // faster (the padding costs less than the extra calls). Every group keeps at
            // least `SAME_ROWS_FROM` rows where the all-members path's products have that
            // many: libtorch's CPU products compute a row of a product of fewer rows in
            // another order (the last bits differ; measured: 1–3 rows against 4 and more),
            // so the padding keeps both paths on the same kernel.
            let g = group_size
                .iter()
                .copied()
                .max()
                .unwrap_or(0)
                .max(n.min(SAME_ROWS_FROM));
            let mut filled = vec![0usize; m];
            let slot: Vec<usize> = member
                .iter()
                .map(|&e| {
                    filled[e] += 1;
                    e * g + filled[e] - 1
                })
                .collect();
            let mut grouped = vec![0f32; m * g * fdim];
            for (i, &at) in slot.iter().enumerate() {
                grouped[at * fdim..(at + 1) * fdim].copy_from_slice(&x[i * fdim..(i + 1) * fdim]);
            }
            let (mu_g, ls_g) = run(
                &self.views.folded_params,
                &self.views.buffers,
                m,
                g,
                &grouped,
            )?;
            let in_row_order = |v: &[f32]| -> Vec<f32> {
                slot.iter()
                    .flat_map(|&at| v[at * d..(at + 1) * d].iter().copied())
                    .collect()
            };
            (in_row_order(&mu_g), in_row_order(&ls_g))
        };
        let mut y = vec![0f32; n * d];
        for (k, value) in y.iter_mut().enumerate() {
            *value = mu[k] + ls[k].exp() * noise[k];
        }
        Ok(y)
    }

    /// Autoregressive next observations (standardised, n × d row-major): dimension j's unit
    /// sees the features and the already drawn y^1..y^{j−1}. With a generator, each y^j is
    /// drawn from the predictive mixtures; without, it is the mixture's mean.
    fn next_std(
        &self,
        observations: &[f64],
        actions: &[f64],
        mut rng: Option<&mut ChaCha8Rng>,
    ) -> Result<Vec<f32>> {
        let d = self.observation_dim;
        let n = observations.len() / d;
        let fdim = self.net.feature_dim;
        let x = self.standardized_features(observations, actions)?;
        let _guard = tch::no_grad_guard();
        if !self.net.autoregressive() {
            return match rng {
                Some(rng) if self.members() > 1 && self.net.components == 1 => {
                    self.sample_member_per_row(&x, rng)
                }
                rng => self.joint_next_std(&x, rng),
            };
        }
        let width = fdim + d;
        let mut full = vec![0f32; n * width];
        for i in 0..n {
            full[i * width..i * width + fdim].copy_from_slice(&x[i * fdim..(i + 1) * fdim]);
        }
        for j in 0..d {
            let input = Tensor::from_slice(&full).view([1, n as i64, width as i64]);
            let (heads, classes) = self.net.forward_with_classes(
                &self.views.folded_unit_params[j],
                &self.views.unit_buffers[j],
                &input,
                Pass::Folded,
            );
            let n_classes = self.net.classes[j] as usize;
            if let (Some(raw), true) = (classes, n_classes > 0) {
                // A discrete dimension: a draw from its class probabilities, or (no
                // generator: a deterministic step) its most probable class, so that a
                // rollout's state keeps a valid class code.
                let width_c = self.net.class_logits;
                let p = f32s(&self.net.class_log_probs(&raw, Some(j)).exp())?;
                for i in 0..n {
                    let row = &p[i * width_c..i * width_c + n_classes];
                    let class = match rng.as_deref_mut() {
                        Some(rng) => categorical(row, rng.random::<f32>()),
                        None => argmax(row),
                    };
                    full[i * width + fdim + j] = class as f32;
                }
                continue;
            }
            match heads {
                Heads::Mean(m) => {
                    let m = f32s(&m)?;
                    let sigma = self.residual_sigma[j] as f32;
                    for i in 0..n {
                        let z = rng.as_deref_mut().map_or(0.0, normal);
                        full[i * width + fdim + j] = m[i] + sigma * z;
                    }
                }
                Heads::Dim {
                    logits,
                    mu,
                    log_sigma,
                } => {
                    let c = mu.size()[2] as usize;
                    let (mut w, mu, ls) = (f32s(&logits)?, f32s(&mu)?, f32s(&log_sigma)?);
                    // Softmax here: libtorch's kernel over a last axis of 10 is slower than
                    // the sampling itself.
                    softmax_rows(&mut w, c);
                    for i in 0..n {
                        let row = &w[i * c..(i + 1) * c];
                        full[i * width + fdim + j] = if let Some(rng) = rng.as_deref_mut() {
                            let k = categorical(row, rng.random::<f32>());
                            mu[i * c + k] + ls[i * c + k].exp() * normal(rng)
                        } else {
                            (0..c).map(|k| row[k] * mu[i * c + k]).sum()
                        };
                    }
                }
                Heads::Joint { .. } => unreachable!("joint heads are not autoregressive"),
            }
        }
        Ok((0..n)
            .flat_map(|i| full[i * width + fdim..(i + 1) * width].to_vec())
            .collect())
    }

    /// Teacher-forced per-dimension predictive mixtures (also behind the `_det` means).
    fn columns(&self, data: &Transitions) -> Result<Vec<MixtureColumn>> {
        let d = self.observation_dim;
        let x = self.feature_tensor(&data.observations, &data.actions)?;
        let y = to_tensor(&self.targets.apply(&data.next), d);
        let (heads, classes) = tch::no_grad(|| self.teacher_forced_heads(&x, &y));
        let n = data.len();
        let mut columns = Vec::with_capacity(d);
        // Discrete dimensions' categorical columns, from the class heads; the rest below.
        let class_columns: Vec<Option<MixtureColumn>> = match &classes {
            Some(raw) => {
                let p = tch::no_grad(|| self.net.class_log_probs(raw, None).exp());
                (0..d)
                    .map(|j| {
                        let k = self.net.classes[j] as i64;
                        (k > 0)
                            .then(|| {
                                to_f64(&p.get(j as i64).narrow(1, 0, k))
                                    .map(|probs| MixtureColumn::categorical(probs, k as usize))
                            })
                            .transpose()
                    })
                    .collect::<Result<_>>()?
            }
            None => vec![None; d],
        };
        match heads {
            Heads::Mean(m) => {
                for j in 0..d {
                    let s = self.targets.std[j];
                    let means = to_f64(&m.get(j as i64))?
                        .into_iter()
                        .map(|z| z * s + self.targets.mean[j])
                        .collect();
                    columns.push(MixtureColumn::gaussian(
                        means,
                        vec![self.residual_sigma[j] * s; n],
                    ));
                }
            }
            Heads::Dim {
                logits,
                mu,
                log_sigma,
            } => {
                let k = mu.size()[2] as usize;
                let weights = logits.softmax(-1, Kind::Float);
                for j in 0..d {
                    let (s, m) = (self.targets.std[j], self.targets.mean[j]);
                    columns.push(MixtureColumn {
                        k,
                        weights: to_f64(&weights.get(j as i64))?,
                        means: to_f64(&mu.get(j as i64))?
                            .into_iter()
                            .map(|z| z * s + m)
                            .collect(),
                        sigmas: to_f64(&log_sigma.get(j as i64).exp())?
                            .into_iter()
                            .map(|z| z * s)
                            .collect(),
                        discrete: false,
                    });
                }
            }
            joint @ Heads::Joint { .. } => {
                let (log_w, mu, log_sigma) = tch::no_grad(|| self.joint_mixture(joint));
                let k = mu.size()[1] as usize;
                // Teacher forcing: dimension j's weights are the components' posterior given
                // the true y^1..y^{j−1}, so the per-dimension densities chain to the joint.
                let yv = y.view([n as i64, 1, d as i64]);
                let z = (&yv - &mu) * (-&log_sigma).exp();
                let log_n =
                    z.square() * -0.5 - &log_sigma - 0.5 * (2.0 * std::f64::consts::PI).ln();
                let mut log_post = log_w.shallow_clone();
                for j in 0..d {
                    let (s, m) = (self.targets.std[j], self.targets.mean[j]);
                    let w = log_post.log_softmax(-1, Kind::Float).exp();
                    columns.push(MixtureColumn {
                        k,
                        weights: to_f64(&w)?,
                        means: to_f64(&mu.select(2, j as i64))?
                            .into_iter()
                            .map(|z| z * s + m)
                            .collect(),
                        sigmas: to_f64(&log_sigma.select(2, j as i64).exp())?
                            .into_iter()
                            .map(|z| z * s)
                            .collect(),
                        discrete: false,
                    });
                    log_post = log_post + log_n.select(2, j as i64);
                }
            }
        }
        for (j, c) in class_columns.into_iter().enumerate() {
            if let Some(c) = c {
                columns[j] = c;
            }
        }
        Ok(columns)
    }
}

impl Dynamics for NeuralModel {
    fn observation_dim(&self) -> usize {
        self.observation_dim
    }
    fn is_deterministic(&self) -> bool {
        self.spec.config.deterministic
    }
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        let y = self.next_std(observations, actions, None)?;
        self.destandardize(&y)
    }
    fn sample(
        &self,
        observations: &[f64],
        actions: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        let rng = (!self.spec.config.deterministic).then_some(rng);
        let y = self.next_std(observations, actions, rng)?;
        self.destandardize(&y)
    }
}

impl DensityModel for NeuralModel {
    fn density(&self) -> Density {
        if self.spec.config.deterministic {
            Density::None
        } else {
            Density::Exact
        }
    }
    fn predictive(&self, data: &Transitions) -> Result<Predictive> {
        if self.spec.config.deterministic {
            return Ok(Predictive::None);
        }
        self.columns(data).map(Predictive::Exact)
    }
    fn teacher_forced_mean(&self, data: &Transitions) -> Result<Vec<f64>> {
        Ok(interleave_means(&self.columns(data)?))
    }
}

impl Persist for NeuralModel {
    fn save(&self, path: &Path) -> Result<()> {
        let meta = Sidecar::trained(
            &self.spec,
            self.system.name(),
            self.observation_dim,
            &self.info,
        );
        let mut tensors =
            store::net_tensors(&self.params, &self.buffers, &self.features, &self.targets);
        tensors.push(store::f64_tensor("residual_sigma", &self.residual_sigma));
        store::write(path, &tensors, meta).with_context(|| path.display().to_string())
    }
}

impl SystemModel for NeuralModel {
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

// SAFETY: after `assemble`, a NeuralModel only reads its tensors (forward passes under
// no_grad, no in-place operations), and libtorch's reference counts are atomic; concurrent
// readers through `&NeuralModel` are therefore sound.
unsafe impl Sync for NeuralModel {}

#[cfg(test)]
mod tests;
