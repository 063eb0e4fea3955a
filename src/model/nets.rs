//! The neural architectures in stacked form: every tensor has a leading unit axis and every
//! layer is one batched matmul over all units.
//!
//! Autoregressive families (DARNN, DARMDN) have one unit per target dimension; unit j sees
//! [s_t, y^1, …, y^{j−1}] as the first inputs of a zero-padded [s_t, y] vector, so all d_y
//! nets share one input width and stack. DMDN/PETS units see s_t alone.

use std::f64::consts::PI;

use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use super::config::MdnConfig;
use super::engine::{uniform_fan_in, Arch, Layout};

mod fused;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NetKind {
    /// MLP → mean, trained by MSE (DARNN).
    Regression,
    /// MLP → D-component diagonal mixture over all dimensions (DMDN, PETS members).
    JointMixture,
    /// Residual net with batch norm → 1-D D-component mixture per dimension (DARMDN).
    DimMixture,
}

/// Outputs of a forward pass, in standardised target units.
pub enum Heads {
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
pub enum Pass {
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
pub const LOG_DENSITY_FLOOR: f64 = -15.942385152878742; // ln(2^-23)

pub struct Net {
    pub kind: NetKind,
    pub feature_dim: usize,
    pub target_dim: usize,
    pub layers: usize,
    pub width: usize,
    pub components: usize,
    pub dropout: f64,
    params: Layout,
    buffers: Layout,
    /// [d_y, feature_dim + d_y]: which inputs each autoregressive unit sees.
    mask: Tensor,
    /// xorshift64* state for dropout masks (cheaper than torch's bernoulli on CPU).
    dropout_state: std::sync::atomic::AtomicU64,
}

impl Net {
    pub fn new(kind: NetKind, feature_dim: usize, target_dim: usize, cfg: &MdnConfig) -> Self {
        let mut net = Net {
            kind,
            feature_dim,
            target_dim,
            layers: cfg.layers,
            width: cfg.width,
            components: cfg.components,
            dropout: cfg.dropout,
            params: Layout::default(),
            buffers: Layout::default(),
            mask: Tensor::zeros([1], (Kind::Float, tch::Device::Cpu)),
            dropout_state: std::sync::atomic::AtomicU64::new(0x9E37_79B9_7F4A_7C15),
        };
        let (inp, w, d) = (
            net.unit_input_dim() as i64,
            cfg.width as i64,
            cfg.components as i64,
        );
        let blocks = net.blocks();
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
                p.add("w_out", &[w, out]);
                p.add("b_out", &[1, out]);
            }
            NetKind::DimMixture => {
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
                // The μ and σ heads' hidden layers and the weight head share one matmul.
                p.add("heads_w", &[w, 2 * w + d]);
                p.add("heads_b", &[1, 2 * w + d]);
                p.add("mu_w", &[w, d]);
                p.add("mu_b", &[1, d]);
                p.add("sigma_w", &[w, d]);
                p.add("sigma_b", &[1, d]);
            }
        }
        let full = feature_dim + target_dim;
        let mask: Vec<f32> = (0..target_dim)
            .flat_map(|j| (0..full).map(move |i| if i < feature_dim + j { 1.0 } else { 0.0 }))
            .collect();
        net.mask = Tensor::from_slice(&mask).view([target_dim as i64, full as i64]);
        net
    }

    /// Seeds the dropout masks (training reseeds it so that a run is reproducible).
    pub fn seed_dropout(&self, seed: u64) {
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

    pub fn autoregressive(&self) -> bool {
        self.kind != NetKind::JointMixture
    }

    fn blocks(&self) -> usize {
        (self.layers - 1) / 2
    }

    pub fn unit_input_dim(&self) -> usize {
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
    pub fn fold_batch_norm(&self, params: &[Tensor], buffers: &[Tensor]) -> Vec<Tensor> {
        let mut out: Vec<Tensor> = params.iter().map(Tensor::copy).collect();
        if self.kind != NetKind::DimMixture {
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

    pub fn forward(&self, params: &[Tensor], buffers: &[Tensor], x: &Tensor, pass: Pass) -> Heads {
        let train = pass == Pass::Train;
        let mut h = self.linear(params, x, "w0", "b0").tanh();
        match self.kind {
            NetKind::Regression | NetKind::JointMixture => {
                for l in 1..self.layers {
                    h = self
                        .linear(params, &h, &format!("w{l}"), &format!("b{l}"))
                        .tanh();
                }
                let out = self.linear(params, &h, "w_out", "b_out");
                if self.kind == NetKind::Regression {
                    return Heads::Mean(out);
                }
                let (u, bsz) = (out.size()[0], out.size()[1]);
                let (d, dy) = (self.components as i64, self.target_dim as i64);
                Heads::Joint {
                    logits: out.narrow(2, 0, d),
                    mu: out.narrow(2, d, d * dy).view([u, bsz, d, dy]),
                    log_sigma: out.narrow(2, d + d * dy, d * dy).view([u, bsz, d, dy]),
                }
            }
            NetKind::DimMixture => {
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
                            let mask = self.dropout_mask(&r.size());
                            r = r * mask;
                        }
                    }
                    h = h + r;
                }
                let w = self.width as i64;
                let d = self.components as i64;
                let heads = self.linear(params, &h, "heads_w", "heads_b");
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
                Heads::Dim {
                    logits: heads.narrow(2, 2 * w, d),
                    mu,
                    log_sigma,
                }
            }
        }
    }

    /// [G, B, in_full] group inputs → [G·d_y, B, in_full] masked unit inputs.
    pub fn unit_inputs(&self, x_full: &Tensor) -> Tensor {
        let (g, b, f) = (x_full.size()[0], x_full.size()[1], x_full.size()[2]);
        let d = self.target_dim as i64;
        (x_full.unsqueeze(1) * self.mask.view([1, d, 1, f])).view([g * d, b, f])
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
        if self.kind != NetKind::DimMixture {
            return None;
        }
        let (g, b) = (x.size()[0], x.size()[1]);
        let upg = self.units_per_group() as i64;
        let inputs = self.unit_inputs(&Tensor::cat(&[x, y], 2));
        let targets = y.permute([0, 2, 1]).reshape([g * upg, b, 1]);
        Some(self.dim_mixture_step(params, buffers, &inputs, &targets))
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
        let heads = self.forward(
            params,
            buffers,
            &inputs,
            if train { Pass::Train } else { Pass::Eval },
        );
        let rows = self.row_losses(&heads, &targets);
        // Every unit of a group shares the group's row mask.
        let w = weight.map(|w| {
            w.unsqueeze(1)
                .expand([g, upg, b], false)
                .reshape([g * upg, b])
        });
        super::engine::mean_rows(rows, w.as_ref())
    }
}
