//! The neural architectures in stacked form: every tensor has a leading unit axis and every
//! layer is one batched matmul over all units.
//!
//! Autoregressive families (DARNN, DARMDN) have one unit per target dimension; unit j sees
//! [s_t, y^1, …, y^{j−1}] as the first inputs of a zero-padded [s_t, y] vector, so all d_y
//! nets share one input width and stack. DMDN/PETS units see s_t alone.
//!
//! A binary or categorical target dimension (the paper's R6) gets a class head on the
//! autoregressive unit's last hidden layer: one logit (Bernoulli) for a binary observable, n
//! logits (softmax) for a categorical(n) one, trained on the log-likelihood of the class code.
//! Every unit carries the head's weights so that the units still stack; a continuous unit's
//! are never used, and a system with no discrete observable has no class head at all (its
//! parameter layout, and so its training, is unchanged).

use std::f64::consts::PI;

use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use super::engine::{uniform_fan_in, Arch, Layout};
use super::settings::{Activation, TrainerConfig};

mod fused;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum NetKind {
    /// MLP → mean, trained by MSE (DARNN).
    Regression,
    /// MLP → D-component diagonal mixture over all dimensions (DMDN, PETS members).
    JointMixture,
    /// Residual net with batch norm → 1-D D-component mixture per dimension (DARMDN).
    DimMixture,
    /// The DARMDN residual trunk, not autoregressive, → one D-component diagonal mixture over
    /// all dimensions, with a μ and a σ head per dimension and shared weights (the authors'
    /// DMDN, `residual = true`).
    JointResidual,
}

impl NetKind {
    /// The residual batch-norm trunk (DARMDN's blocks).
    pub(crate) fn residual(self) -> bool {
        matches!(self, NetKind::DimMixture | NetKind::JointResidual)
    }
}

/// The shape every mixture-density net is built from, whichever family's keys it came from
/// (a family's config fills what it does not set with the plain net's value).
#[derive(Debug, Clone, PartialEq)]
pub struct MdnArchitecture {
    /// Mixture components D (DMDN, DARMDN; 1 for the Gaussian families).
    pub components: usize,
    pub layers: usize,
    pub width: usize,
    pub dropout: f64,
    /// Ensemble members (PETS; 1 elsewhere).
    pub members: usize,
    /// DMDN's residual trunk.
    pub residual: bool,
    pub activation: Activation,
    /// DARNN's extra last hidden layer (0: none).
    pub last_hidden_width: usize,
    pub trainer: TrainerConfig,
}

/// Outputs of a forward pass, in standardised target units.
pub(crate) enum Heads {
    /// [U, B, 1]
    Mean(Tensor),
    /// mixture logits [U, B, D] (log w up to a constant), μ and log σ [U, B, D, d_y]
    Joint {
        logits: Tensor,
        mu: Tensor,
        log_sigma: Tensor,
    },
    /// mixture logits, μ, log σ: [U, B, D]
    Dim {
        logits: Tensor,
        mu: Tensor,
        log_sigma: Tensor,
    },
}

/// How a forward pass treats batch norm and dropout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Pass {
    /// Batch statistics (and running-statistics updates), dropout on.
    Train,
    /// Running statistics, no dropout.
    Eval,
    /// As Eval, with parameters from [`Net::fold_batch_norm`]: the normalisation is
    /// already inside the linear layers, which saves four tensor operations per layer.
    Folded,
}

const BN_EPS: f64 = 1e-5;
const BN_MOMENTUM: f64 = 0.1;
/// The mixture density is clamped below at float32 epsilon before the log.
pub(crate) const LOG_DENSITY_FLOOR: f64 = -15.942385152878742; // ln(2^-23)

pub(crate) struct Net {
    pub kind: NetKind,
    pub feature_dim: usize,
    pub target_dim: usize,
    pub layers: usize,
    pub width: usize,
    pub components: usize,
    pub dropout: f64,
    pub activation: Activation,
    /// Regression nets: an extra last hidden layer of this width (0: none).
    pub last_hidden_width: usize,
    params: Layout,
    buffers: Layout,
    /// [d_y, feature_dim + d_y]: which inputs each autoregressive unit sees.
    mask: Tensor,
    /// Per target dimension, its number of classes (0: a real or angle dimension).
    pub classes: Vec<u32>,
    /// Width of the class head: the largest number of logits a dimension needs (0: none).
    class_width: usize,
    /// C, the last axis of [`Net::class_log_probs`]: max(2, classes).
    pub class_logits: usize,
    /// [d_y, class_width, C] and [d_y, 1, C] (C = max(2, classes)): a unit's raw class-head
    /// outputs → its class logits. A binary unit's one logit l becomes [0, l] (so that
    /// P(1) = σ(l)); a categorical unit keeps its n logits; classes it does not have, and
    /// every class of a continuous unit but the first, get a logit of −1e30.
    class_select: Tensor,
    class_offset: Tensor,
    /// [d_y, 1]: which units predict a discrete dimension.
    discrete_units: Tensor,
    /// xorshift64* state for dropout masks (cheaper than torch's bernoulli on CPU).
    dropout_state: std::sync::atomic::AtomicU64,
}

impl Net {
    /// `classes[j]`: dimension j's number of classes, 0 for a continuous one (empty: all
    /// continuous). Only autoregressive nets have per-dimension units to give class heads;
    /// the caller refuses discrete targets for the others.
    pub(crate) fn new(
        kind: NetKind,
        feature_dim: usize,
        target_dim: usize,
        cfg: &MdnArchitecture,
        classes: &[u32],
    ) -> Self {
        let classes: Vec<u32> = if classes.is_empty() {
            vec![0; target_dim]
        } else {
            classes.to_vec()
        };
        assert_eq!(
            classes.len(),
            target_dim,
            "one class count per target dimension"
        );
        let head_width = |n: u32| match n {
            0 => 0,
            2 => 1,
            n => n as usize,
        };
        let class_width = classes.iter().map(|&n| head_width(n)).max().unwrap_or(0);
        let logits = classes
            .iter()
            .map(|&n| n as usize)
            .max()
            .unwrap_or(0)
            .max(2);
        let (mut select, mut offset) = (
            vec![0f32; target_dim * class_width * logits],
            vec![-1e30f32; target_dim * logits],
        );
        for (j, &n) in classes.iter().enumerate() {
            let at = |row: usize, col: usize| (j * class_width + row) * logits + col;
            match n {
                0 => offset[j * logits] = 0.0,
                2 => {
                    select[at(0, 1)] = 1.0;
                    offset[j * logits] = 0.0;
                    offset[j * logits + 1] = 0.0;
                }
                n => {
                    for c in 0..n as usize {
                        select[at(c, c)] = 1.0;
                        offset[j * logits + c] = 0.0;
                    }
                }
            }
        }
        let discrete: Vec<f32> = classes.iter().map(|&n| f32::from(n > 0)).collect();
        let mut net = Net {
            kind,
            feature_dim,
            target_dim,
            layers: cfg.layers,
            width: cfg.width,
            components: cfg.components,
            dropout: cfg.dropout,
            activation: cfg.activation,
            last_hidden_width: if kind == NetKind::Regression {
                cfg.last_hidden_width
            } else {
                0
            },
            params: Layout::default(),
            buffers: Layout::default(),
            mask: Tensor::zeros([1], (Kind::Float, tch::Device::Cpu)),
            class_select: Tensor::from_slice(&select).view([
                target_dim as i64,
                class_width as i64,
                logits as i64,
            ]),
            class_offset: Tensor::from_slice(&offset).view([target_dim as i64, 1, logits as i64]),
            discrete_units: Tensor::from_slice(&discrete)
                .view([target_dim as i64, 1])
                .gt(0.5),
            classes,
            class_width,
            class_logits: logits,
            dropout_state: std::sync::atomic::AtomicU64::new(0x9E37_79B9_7F4A_7C15),
        };
        let (inp, w, d) = (
            net.unit_input_dim() as i64,
            cfg.width as i64,
            cfg.components as i64,
        );
        let blocks = net.blocks();
        let (top, last) = (net.top_width() as i64, net.last_hidden_width);
        let p = &mut net.params;
        p.add("w0", &[inp, w]);
        p.add("b0", &[1, w]);
        match kind {
            NetKind::Regression | NetKind::JointMixture => {
                for l in 1..cfg.layers {
                    p.add(&format!("w{l}"), &[w, w]);
                    p.add(&format!("b{l}"), &[1, w]);
                }
                let out = match kind {
                    NetKind::Regression => 1,
                    _ => d * (1 + 2 * target_dim as i64),
                };
                if last > 0 {
                    p.add("w_last", &[w, top]);
                    p.add("b_last", &[1, top]);
                }
                p.add("w_out", &[top, out]);
                p.add("b_out", &[1, out]);
            }
            NetKind::DimMixture | NetKind::JointResidual => {
                for blk in 0..blocks {
                    for half in 0..2 {
                        p.add(&format!("block{blk}_w{half}"), &[w, w]);
                        p.add(&format!("block{blk}_b{half}"), &[1, w]);
                        p.add(&format!("block{blk}_gamma{half}"), &[1, w]);
                        p.add(&format!("block{blk}_beta{half}"), &[1, w]);
                        net.buffers.add(&format!("block{blk}_mean{half}"), &[w]);
                        net.buffers.add(&format!("block{blk}_var{half}"), &[w]);
                    }
                }
                // The μ and σ heads' hidden layers and the weight head share one matmul; a
                // joint net has one μ and one σ head per target dimension.
                let heads = if kind == NetKind::JointResidual {
                    target_dim as i64
                } else {
                    1
                };
                p.add("heads_w", &[w, 2 * heads * w + d]);
                p.add("heads_b", &[1, 2 * heads * w + d]);
                p.add("mu_w", &[heads * w, d]);
                p.add("mu_b", &[heads, d]);
                p.add("sigma_w", &[heads * w, d]);
                p.add("sigma_b", &[heads, d]);
            }
        }
        if net.class_width > 0 {
            let c = net.class_width as i64;
            net.params.add("class_w", &[top, c]);
            net.params.add("class_b", &[1, c]);
        }
        let full = feature_dim + target_dim;
        let mask: Vec<f32> = (0..target_dim)
            .flat_map(|j| (0..full).map(move |i| if i < feature_dim + j { 1.0 } else { 0.0 }))
            .collect();
        net.mask = Tensor::from_slice(&mask).view([target_dim as i64, full as i64]);
        net
    }

    /// Seeds the dropout masks (training reseeds it so that a run is reproducible).
    pub(crate) fn seed_dropout(&self, seed: u64) {
        self.dropout_state
            .store(seed | 1, std::sync::atomic::Ordering::Relaxed);
    }

    /// Inverted-dropout mask: 0 with probability p, else 1/(1−p).
    fn dropout_mask(&self, size: &[i64]) -> Tensor {
        Tensor::from_slice(&self.dropout_values(size.iter().product::<i64>() as usize)).view(size)
    }

    /// The next `n` values of the dropout mask stream.
    fn dropout_values(&self, n: usize) -> Vec<f32> {
        let keep = 1.0 / (1.0 - self.dropout) as f32;
        let threshold = (self.dropout * (1u64 << 53) as f64) as u64;
        let mut x = self
            .dropout_state
            .load(std::sync::atomic::Ordering::Relaxed);
        let mask: Vec<f32> = (0..n)
            .map(|_| {
                x ^= x >> 12;
                x ^= x << 25;
                x ^= x >> 27;
                let r = x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
                if r < threshold {
                    0.0
                } else {
                    keep
                }
            })
            .collect();
        self.dropout_state
            .store(x, std::sync::atomic::Ordering::Relaxed);
        mask
    }

    pub(crate) fn autoregressive(&self) -> bool {
        matches!(self.kind, NetKind::Regression | NetKind::DimMixture)
    }

    /// Width of the last hidden layer, the one the output and class heads read.
    fn top_width(&self) -> usize {
        if self.last_hidden_width > 0 {
            self.last_hidden_width
        } else {
            self.width
        }
    }

    fn act(&self, t: Tensor) -> Tensor {
        match self.activation {
            Activation::Tanh => t.tanh(),
            Activation::LeakyRelu => t.leaky_relu(),
        }
    }

    fn blocks(&self) -> usize {
        (self.layers - 1) / 2
    }

    pub(crate) fn unit_input_dim(&self) -> usize {
        if self.autoregressive() {
            self.feature_dim + self.target_dim
        } else {
            self.feature_dim
        }
    }

    fn p<'a>(&self, params: &'a [Tensor], name: &str) -> &'a Tensor {
        &params[self.params.index(name)]
    }

    fn linear(&self, params: &[Tensor], x: &Tensor, w: &str, b: &str) -> Tensor {
        self.p(params, b).baddbmm(x, self.p(params, w), 1.0, 1.0)
    }

    /// Batch norm over the batch axis of [U, B, W], per unit and feature.
    fn batch_norm(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        h: &Tensor,
        blk: usize,
        half: usize,
        train: bool,
    ) -> Tensor {
        let gamma = self.p(params, &format!("block{blk}_gamma{half}"));
        let beta = self.p(params, &format!("block{blk}_beta{half}"));
        let mut running_mean =
            buffers[self.buffers.index(&format!("block{blk}_mean{half}"))].shallow_clone();
        let mut running_var =
            buffers[self.buffers.index(&format!("block{blk}_var{half}"))].shallow_clone();
        let (mean, var) = if train {
            // Two plain means: libtorch's fused var_mean over a middle axis is ~15× slower.
            let mean = h.mean_dim(1i64, true, Kind::Float);
            let centred = h - &mean;
            let var = centred.square().mean_dim(1i64, true, Kind::Float);
            let n = h.size()[1] as f64;
            tch::no_grad(|| {
                let _ = running_mean.lerp_(&mean.squeeze_dim(1), BN_MOMENTUM);
                let unbiased = var.squeeze_dim(1) * (n / (n - 1.0).max(1.0));
                let _ = running_var.lerp_(&unbiased, BN_MOMENTUM);
            });
            return centred * (var + BN_EPS).rsqrt() * gamma + beta;
        } else {
            (running_mean.unsqueeze(1), running_var.unsqueeze(1))
        };
        (h - mean) * (var + BN_EPS).rsqrt() * gamma + beta
    }

    /// Forward pass of the units whose parameters are `params` ([U, P]) on x [U, B, in].
    /// Copies of `params` with every eval-mode batch norm folded into the linear layer
    /// before it (W·s, (b − μ)·s + β, s = γ/√(σ² + ε)); use with [`Pass::Folded`].
    pub(crate) fn fold_batch_norm(&self, params: &[Tensor], buffers: &[Tensor]) -> Vec<Tensor> {
        let mut out: Vec<Tensor> = params.iter().map(Tensor::copy).collect();
        if !self.kind.residual() {
            return out;
        }
        for blk in 0..self.blocks() {
            for half in 0..2 {
                let name = |what: &str| format!("block{blk}_{what}{half}");
                let (wi, bi) = (self.params.index(&name("w")), self.params.index(&name("b")));
                let gamma = &params[self.params.index(&name("gamma"))];
                let beta = &params[self.params.index(&name("beta"))];
                let mean = buffers[self.buffers.index(&name("mean"))].unsqueeze(1);
                let var = buffers[self.buffers.index(&name("var"))].unsqueeze(1);
                let scale = gamma * (var + BN_EPS).rsqrt();
                out[wi] = &params[wi] * &scale;
                out[bi] = (&params[bi] - mean) * &scale + beta;
            }
        }
        out
    }

    pub(crate) fn forward(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        pass: Pass,
    ) -> Heads {
        self.forward_with_classes(params, buffers, x, pass).0
    }

    /// True when some target dimension is binary or categorical.
    pub(crate) fn has_class_heads(&self) -> bool {
        self.class_width > 0
    }

    /// The heads and, where the net has class heads, every unit's raw class-head outputs
    /// [U, B, class_width] (turn them into log-probabilities with [`Net::class_log_probs`]).
    pub(crate) fn forward_with_classes(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        pass: Pass,
    ) -> (Heads, Option<Tensor>) {
        let train = pass == Pass::Train;
        let first = self.linear(params, x, "w0", "b0");
        let mut h = if self.kind.residual() {
            first.tanh()
        } else {
            self.act(first)
        };
        match self.kind {
            NetKind::Regression | NetKind::JointMixture => {
                for l in 1..self.layers {
                    h = self.act(self.linear(params, &h, &format!("w{l}"), &format!("b{l}")));
                }
                if self.last_hidden_width > 0 {
                    h = self.act(self.linear(params, &h, "w_last", "b_last"));
                }
                let out = self.linear(params, &h, "w_out", "b_out");
                if self.kind == NetKind::Regression {
                    return (Heads::Mean(out), self.class_head(params, &h));
                }
                let (u, bsz) = (out.size()[0], out.size()[1]);
                let (d, dy) = (self.components as i64, self.target_dim as i64);
                let heads = Heads::Joint {
                    logits: out.narrow(2, 0, d),
                    mu: out.narrow(2, d, d * dy).view([u, bsz, d, dy]),
                    log_sigma: out.narrow(2, d + d * dy, d * dy).view([u, bsz, d, dy]),
                };
                (heads, None)
            }
            NetKind::DimMixture | NetKind::JointResidual => {
                for blk in 0..self.blocks() {
                    let mut r = h.shallow_clone();
                    for half in 0..2 {
                        r = self.linear(
                            params,
                            &r,
                            &format!("block{blk}_w{half}"),
                            &format!("block{blk}_b{half}"),
                        );
                        if pass != Pass::Folded {
                            r = self.batch_norm(params, buffers, &r, blk, half, train);
                        }
                        r = r.tanh();
                        if half == 0 && self.dropout > 0.0 && train {
                            let mask = self.dropout_mask(&r.size()).to_device(r.device());
                            r = r * mask;
                        }
                    }
                    h = h + r;
                }
                let w = self.width as i64;
                let d = self.components as i64;
                let heads = self.linear(params, &h, "heads_w", "heads_b");
                if self.kind == NetKind::JointResidual {
                    return (self.joint_heads(params, &heads), None);
                }
                let hidden = heads.narrow(2, 0, 2 * w).tanh();
                let mu = self.p(params, "mu_b").baddbmm(
                    &hidden.narrow(2, 0, w),
                    self.p(params, "mu_w"),
                    1.0,
                    1.0,
                );
                let log_sigma = self.p(params, "sigma_b").baddbmm(
                    &hidden.narrow(2, w, w),
                    self.p(params, "sigma_w"),
                    1.0,
                    1.0,
                );
                let classes = self.class_head(params, &h);
                let heads = Heads::Dim {
                    logits: heads.narrow(2, 2 * w, d),
                    mu,
                    log_sigma,
                };
                (heads, classes)
            }
        }
    }

    /// A joint residual net's heads from the shared heads matmul [U, B, 2·d_y·W + D]: per
    /// target dimension j, μ_j = tanh(hidden_j)·Wμ_j + bμ_j (likewise log σ), each [D].
    fn joint_heads(&self, params: &[Tensor], heads: &Tensor) -> Heads {
        let (w, d, dy) = (
            self.width as i64,
            self.components as i64,
            self.target_dim as i64,
        );
        let (u, b) = (heads.size()[0], heads.size()[1]);
        let per_dim = |offset: i64, weight: &str, bias: &str| {
            // [U, B, d_y, W] · [U, d_y, W, D] → [U, B, d_y, D] → [U, B, D, d_y]
            let hidden = heads.narrow(2, offset, dy * w).tanh().view([u, b, dy, w]);
            let weights = self.p(params, weight).view([u, dy, w, d]);
            let out = Tensor::einsum("ubjw,ujwd->ubjd", &[&hidden, &weights], None::<&[i64]>)
                + self.p(params, bias).view([u, 1, dy, d]);
            out.permute([0, 1, 3, 2]).contiguous()
        };
        Heads::Joint {
            logits: heads.narrow(2, 2 * dy * w, d),
            mu: per_dim(0, "mu_w", "mu_b"),
            log_sigma: per_dim(dy * w, "sigma_w", "sigma_b"),
        }
    }

    fn class_head(&self, params: &[Tensor], h: &Tensor) -> Option<Tensor> {
        self.has_class_heads()
            .then(|| self.linear(params, h, "class_w", "class_b"))
    }

    /// Class log-probabilities [U, B, C] from raw class-head outputs [U, B, class_width].
    /// `unit`: Some(j) when the one unit is dimension j's; None when the units are whole
    /// groups of d_y, in dimension order.
    pub(crate) fn class_log_probs(&self, raw: &Tensor, unit: Option<usize>) -> Tensor {
        let (select, offset) = match unit {
            Some(j) => (
                self.class_select.narrow(0, j as i64, 1),
                self.class_offset.narrow(0, j as i64, 1),
            ),
            None => {
                let groups = raw.size()[0] / self.target_dim as i64;
                (
                    self.class_select.repeat([groups, 1, 1]),
                    self.class_offset.repeat([groups, 1, 1]),
                )
            }
        };
        // The constants live on the CPU; a net trained on a GPU gets copies there.
        let (select, offset) = (
            select.to_device(raw.device()),
            offset.to_device(raw.device()),
        );
        (raw.bmm(&select) + offset).log_softmax(-1, Kind::Float)
    }

    /// [G, B, in_full] group inputs → [G·d_y, B, in_full] masked unit inputs.
    pub(crate) fn unit_inputs(&self, x_full: &Tensor) -> Tensor {
        let (g, b, f) = (x_full.size()[0], x_full.size()[1], x_full.size()[2]);
        let d = self.target_dim as i64;
        let mask = self.mask.view([1, d, 1, f]).to_device(x_full.device());
        (x_full.unsqueeze(1) * mask).view([g * d, b, f])
    }

    /// Per-row losses [U, B] with the class heads' negative log-likelihood on the discrete
    /// units (units in whole groups of d_y, as [`Net::losses`] stacks them).
    fn row_losses_with_classes(
        &self,
        heads: &Heads,
        classes: Option<&Tensor>,
        y_units: &Tensor,
    ) -> Tensor {
        let rows = self.row_losses(heads, y_units);
        let Some(raw) = classes else { return rows };
        let log_p = self.class_log_probs(raw, None);
        let top = log_p.size()[2] - 1;
        // Targets of discrete units are their class codes (their standardiser passes them
        // through); a continuous unit's value is clamped into range and its loss discarded.
        let codes = y_units.round().clamp(0.0, top as f64).to_kind(Kind::Int64);
        let class_rows = -log_p.gather(2, &codes, false).squeeze_dim(2);
        let groups = rows.size()[0] / self.target_dim as i64;
        let discrete = self
            .discrete_units
            .repeat([groups, 1])
            .to_device(rows.device());
        class_rows.where_self(&discrete, &rows)
    }

    /// Per-row negative log-likelihood or squared error, [U, B].
    fn row_losses(&self, heads: &Heads, y_units: &Tensor) -> Tensor {
        // log p = lse(logits + log N) − lse(logits); the −½·log 2π per dimension is added to
        // the small result rather than to every component.
        let half_log_2pi = 0.5 * (2.0 * PI).ln();
        let log_density = |logits: &Tensor, log_n: Tensor, dims: f64| {
            ((logits + log_n).logsumexp([-1], false)
                - logits.logsumexp([-1], false)
                - half_log_2pi * dims)
                .clamp_min(LOG_DENSITY_FLOOR)
        };
        match heads {
            Heads::Mean(m) => (m - y_units).square().squeeze_dim(2),
            Heads::Dim {
                logits,
                mu,
                log_sigma,
            } => {
                // y_units [U, B, 1] broadcasts over the D components.
                let z = (y_units - mu) * (-log_sigma).exp();
                -log_density(logits, z.square() * -0.5 - log_sigma, 1.0)
            }
            Heads::Joint {
                logits,
                mu,
                log_sigma,
            } => {
                // y_units [U, B, d_y] → [U, B, 1, d_y] against [U, B, D, d_y].
                let z = (y_units.unsqueeze(2) - mu) * (-log_sigma).exp();
                let log_n =
                    (z.square() * -0.5 - log_sigma).sum_dim_intlist(-1i64, false, Kind::Float);
                -log_density(logits, log_n, self.target_dim as f64)
            }
        }
    }
}

impl Arch for Net {
    fn units_per_group(&self) -> usize {
        if self.autoregressive() {
            self.target_dim
        } else {
            1
        }
    }
    fn params(&self) -> &Layout {
        &self.params
    }
    fn buffers(&self) -> &Layout {
        &self.buffers
    }
    fn input_dim(&self) -> usize {
        self.feature_dim
    }
    fn target_dim(&self) -> usize {
        self.target_dim
    }

    fn init_unit(&self, unit_in_group: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.params.total() as usize);
        for i in 0..self.params.len() {
            let shape = self.params.shape(i);
            let count = shape.iter().product::<i64>() as usize;
            let name = self.params.name(i);
            if name.contains("gamma") {
                out.extend(std::iter::repeat_n(1.0, count));
            } else if name.contains("beta") {
                out.extend(std::iter::repeat_n(0.0, count));
            } else {
                // fan_in: the weight's rows; a bias shares its weight's fan_in. The first
                // layer of autoregressive unit j really has feature_dim + j inputs.
                let fan_in = if name == "w0" || name == "b0" {
                    if self.autoregressive() {
                        self.feature_dim + unit_in_group
                    } else {
                        self.feature_dim
                    }
                } else if name == "mu_w" || name == "sigma_w" {
                    // One W-input layer per head, however many heads are stacked.
                    self.width
                } else if name == "b_out" || name == "class_b" {
                    // The output and class heads read the last hidden layer.
                    self.top_width()
                } else if name.starts_with('w') || name.contains("_w") {
                    shape[0] as usize
                } else {
                    self.width
                };
                uniform_fan_in(rng, count, fan_in, &mut out);
            }
        }
        out
    }

    fn seed(&self, seed: u64) {
        self.seed_dropout(seed);
    }

    fn fused_step(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        y: &Tensor,
    ) -> Option<(Tensor, Vec<Tensor>)> {
        // The hand-written step knows the mixture heads only.
        if self.kind != NetKind::DimMixture || self.has_class_heads() {
            return None;
        }
        let (g, b) = (x.size()[0], x.size()[1]);
        let upg = self.units_per_group() as i64;
        let inputs = self.unit_inputs(&Tensor::cat(&[x, y], 2));
        let targets = y.permute([0, 2, 1]).reshape([g * upg, b, 1]);
        Some(self.dim_mixture_step_in(
            params,
            buffers,
            &inputs,
            &targets,
            super::workers::workers(),
        ))
    }

    fn init_buffers_unit(&self) -> Vec<f32> {
        let mut out = vec![];
        for i in 0..self.buffers.len() {
            let n = self.buffers.shape(i).iter().product::<i64>() as usize;
            let v = if self.buffers.name(i).contains("var") {
                1.0
            } else {
                0.0
            };
            out.extend(std::iter::repeat_n(v, n));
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
        let (g, b) = (x.size()[0], x.size()[1]);
        let upg = self.units_per_group() as i64;
        let (inputs, targets) = if self.autoregressive() {
            let full = Tensor::cat(&[x, y], 2);
            let targets = y.permute([0, 2, 1]).reshape([g * upg, b, 1]);
            (self.unit_inputs(&full), targets)
        } else {
            (x.shallow_clone(), y.shallow_clone())
        };
        let (heads, classes) = self.forward_with_classes(
            params,
            buffers,
            &inputs,
            if train { Pass::Train } else { Pass::Eval },
        );
        let rows = self.row_losses_with_classes(&heads, classes.as_ref(), &targets);
        // Every unit of a group shares the group's row mask.
        let w = weight.map(|w| {
            w.unsqueeze(1)
                .expand([g, upg, b], false)
                .reshape([g * upg, b])
        });
        super::engine::mean_rows(rows, w.as_ref())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_heads_give_bernoulli_and_softmax_log_probabilities() {
        let spec = crate::model::ModelSpec::parse("darmdn:2", &[]).unwrap();
        let cfg = spec.config.mdn().unwrap();
        // Dimensions: real, binary, categorical(3); the class head is 3 wide.
        let net = Net::new(NetKind::DimMixture, 4, 3, &cfg, &[0, 2, 3]);
        assert!(net.has_class_heads());
        let raw =
            Tensor::from_slice(&[9.0f32, 9.0, 9.0, 0.7, 5.0, 5.0, 1.0, 2.0, 3.0]).view([3, 1, 3]);
        let all = Vec::<f32>::try_from(net.class_log_probs(&raw, None).view([-1])).unwrap();
        let sigma = 1.0 / (1.0 + (-0.7f64).exp());
        // The binary unit reads only its first output: P(1) = σ(l), P(0) = 1 − σ(l).
        assert!(
            (f64::from(all[3]) - (1.0 - sigma).ln()).abs() < 1e-6,
            "{all:?}"
        );
        assert!((f64::from(all[4]) - sigma.ln()).abs() < 1e-6);
        assert!(all[5] < -1e20);
        // The categorical unit is a softmax over its three logits.
        let z: f64 = [1.0f64, 2.0, 3.0].iter().map(|v| v.exp()).sum();
        for (c, v) in [1.0f64, 2.0, 3.0].iter().enumerate() {
            assert!((f64::from(all[6 + c]) - (v - z.ln())).abs() < 1e-6);
        }
        // One unit alone gets the same as in the stack.
        let one = Vec::<f32>::try_from(
            net.class_log_probs(&raw.narrow(0, 1, 1), Some(1))
                .view([-1]),
        )
        .unwrap();
        assert_eq!(one, all[3..6].to_vec());
        // A system with no discrete observable has no class head: its layout is unchanged.
        let plain = Net::new(NetKind::DimMixture, 4, 3, &cfg, &[]);
        assert!(!plain.has_class_heads());
        assert_eq!(plain.params().total() + 100 * 3 + 3, net.params().total());
    }

    /// The authors' DMDN (`residual = true`), recomputed entry by entry in f64 from the same
    /// parameters: trunk tanh(x·W0 + b0), one residual block of two (Linear, batch norm with
    /// the running statistics, tanh) halves, then per target dimension j and component k
    /// μ_jk = tanh(h·Hμ_j + cμ_j)·Wμ_j[:, k] + bμ_jk (likewise log σ) and shared logits.
    #[test]
    // Indices name the torch layout's axes; iterators would hide them.
    #[allow(clippy::needless_range_loop)]
    fn the_joint_residual_net_computes_the_authors_dmdn() {
        let spec =
            crate::model::ModelSpec::parse("dmdn:3@reference", &["width=6".to_string()]).unwrap();
        let cfg = spec.config.mdn().unwrap();
        assert!(cfg.residual);
        let (fin, dy, w, d) = (5usize, 2usize, 6usize, 3usize);
        let net = Net::new(NetKind::JointResidual, fin, dy, &cfg, &[]);
        assert!(!net.autoregressive());
        // The torch module's parameter count: first layer, a block of two Linear + BatchNorm1d,
        // per dimension two heads of Linear(W, W) + Linear(W, D), one Linear(W, D) for weights.
        let torch_count = (fin * w + w)
            + 2 * (w * w + w + 2 * w)
            + dy * 2 * (w * w + w + w * d + d)
            + (w * d + d);
        assert_eq!(net.params().total() as usize, torch_count);
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(5);
        let flat = net.init_unit(0, &mut rng);
        let params_t = Tensor::from_slice(&flat).view([1, -1]);
        let params = net.params().views(&params_t);
        // Running statistics other than (0, 1), so that the test sees them used.
        let buffers_unit: Vec<f32> = (0..net.buffers().total())
            .map(|i| {
                if (i / w as i64) % 2 == 0 {
                    0.1 * (i % 7) as f32
                } else {
                    0.5 + 0.1 * (i % 5) as f32
                }
            })
            .collect();
        let buffers_t = Tensor::from_slice(&buffers_unit).view([1, -1]);
        let buffers = net.buffers().views(&buffers_t);
        let x: Vec<f32> = (0..2 * fin)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0)
            .collect();
        let Heads::Joint {
            logits,
            mu,
            log_sigma,
        } = net.forward(
            &params,
            &buffers,
            &Tensor::from_slice(&x).view([1, 2, fin as i64]),
            Pass::Eval,
        )
        else {
            panic!("a joint net gives joint heads");
        };
        let got = |t: &Tensor| Vec::<f32>::try_from(t.contiguous().view([-1])).unwrap();
        let (logits, mu, log_sigma) = (got(&logits), got(&mu), got(&log_sigma));
        let (fold_params, fold) = (net.fold_batch_norm(&params, &buffers), Pass::Folded);
        let Heads::Joint { mu: mu_folded, .. } = net.forward(
            &fold_params,
            &buffers,
            &Tensor::from_slice(&x).view([1, 2, fin as i64]),
            fold,
        ) else {
            panic!()
        };
        // Named parameters as f64 matrices (row-major [rows, cols]).
        let p = |name: &str| -> Vec<f64> {
            got(&params[net.params.index(name)])
                .iter()
                .map(|&v| f64::from(v))
                .collect()
        };
        let bf = |name: &str| -> Vec<f64> {
            got(&buffers[net.buffers.index(name)])
                .iter()
                .map(|&v| f64::from(v))
                .collect()
        };
        let affine = |input: &[f64], wts: &[f64], bias: &[f64], cols: usize| -> Vec<f64> {
            (0..cols)
                .map(|c| {
                    bias[c]
                        + input
                            .iter()
                            .enumerate()
                            .map(|(r, v)| v * wts[r * cols + c])
                            .sum::<f64>()
                })
                .collect()
        };
        for row in 0..2 {
            let xi: Vec<f64> = x[row * fin..(row + 1) * fin]
                .iter()
                .map(|&v| f64::from(v))
                .collect();
            let h0: Vec<f64> = affine(&xi, &p("w0"), &p("b0"), w)
                .iter()
                .map(|v| v.tanh())
                .collect();
            let mut r = h0.clone();
            for half in 0..2 {
                let z = affine(
                    &r,
                    &p(&format!("block0_w{half}")),
                    &p(&format!("block0_b{half}")),
                    w,
                );
                let (m, v) = (
                    bf(&format!("block0_mean{half}")),
                    bf(&format!("block0_var{half}")),
                );
                let (g, b) = (
                    p(&format!("block0_gamma{half}")),
                    p(&format!("block0_beta{half}")),
                );
                r = (0..w)
                    .map(|k| ((z[k] - m[k]) / (v[k] + BN_EPS).sqrt() * g[k] + b[k]).tanh())
                    .collect();
            }
            let h: Vec<f64> = h0.iter().zip(&r).map(|(a, b)| a + b).collect();
            let heads = affine(&h, &p("heads_w"), &p("heads_b"), 2 * dy * w + d);
            for k in 0..d {
                let got_logit = f64::from(logits[row * d + k]);
                assert!(
                    (got_logit - heads[2 * dy * w + k]).abs() < 1e-5,
                    "logit {row} {k}"
                );
            }
            for (what, offset, out) in [("mu", 0, &mu), ("sigma", dy * w, &log_sigma)] {
                let (wts, bias) = (p(&format!("{what}_w")), p(&format!("{what}_b")));
                for j in 0..dy {
                    let hidden: Vec<f64> = heads[offset + j * w..offset + (j + 1) * w]
                        .iter()
                        .map(|v| v.tanh())
                        .collect();
                    let o = affine(
                        &hidden,
                        &wts[j * w * d..(j + 1) * w * d],
                        &bias[j * d..(j + 1) * d],
                        d,
                    );
                    for k in 0..d {
                        // Heads are [U, B, D, d_y].
                        let at = (row * d + k) * dy + j;
                        assert!(
                            (f64::from(out[at]) - o[k]).abs() < 1e-5,
                            "{what} row {row} dim {j} component {k}: {} vs {}",
                            out[at],
                            o[k]
                        );
                    }
                }
            }
        }
        // Folding the batch norm into the linear layers gives the same heads.
        let folded = got(&mu_folded);
        for (a, b) in mu.iter().zip(&folded) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    /// The authors' DARNN (`darnn@reference`): per dimension Linear(in, W), LeakyReLU(0.01),
    /// two Linear(W, W), LeakyReLU, Linear(W, 100 → here 4), LeakyReLU, Linear(·, 1),
    /// recomputed in f64 for every unit from the same parameters.
    #[test]
    // Indices name the torch layout's axes; iterators would hide them.
    #[allow(clippy::needless_range_loop)]
    fn the_reference_darnn_is_leaky_relu_layers_with_a_narrow_last_one() {
        let spec = crate::model::ModelSpec::parse(
            "darnn@reference",
            &["width=6".to_string(), "last_hidden_width=4".to_string()],
        )
        .unwrap();
        let cfg = spec.config.mdn().unwrap();
        let (fin, dy, w, top) = (3usize, 2usize, 6usize, 4usize);
        let net = Net::new(NetKind::Regression, fin, dy, &cfg, &[]);
        // One torch module per dimension over fin + dy (masked) inputs.
        let torch_count = ((fin + dy) * w + w) + 2 * (w * w + w) + (w * top + top) + (top + 1);
        assert_eq!(net.params().total() as usize, torch_count);
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(9);
        let flat: Vec<f32> = (0..dy).flat_map(|u| net.init_unit(u, &mut rng)).collect();
        let params_t = Tensor::from_slice(&flat).view([dy as i64, -1]);
        let params = net.params().views(&params_t);
        let buffers_t = Tensor::zeros([dy as i64, 0], (Kind::Float, tch::Device::Cpu));
        let buffers = net.buffers().views(&buffers_t);
        let full: Vec<f32> = (0..fin + dy).map(|i| (i as f32 - 2.0) * 0.7).collect();
        let x = net.unit_inputs(&Tensor::from_slice(&full).view([1, 1, (fin + dy) as i64]));
        let Heads::Mean(mean) = net.forward(&params, &buffers, &x, Pass::Eval) else {
            panic!("a regression net gives means");
        };
        let mean = Vec::<f32>::try_from(mean.contiguous().view([-1])).unwrap();
        let leaky = |v: f64| if v > 0.0 { v } else { 0.01 * v };
        for u in 0..dy {
            let p = |name: &str| -> Vec<f64> {
                Vec::<f32>::try_from(
                    params[net.params.index(name)]
                        .get(u as i64)
                        .contiguous()
                        .view([-1]),
                )
                .unwrap()
                .iter()
                .map(|&v| f64::from(v))
                .collect()
            };
            let layer = |input: &[f64], wn: &str, bn: &str, cols: usize| -> Vec<f64> {
                let (wts, b) = (p(wn), p(bn));
                (0..cols)
                    .map(|c| {
                        b[c] + input
                            .iter()
                            .enumerate()
                            .map(|(r, v)| v * wts[r * cols + c])
                            .sum::<f64>()
                    })
                    .collect()
            };
            // Unit u sees the features and the targets before its own.
            let input: Vec<f64> = (0..fin + dy)
                .map(|i| if i < fin + u { f64::from(full[i]) } else { 0.0 })
                .collect();
            let mut h: Vec<f64> = layer(&input, "w0", "b0", w)
                .into_iter()
                .map(leaky)
                .collect();
            for l in 1..3 {
                h = layer(&h, &format!("w{l}"), &format!("b{l}"), w)
                    .into_iter()
                    .map(leaky)
                    .collect();
            }
            let h: Vec<f64> = layer(&h, "w_last", "b_last", top)
                .into_iter()
                .map(leaky)
                .collect();
            let out = layer(&h, "w_out", "b_out", 1)[0];
            assert!(
                (f64::from(mean[u]) - out).abs() < 1e-5,
                "unit {u}: {} vs {out}",
                mean[u]
            );
        }
    }
}
