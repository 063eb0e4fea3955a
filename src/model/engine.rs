//! The batched training engine: many small nets of one architecture trained as one.
//!
//! Small MLPs are bound by per-operation overhead, not FLOPs, so the d_y autoregressive nets
//! of a model, the members of an ensemble and the models of K cross-validation folds are
//! stacked along a leading "unit" axis and run with one batched matmul per layer. Each unit
//! keeps its own learning rate, plateau schedule, best-validation weights and retry budget,
//! so the result equals training every net alone. All parameters of all units live in one
//! flat `[units, P]` tensor, which makes the optimiser a handful of operations per step.

use std::rc::Rc;

use anyhow::{bail, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use super::settings::{KeepWeights, PlateauRule, TrainerConfig};

/// Named slices of a per-unit flat vector.
#[derive(Debug, Clone, Default)]
pub(crate) struct Layout {
    entries: Vec<(String, Vec<i64>, i64)>,
    total: i64,
}

impl Layout {
    /// Adds an entry of per-unit `shape`; returns its index.
    pub(crate) fn add(&mut self, name: &str, shape: &[i64]) -> usize {
        self.entries
            .push((name.to_string(), shape.to_vec(), self.total));
        self.total += shape.iter().product::<i64>();
        self.entries.len() - 1
    }
    pub(crate) fn total(&self) -> i64 {
        self.total
    }
    pub(crate) fn len(&self) -> usize {
        self.entries.len()
    }
    pub(crate) fn shape(&self, i: usize) -> &[i64] {
        &self.entries[i].1
    }
    pub(crate) fn name(&self, i: usize) -> &str {
        &self.entries[i].0
    }
    /// Every entry of `flat` ([U, total]) as [U, shape…] views sharing its storage.
    pub(crate) fn views(&self, flat: &Tensor) -> Vec<Tensor> {
        (0..self.len()).map(|i| self.view(flat, i)).collect()
    }

    pub(crate) fn index(&self, name: &str) -> usize {
        self.entries
            .iter()
            .position(|e| e.0 == name)
            .expect("known layout entry")
    }

    /// Entry `i` of every unit of `flat` ([U, total]) as a [U, shape…] view (no copy).
    pub(crate) fn view(&self, flat: &Tensor, i: usize) -> Tensor {
        let (_, shape, offset) = &self.entries[i];
        let size: i64 = shape.iter().product();
        let units = flat.size()[0];
        let mut full = vec![units];
        full.extend_from_slice(shape);
        flat.narrow(1, *offset, size).view(full.as_slice())
    }
}

/// A stackable architecture: `units_per_group` nets per data set (group).
pub(crate) trait Arch {
    fn units_per_group(&self) -> usize;
    /// L2 weight decay added to each gradient, as torch.optim.Adam's `weight_decay` (a key of
    /// RealNVP only).
    fn weight_decay(&self) -> f64 {
        0.0
    }
    fn params(&self) -> &Layout;
    fn buffers(&self) -> &Layout;
    fn input_dim(&self) -> usize;
    fn target_dim(&self) -> usize;
    /// Initial parameters of one unit (deterministic in `rng`), `params().total()` values.
    fn init_unit(&self, unit_in_group: usize, rng: &mut ChaCha8Rng) -> Vec<f32>;
    /// Seeds any randomness inside the forward pass (dropout).
    fn seed(&self, _seed: u64) {}
    /// Seeds in-forward randomness from every group's seed; architectures whose noise must
    /// not depend on the other groups of a batch (VAE) override this.
    fn seed_groups(&self, seeds: &[u64]) {
        self.seed(crate::seeds::derive_seed(seeds[0], 0xd0d0));
    }
    /// Initial buffers (e.g. batch-norm running statistics) of one unit.
    fn init_buffers_unit(&self) -> Vec<f32>;
    /// A hand-written training step for this architecture, if it has one: the same per-unit
    /// losses as [`Arch::losses`] in training mode and the gradient of their sum per
    /// parameter entry, without autograd.
    fn fused_step(
        &self,
        _params: &[Tensor],
        _buffers: &[Tensor],
        _x: &Tensor,
        _y: &Tensor,
    ) -> Option<(Tensor, Vec<Tensor>)> {
        None
    }
    /// Mean loss of every unit ([U]) on group inputs x [G, B, in] and targets y [G, B, out];
    /// `weight` [G, B] masks padded rows. In training mode it may update `buffers` in place.
    fn losses(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        y: &Tensor,
        weight: Option<&Tensor>,
        train: bool,
    ) -> Tensor;
}

/// Per-unit mean of per-row losses [U, B]; `weight` [U, B] masks padded rows.
pub(crate) fn mean_rows(rows: Tensor, weight: Option<&Tensor>) -> Tensor {
    match weight {
        None => rows.mean_dim(1i64, false, Kind::Float),
        Some(w) => {
            (rows * w).sum_dim_intlist(1i64, false, Kind::Float)
                / w.sum_dim_intlist(1i64, false, Kind::Float).clamp_min(1.0)
        }
    }
}

/// One group's data, already standardised: row-major f32 matrices.
pub(crate) struct GroupData {
    pub x_train: Vec<f32>,
    pub y_train: Vec<f32>,
    pub x_val: Vec<f32>,
    pub y_val: Vec<f32>,
    /// Seeds the group's initialisation and minibatch order (same key → same run).
    pub seed: u64,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct EpochRecord {
    pub epoch: usize,
    /// Mean training loss per unit over the epoch's minibatches.
    pub train_loss: Vec<f64>,
    /// Validation loss per unit (the training loss when there is no validation split).
    pub val_loss: Vec<f64>,
    pub lr: Vec<f64>,
}

pub struct Trained {
    /// The kept parameters, [U, P]: each unit's best-validation epoch's, or the last
    /// epoch's with `keep_weights = "last_epoch"`.
    pub params: Tensor,
    pub buffers: Tensor,
    pub history: Vec<EpochRecord>,
    /// Re-initialisations per unit after a NaN/inf loss.
    pub retries: Vec<usize>,
    /// The validation loss of the kept parameters, per unit.
    pub best_val_loss: Vec<f64>,
    /// Where the run trained (the weights above are on the CPU).
    pub device: tch::Device,
}

/// ReduceLROnPlateau (mode min, relative threshold 1e-4, the improvement test chosen by
/// `plateau_rule`) for one unit.
#[derive(Debug, Clone)]
struct Plateau {
    best: f64,
    bad_epochs: usize,
    cooldown_left: usize,
}

impl Plateau {
    fn new() -> Self {
        Plateau {
            best: f64::INFINITY,
            bad_epochs: 0,
            cooldown_left: 0,
        }
    }
    /// Returns the new learning rate after observing `loss`.
    fn step(&mut self, loss: f64, lr: f64, cfg: &TrainerConfig) -> f64 {
        let threshold = match cfg.plateau_rule {
            PlateauRule::SignAware => self.best * (1.0 - 1e-4 * self.best.signum()),
            PlateauRule::Torch => self.best * (1.0 - 1e-4),
        };
        if loss < threshold || self.best == f64::INFINITY {
            self.best = loss;
            self.bad_epochs = 0;
        } else {
            self.bad_epochs += 1;
        }
        if self.cooldown_left > 0 {
            self.cooldown_left -= 1;
            self.bad_epochs = 0;
        }
        if self.bad_epochs > cfg.plateau_patience {
            self.cooldown_left = cfg.plateau_cooldown;
            self.bad_epochs = 0;
            return (lr * cfg.plateau_factor).max(cfg.min_lr);
        }
        lr
    }
}

/// Adam (with AMSGrad unless `amsgrad` is off) on the flat [U, P] parameters, one learning
/// rate per unit.
///
/// On the CPU, one fused pass over the raw buffers: as separate tensor operations the update streams the
/// whole parameter set through memory a dozen times per step, which dominated small-net
/// training.
struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    v_max: Vec<f32>,
    steps: Vec<i32>,
    per_unit: usize,
    amsgrad: bool,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const ADAM_EPS: f64 = 1e-8;

impl Adam {
    fn new(like: &Tensor, amsgrad: bool) -> Self {
        let (units, per_unit) = (like.size()[0] as usize, like.size()[1] as usize);
        Adam {
            m: vec![0.0; units * per_unit],
            v: vec![0.0; units * per_unit],
            v_max: vec![0.0; units * per_unit],
            steps: vec![0; units],
            per_unit,
            amsgrad,
        }
    }

    /// `lr` is per unit; bias corrections use each unit's own step count (units restarted
    /// after a NaN start again from step 0). Same arithmetic as torch.optim.Adam(amsgrad).
    /// `grads[i]` is the [U, …] gradient of layout entry i; reading the entries in place
    /// spares concatenating them into a flat gradient.
    /// `weight_decay` adds `wd · p` to each gradient, like torch's Adam (not AdamW).
    fn step(
        &mut self,
        params: &mut Tensor,
        layout: &Layout,
        grads: &[Tensor],
        lr: &[f64],
        weight_decay: f32,
    ) {
        let len = self.m.len();
        assert!(params.is_contiguous() && params.kind() == Kind::Float && params.numel() == len);
        // SAFETY: `params` is a contiguous f32 CPU tensor of `len` elements (checked above)
        // and no autograd graph that could read it is alive during the update.
        let p = unsafe { std::slice::from_raw_parts_mut(params.data_ptr() as *mut f32, len) };
        let grads: Vec<Tensor> = grads.iter().map(Tensor::contiguous).collect();
        let grad_slices: Vec<&[f32]> = grads
            .iter()
            .map(|g| {
                assert_eq!(g.kind(), Kind::Float);
                // SAFETY: contiguous f32 tensor of numel() elements, alive for this call.
                unsafe { std::slice::from_raw_parts(g.data_ptr() as *const f32, g.numel()) }
            })
            .collect();
        let (b1, b2, eps) = (BETA1 as f32, BETA2 as f32, ADAM_EPS as f32);
        let amsgrad = self.amsgrad;
        for (u, steps) in self.steps.iter_mut().enumerate() {
            *steps += 1;
            let t = *steps;
            let step_size = (lr[u] / (1.0 - BETA1.powi(t))) as f32;
            let inv_sqrt_bc2 = (1.0 / (1.0 - BETA2.powi(t)).sqrt()) as f32;
            for (i, g) in grad_slices.iter().enumerate() {
                let size = (layout.entries[i].1.iter().product::<i64>()) as usize;
                let start = u * self.per_unit + layout.entries[i].2 as usize;
                let r = start..start + size;
                let rows = p[r.clone()]
                    .iter_mut()
                    .zip(&g[u * size..(u + 1) * size])
                    .zip(&mut self.m[r.clone()])
                    .zip(&mut self.v[r.clone()])
                    .zip(&mut self.v_max[r]);
                for ((((p, &g), m), v), v_max) in rows {
                    let g = g + weight_decay * *p;
                    *m = b1 * *m + (1.0 - b1) * g;
                    *v = b2 * *v + (1.0 - b2) * g * g;
                    let second = if amsgrad {
                        *v_max = v_max.max(*v);
                        *v_max
                    } else {
                        *v
                    };
                    *p -= step_size * *m / (second.sqrt() * inv_sqrt_bc2 + eps);
                }
            }
        }
    }

    fn reset_unit(&mut self, u: i64) {
        let r = u as usize * self.per_unit..(u as usize + 1) * self.per_unit;
        for buf in [&mut self.m, &mut self.v, &mut self.v_max] {
            buf[r.clone()].fill(0.0);
        }
        self.steps[u as usize] = 0;
    }
}

/// The same Adam as [`Adam`] in libtorch operations, for parameters on any device (a GPU's
/// memory cannot be walked from the host). The element-wise operations are those of the fused
/// loop in the same order, so on the CPU both give the same bits.
struct TensorAdam {
    m: Tensor,
    v: Tensor,
    v_max: Tensor,
    steps: Vec<i32>,
    amsgrad: bool,
}

impl TensorAdam {
    fn new(like: &Tensor, amsgrad: bool) -> Self {
        TensorAdam {
            m: like.zeros_like(),
            v: like.zeros_like(),
            v_max: like.zeros_like(),
            steps: vec![0; like.size()[0] as usize],
            amsgrad,
        }
    }

    fn step(&mut self, params: &mut Tensor, grads: &[Tensor], lr: &[f64], weight_decay: f32) {
        let units = params.size()[0];
        // Layout entries are laid out in order, so their gradients side by side are the flat
        // gradient.
        let flat: Vec<Tensor> = grads.iter().map(|g| g.reshape([units, -1])).collect();
        let g = Tensor::cat(&flat, 1);
        let mut step_size = Vec::with_capacity(units as usize);
        let mut inv_sqrt_bc2 = Vec::with_capacity(units as usize);
        for (u, steps) in self.steps.iter_mut().enumerate() {
            *steps += 1;
            let t = *steps;
            step_size.push((lr[u] / (1.0 - BETA1.powi(t))) as f32);
            inv_sqrt_bc2.push((1.0 / (1.0 - BETA2.powi(t)).sqrt()) as f32);
        }
        let device = params.device();
        let column = |v: &[f32]| Tensor::from_slice(v).view([units, 1]).to_device(device);
        let (step_size, inv_sqrt_bc2) = (column(&step_size), column(&inv_sqrt_bc2));
        let (b1, b2, eps) = (BETA1 as f32, BETA2 as f32, ADAM_EPS as f32);
        tch::no_grad(|| {
            // Added even when zero, as the fused loop does, so that both give the same bits.
            let g = g + &*params * f64::from(weight_decay);
            let m = &self.m * f64::from(b1) + &g * f64::from(1.0 - b1);
            let v = &self.v * f64::from(b2) + &g * f64::from(1.0 - b2) * &g;
            let second = if self.amsgrad {
                self.v_max = self.v_max.maximum(&v);
                &self.v_max
            } else {
                &v
            };
            // libtorch's f32 sqrt is not correctly rounded (it differs from the fused loop's in
            // ~1 of 5 values); the square root of the f32 in f64, rounded back, is.
            let root = second.to_kind(Kind::Double).sqrt().to_kind(Kind::Float);
            let update = &step_size * &m / (root * &inv_sqrt_bc2 + f64::from(eps));
            let _ = params
                .f_sub_(&update)
                .expect("in-place update of the flat parameters");
            self.m = m;
            self.v = v;
        });
    }

    fn reset_unit(&mut self, u: i64) {
        tch::no_grad(|| {
            for buf in [&mut self.m, &mut self.v, &mut self.v_max] {
                let _ = buf.narrow(0, u, 1).zero_();
            }
        });
        self.steps[u as usize] = 0;
    }
}

/// The optimiser of a run: the fused CPU loop, or libtorch operations (any device).
enum Optimiser {
    Fused(Adam),
    Tensors(TensorAdam),
}

impl Optimiser {
    fn reset_unit(&mut self, u: i64) {
        match self {
            Optimiser::Fused(a) => a.reset_unit(u),
            Optimiser::Tensors(a) => a.reset_unit(u),
        }
    }
}

fn stack_padded(rows: &[&[f32]], width: usize, n_max: usize) -> (Tensor, Tensor) {
    let g = rows.len();
    let mut data = vec![0f32; g * n_max * width];
    let mut weight = vec![0f32; g * n_max];
    for (i, r) in rows.iter().enumerate() {
        let n = r.len() / width;
        data[i * n_max * width..i * n_max * width + r.len()].copy_from_slice(r);
        weight[i * n_max..i * n_max + n].fill(1.0);
    }
    (
        Tensor::from_slice(&data).view([g as i64, n_max as i64, width as i64]),
        Tensor::from_slice(&weight).view([g as i64, n_max as i64]),
    )
}

/// Progress of one epoch, reported to the caller (progress bars).
pub struct EpochProgress<'a> {
    /// The epoch just finished, counted from 0.
    pub epoch: usize,
    /// The run's epoch budget (a run that stops at the learning-rate floor may end sooner).
    pub epochs: usize,
    /// The finished epoch's losses and learning rates per unit.
    pub record: &'a EpochRecord,
}

/// Initial parameters of every unit: group g's units draw from the group's seed, so a
/// group trained alone starts exactly as it does inside a batch.
fn init_params(arch: &dyn Arch, seeds: &[u64]) -> Tensor {
    let upg = arch.units_per_group();
    let p = arch.params().total();
    let mut all = Vec::with_capacity(seeds.len() * upg * p as usize);
    for &seed in seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1417_0000);
        for u in 0..upg {
            all.extend(arch.init_unit(u, &mut rng));
        }
    }
    Tensor::from_slice(&all).view([(seeds.len() * upg) as i64, p])
}

fn init_buffers(arch: &dyn Arch, units: usize) -> Tensor {
    let one = arch.init_buffers_unit();
    let q = one.len() as i64;
    let all: Vec<f32> = (0..units).flat_map(|_| one.iter().copied()).collect();
    if q == 0 {
        return Tensor::zeros([units as i64, 0], (Kind::Float, tch::Device::Cpu));
    }
    Tensor::from_slice(&all).view([units as i64, q])
}

/// Options of a training run that are not part of a model's configuration: how the numbers
/// are computed, where the weights start and how the rows are split.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Use the hand-written training steps where an architecture has them (the default);
    /// `false` runs autograd everywhere, so that the benchmark can show both.
    pub fused_steps: bool,
    /// Start from these weights instead of a fresh initialisation (the loop's warm start).
    pub initial: Option<Rc<InitialWeights>>,
    /// How the data set's rows are split into training and validation.
    pub split: SplitRule,
    /// Where the data, weights and optimiser state live while training (the process's
    /// `--device`); the trained weights come back to the CPU.
    pub device: tch::Device,
    /// Only libtorch operations, none of the hand-written CPU loops (training steps and
    /// optimiser): what runs on a GPU. Forced off the CPU; on the CPU it lets the tests check
    /// the device path against the fused one.
    pub libtorch_only: bool,
}

impl TrainOptions {
    /// Whether this run may use the hand-written loops over host memory.
    fn host_kernels(&self) -> bool {
        !self.libtorch_only && self.device == tch::Device::Cpu
    }
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            fused_steps: true,
            initial: None,
            split: SplitRule::Random,
            device: super::device::current(),
            libtorch_only: false,
        }
    }
}

/// The flat [U, P] parameters and [U, Q] buffers a training run starts from: a trained
/// model's, of the same configuration.
#[derive(Debug)]
pub struct InitialWeights {
    /// The flat parameters, [U, P]: one row per unit.
    pub params: Tensor,
    /// The flat non-trained buffers, [U, Q]: one row per unit (Q may be 0).
    pub buffers: Tensor,
}

/// Which rows of a data set validate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SplitRule {
    /// A fresh random share per fit (the paper's protocol).
    Random,
    /// Row i validates iff a hash of (key, i) falls in the validation share, so a row keeps
    /// its role as the data set grows. A warm-started fit needs this: with a fresh split,
    /// rows its starting weights were trained on would judge it, and the best-epoch choice
    /// would favour memorisation.
    Stable {
        /// Keys the hash, so that different keys split the rows differently (the loop
        /// passes its seed).
        key: u64,
    },
}

/// The training sets of all groups stacked and padded to one length, and the validation sets
/// likewise with a mask of their real rows.
struct Stacked {
    x_train: Tensor,
    y_train: Tensor,
    n_train: Vec<usize>,
    x_val: Tensor,
    y_val: Tensor,
    val_weight: Tensor,
    has_val: bool,
}

impl Stacked {
    fn new(arch: &dyn Arch, groups: &[GroupData]) -> Result<Self> {
        let (din, dout) = (arch.input_dim(), arch.target_dim());
        let n_train: Vec<usize> = groups.iter().map(|d| d.x_train.len() / din).collect();
        if n_train.contains(&0) {
            bail!("a training set is empty");
        }
        let n_max = *n_train.iter().max().expect("groups");
        let stack = |pick: fn(&GroupData) -> &[f32], width: usize, n: usize| {
            stack_padded(&groups.iter().map(pick).collect::<Vec<_>>(), width, n)
        };
        let (x_train, _) = stack(|d| &d.x_train, din, n_max);
        let (y_train, _) = stack(|d| &d.y_train, dout, n_max);
        let nv_max = groups
            .iter()
            .map(|d| d.x_val.len() / din)
            .max()
            .unwrap_or(0)
            .max(1);
        let (x_val, val_weight) = stack(|d| &d.x_val, din, nv_max);
        let (y_val, _) = stack(|d| &d.y_val, dout, nv_max);
        Ok(Stacked {
            x_train,
            y_train,
            n_train,
            x_val,
            y_val,
            val_weight,
            has_val: groups.iter().all(|d| !d.x_val.is_empty()),
        })
    }

    fn into_device(self, device: tch::Device) -> Self {
        if device == tch::Device::Cpu {
            return self;
        }
        Stacked {
            x_train: self.x_train.to_device(device),
            y_train: self.y_train.to_device(device),
            x_val: self.x_val.to_device(device),
            y_val: self.y_val.to_device(device),
            val_weight: self.val_weight.to_device(device),
            ..self
        }
    }

    fn n_max(&self) -> usize {
        *self.n_train.iter().max().expect("groups")
    }
}

/// The state of one batched training run: every unit's weights, optimiser, schedule and
/// best-so-far copy.
struct Run<'a> {
    arch: &'a dyn Arch,
    cfg: &'a TrainerConfig,
    options: TrainOptions,
    data: Stacked,
    seeds: Vec<u64>,
    units: usize,
    /// The flat tensors own the storage; the per-entry leaves are views of it, so autograd
    /// yields one gradient per entry (no scatter into a flat gradient) while the optimiser
    /// and the best-weights bookkeeping act on the flat tensor in a few operations.
    params: Tensor,
    buffers: Tensor,
    leaves: Vec<Tensor>,
    buffer_views: Vec<Tensor>,
    best_params: Tensor,
    best_buffers: Tensor,
    optimiser: Optimiser,
    lr: Vec<f64>,
    plateaus: Vec<Plateau>,
    best_val: Vec<f64>,
    /// Each unit's validation loss after the latest epoch.
    last_val: Vec<f64>,
    retries: Vec<usize>,
    /// Each group's minibatch order.
    rngs: Vec<ChaCha8Rng>,
}

impl<'a> Run<'a> {
    fn new(
        arch: &'a dyn Arch,
        groups: &[GroupData],
        cfg: &'a TrainerConfig,
        options: TrainOptions,
    ) -> Result<Self> {
        let device = options.device;
        let data = Stacked::new(arch, groups)?.into_device(device);
        let units = groups.len() * arch.units_per_group();
        let seeds: Vec<u64> = groups.iter().map(|d| d.seed).collect();
        let (params, buffers) = match &options.initial {
            None => (init_params(arch, &seeds), init_buffers(arch, units)),
            Some(w) => {
                let (p, b) = (arch.params().total(), arch.buffers().total());
                let want = [units as i64, p];
                if w.params.size() != want || w.buffers.size() != [units as i64, b] {
                    bail!(
                        "the starting weights have shape {:?}, this training run needs {want:?}: warm start needs a model of the same configuration",
                        w.params.size()
                    );
                }
                (
                    w.params.to_kind(Kind::Float).contiguous().copy(),
                    w.buffers.to_kind(Kind::Float).contiguous().copy(),
                )
            }
        };
        let (params, buffers) = (params.to_device(device), buffers.to_device(device));
        let optimiser = if options.host_kernels() {
            Optimiser::Fused(Adam::new(&params, cfg.amsgrad))
        } else {
            Optimiser::Tensors(TensorAdam::new(&params, cfg.amsgrad))
        };
        let leaves: Vec<Tensor> = arch
            .params()
            .views(&params)
            .into_iter()
            .map(|v| v.detach().set_requires_grad(true))
            .collect();
        let buffer_views = arch.buffers().views(&buffers);
        let rngs = seeds
            .iter()
            .map(|&s| ChaCha8Rng::seed_from_u64(s ^ 0xba7c_0000))
            .collect();
        arch.seed_groups(&seeds);
        Ok(Run {
            arch,
            cfg,
            options,
            best_params: params.copy(),
            best_buffers: buffers.copy(),
            optimiser,
            lr: vec![cfg.lr; units],
            plateaus: vec![Plateau::new(); units],
            best_val: vec![f64::INFINITY; units],
            last_val: vec![f64::INFINITY; units],
            retries: vec![0usize; units],
            data,
            seeds,
            units,
            params,
            buffers,
            leaves,
            buffer_views,
            rngs,
        })
    }

    /// One pass over every group's training set in minibatches; the mean training loss of
    /// each unit.
    fn epoch(&mut self) -> Result<Vec<f64>> {
        let arch = self.arch;
        let g = self.seeds.len();
        let (din, dout) = (arch.input_dim(), arch.target_dim());
        let n_max = self.data.n_max();
        let batch = self.cfg.batch.min(n_max);
        let steps = if self.cfg.drop_last {
            n_max / batch
        } else {
            n_max.div_ceil(batch)
        };
        // Every group walks its own permutation; shorter sets wrap around.
        let mut index = Vec::with_capacity(steps * g * batch);
        let perms: Vec<Vec<i64>> = self
            .rngs
            .iter_mut()
            .zip(&self.data.n_train)
            .map(|(rng, &n)| {
                let mut p: Vec<i64> = (0..n as i64).collect();
                p.shuffle(rng);
                p
            })
            .collect();
        for s in 0..steps {
            for (p, &n) in perms.iter().zip(&self.data.n_train) {
                index.extend((0..batch).map(|b| p[(s * batch + b) % n]));
            }
        }
        let device = self.options.device;
        let index = Tensor::from_slice(&index)
            .view([steps as i64, g as i64, batch as i64, 1])
            .to_device(device);
        let mut loss_sum = Tensor::zeros([self.units as i64], (Kind::Float, device));
        for s in 0..steps {
            let idx = index.get(s as i64);
            let xb = self.data.x_train.gather(
                1,
                &idx.expand([g as i64, batch as i64, din as i64], false),
                false,
            );
            let yb = self.data.y_train.gather(
                1,
                &idx.expand([g as i64, batch as i64, dout as i64], false),
                false,
            );
            let fused = if self.options.fused_steps && self.options.host_kernels() {
                arch.fused_step(&self.leaves, &self.buffer_views, &xb, &yb)
            } else {
                None
            };
            let (losses, grads) = fused.unwrap_or_else(|| {
                let losses = arch.losses(&self.leaves, &self.buffer_views, &xb, &yb, None, true);
                let grads =
                    Tensor::run_backward(&[losses.sum(Kind::Float)], &self.leaves, false, false);
                (losses, grads)
            });
            let weight_decay = self.arch.weight_decay() as f32;
            match &mut self.optimiser {
                Optimiser::Fused(adam) => adam.step(
                    &mut self.params,
                    arch.params(),
                    &grads,
                    &self.lr,
                    weight_decay,
                ),
                Optimiser::Tensors(adam) => {
                    adam.step(&mut self.params, &grads, &self.lr, weight_decay)
                }
            }
            loss_sum += losses.detach();
        }
        Ok(Vec::<f32>::try_from(loss_sum / steps as f64)?
            .into_iter()
            .map(f64::from)
            .collect())
    }

    /// Validation loss of each unit (its training loss when there is no validation split).
    fn validate(&self, train_loss: &[f64]) -> Result<Vec<f64>> {
        if !self.data.has_val {
            return Ok(train_loss.to_vec());
        }
        let v = tch::no_grad(|| {
            self.arch.losses(
                &self.leaves,
                &self.buffer_views,
                &self.data.x_val,
                &self.data.y_val,
                Some(&self.data.val_weight),
                false,
            )
        });
        Ok(Vec::<f32>::try_from(v)?
            .into_iter()
            .map(f64::from)
            .collect())
    }

    /// Restarts unit `u` from fresh weights after a NaN/inf loss, or fails once it has used
    /// its retries.
    fn restart_diverged(&mut self, u: usize) -> Result<()> {
        let upg = self.arch.units_per_group();
        self.retries[u] += 1;
        if self.retries[u] > self.cfg.retries {
            bail!(
                "training diverged: net {} of data set {} had a NaN/inf loss after {} re-initialisations (try a lower lr)",
                u % upg,
                u / upg,
                self.cfg.retries
            );
        }
        restart_unit(
            self.arch,
            &mut self.params,
            &mut self.buffers,
            &mut self.optimiser,
            u,
            upg,
            self.seeds[u / upg],
            self.retries[u],
        );
        self.lr[u] = self.cfg.lr;
        self.plateaus[u] = Plateau::new();
        Ok(())
    }

    /// Copies the weights of the units in `improved` into the best-so-far copy.
    fn keep_best(&mut self, improved: &[bool]) {
        if !improved.iter().any(|&b| b) {
            return;
        }
        let mask = Tensor::from_slice(
            &improved
                .iter()
                .map(|&b| b as i64 as f32)
                .collect::<Vec<_>>(),
        )
        .view([-1, 1])
        .gt(0.5)
        .to_device(self.options.device);
        tch::no_grad(|| {
            self.best_params = self.params.where_self(&mask, &self.best_params);
            if self.buffers.size()[1] > 0 {
                self.best_buffers = self.buffers.where_self(&mask, &self.best_buffers);
            }
        });
    }

    /// After an epoch: restart diverged units, note improvements, step each schedule, and
    /// keep the improved weights.
    fn conclude_epoch(&mut self, train_loss: &[f64], val_loss: &[f64]) -> Result<()> {
        let mut improved = vec![false; self.units];
        for u in 0..self.units {
            let (t, v) = (train_loss[u], val_loss[u]);
            self.last_val[u] = v;
            if !t.is_finite() || !v.is_finite() {
                self.restart_diverged(u)?;
                continue;
            }
            if v < self.best_val[u] {
                self.best_val[u] = v;
                improved[u] = true;
            }
            self.lr[u] = self.plateaus[u].step(v, self.lr[u], self.cfg);
        }
        self.keep_best(&improved);
        Ok(())
    }

    fn finish(self, history: Vec<EpochRecord>) -> Result<Trained> {
        let upg = self.arch.units_per_group();
        let last = self.cfg.keep_weights == KeepWeights::LastEpoch;
        let kept_val = if last { &self.last_val } else { &self.best_val };
        if let Some(u) = kept_val.iter().position(|v| !v.is_finite()) {
            bail!(
                "training failed: net {} of data set {} {}",
                u % upg,
                u / upg,
                if last {
                    "ended on a non-finite validation loss"
                } else {
                    "never reached a finite validation loss"
                }
            );
        }
        let (params, buffers, kept_val) = if last {
            (self.params, self.buffers, self.last_val)
        } else {
            (self.best_params, self.best_buffers, self.best_val)
        };
        Ok(Trained {
            params: params.to_device(tch::Device::Cpu),
            buffers: buffers.to_device(tch::Device::Cpu),
            history,
            retries: self.retries,
            best_val_loss: kept_val,
            device: self.options.device,
        })
    }
}

/// Trains every group's units together for `cfg.epochs` epochs (with `stop_at_floor`, until
/// every unit's learning rate is at the floor) and keeps, per unit, the parameters of its best
/// validation epoch.
pub(crate) fn train(
    arch: &dyn Arch,
    groups: &[GroupData],
    cfg: &TrainerConfig,
    options: &TrainOptions,
    progress: &mut dyn FnMut(EpochProgress<'_>),
) -> Result<Trained> {
    let mut run = Run::new(arch, groups, cfg, options.clone())?;
    let mut history = Vec::with_capacity(cfg.epochs);
    for epoch in 0..cfg.epochs {
        crate::interrupt::check()?;
        let train_loss = run.epoch()?;
        let val_loss = run.validate(&train_loss)?;
        run.conclude_epoch(&train_loss, &val_loss)?;
        let record = EpochRecord {
            epoch,
            train_loss,
            val_loss,
            lr: run.lr.clone(),
        };
        progress(EpochProgress {
            epoch,
            epochs: cfg.epochs,
            record: &record,
        });
        history.push(record);
        if cfg.stop_at_floor && run.lr.iter().all(|&lr| lr <= cfg.min_lr) {
            break;
        }
    }
    run.finish(history)
}

#[allow(clippy::too_many_arguments)]
fn restart_unit(
    arch: &dyn Arch,
    params: &mut Tensor,
    buffers: &mut Tensor,
    optimiser: &mut Optimiser,
    u: usize,
    upg: usize,
    group_seed: u64,
    attempt: usize,
) {
    let mut rng =
        ChaCha8Rng::seed_from_u64(group_seed ^ (0x5eed_0000 + attempt as u64 * 7919 + u as u64));
    let device = params.device();
    let fresh = Tensor::from_slice(&arch.init_unit(u % upg, &mut rng))
        .view([1, -1])
        .to_device(device);
    tch::no_grad(|| {
        params.narrow(0, u as i64, 1).copy_(&fresh);
        if buffers.size()[1] > 0 {
            let b = Tensor::from_slice(&arch.init_buffers_unit())
                .view([1, -1])
                .to_device(device);
            buffers.narrow(0, u as i64, 1).copy_(&b);
        }
    });
    optimiser.reset_unit(u as i64);
}

/// PyTorch's default Linear initialisation, U(−1/√fan_in, 1/√fan_in), for weights and biases.
pub(crate) fn uniform_fan_in(
    rng: &mut ChaCha8Rng,
    count: usize,
    fan_in: usize,
    out: &mut Vec<f32>,
) {
    use rand::Rng;
    let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
    out.extend((0..count).map(|_| rng.random_range(-bound..bound)));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> TrainerConfig {
        super::super::ModelSpec::parse("dmdn:1", &[])
            .unwrap()
            .config
            .mdn()
            .unwrap()
            .trainer
            .clone()
    }

    #[test]
    fn the_torch_rule_counts_a_slightly_worse_negative_loss_as_better() {
        let mut c = cfg();
        c.plateau_patience = 0;
        c.plateau_cooldown = 0;
        // Best −10; then −9.9995 is worse by 5e-4 but below −10·(1 − 1e-4) = −9.999.
        for (rule, cut) in [(PlateauRule::SignAware, true), (PlateauRule::Torch, false)] {
            c.plateau_rule = rule;
            let mut p = Plateau::new();
            assert_eq!(p.step(-10.0, 1.0, &c), 1.0);
            let lr = p.step(-9.9995, 1.0, &c);
            assert_eq!(lr < 1.0, cut, "{rule:?}");
        }
    }

    #[test]
    fn plateau_reduces_after_patience_then_cools_down() {
        let mut c = cfg();
        c.plateau_patience = 2;
        c.plateau_cooldown = 1;
        let mut p = Plateau::new();
        let mut lr = 1.0;
        let losses = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
        let mut lrs = vec![];
        for l in losses {
            lr = p.step(l, lr, &c);
            lrs.push(lr);
        }
        assert_eq!(lrs, vec![1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1]);
        assert_eq!(Plateau::new().step(5.0, 1e-7, &c), 1e-7);
    }

    /// torch.optim.Adam's update as its documentation writes it, in f64, for one parameter.
    fn adam_by_the_book(p0: f64, grads: &[f64], lr: f64, amsgrad: bool) -> f64 {
        let (mut p, mut m, mut v, mut v_max) = (p0, 0.0, 0.0, 0.0f64);
        for (i, g) in grads.iter().enumerate() {
            let t = (i + 1) as i32;
            m = BETA1 * m + (1.0 - BETA1) * g;
            v = BETA2 * v + (1.0 - BETA2) * g * g;
            v_max = v_max.max(v);
            let second = if amsgrad { v_max } else { v };
            let denom = second.sqrt() / (1.0 - BETA2.powi(t)).sqrt() + ADAM_EPS;
            p -= lr / (1.0 - BETA1.powi(t)) * m / denom;
        }
        p
    }

    #[test]
    fn both_adams_follow_torchs_formulas_with_and_without_amsgrad() {
        let mut layout = Layout::default();
        layout.add("w", &[3]);
        let start = [0.5f32, -1.0, 2.0];
        // Large gradients then small ones: the second moment falls, so AMSGrad's maximum
        // and plain Adam part ways.
        let steps: Vec<[f32; 3]> = vec![
            [1.0, -2.0, 0.5],
            [0.01, 0.02, -0.01],
            [0.05, -0.03, 0.02],
            [0.001, 0.001, 0.001],
        ];
        for amsgrad in [true, false] {
            let mut fused_params = Tensor::from_slice(&start).view([1, 3]);
            let mut tensor_params = fused_params.copy();
            let mut fused = Adam::new(&fused_params, amsgrad);
            let mut tensors = TensorAdam::new(&tensor_params, amsgrad);
            for g in &steps {
                let grad = [Tensor::from_slice(g).view([1, 3])];
                fused.step(&mut fused_params, &layout, &grad, &[0.01], 0.0);
                tensors.step(&mut tensor_params, &grad, &[0.01], 0.0);
            }
            let fused_values: Vec<f32> = Vec::try_from(fused_params.view([-1])).unwrap();
            let tensor_values: Vec<f32> = Vec::try_from(tensor_params.view([-1])).unwrap();
            assert_eq!(fused_values, tensor_values, "amsgrad {amsgrad}");
            for (k, &got) in fused_values.iter().enumerate() {
                let grads: Vec<f64> = steps.iter().map(|g| f64::from(g[k])).collect();
                let want = adam_by_the_book(f64::from(start[k]), &grads, 0.01, amsgrad);
                assert!(
                    (f64::from(got) - want).abs() < 1e-6,
                    "amsgrad {amsgrad}, weight {k}: {got} vs {want}"
                );
            }
        }
        // The two rules do differ on this sequence (by more than the tolerance above).
        let g: Vec<f64> = steps.iter().map(|g| f64::from(g[0])).collect();
        let gap = adam_by_the_book(0.5, &g, 0.01, true) - adam_by_the_book(0.5, &g, 0.01, false);
        assert!(gap.abs() > 5e-6, "{gap}");
    }

    #[test]
    fn layout_views_share_storage() {
        let mut l = Layout::default();
        let a = l.add("a", &[2, 3]);
        let b = l.add("b", &[4]);
        assert_eq!(l.index("b"), b);
        let flat = Tensor::arange(20, (Kind::Float, tch::Device::Cpu)).view([2, 10]);
        assert_eq!(l.view(&flat, a).size(), vec![2, 2, 3]);
        let vb: Vec<f32> = Vec::try_from(l.view(&flat, b).get(1)).unwrap();
        assert_eq!(vb, vec![16.0, 17.0, 18.0, 19.0]);
    }
}
