//! A hand-written training step (loss and gradients) for the DARMDN residual nets.
//!
//! Through autograd one step of these small nets is ~170 libtorch operations whose dispatch
//! costs three times the matmuls themselves. Here the matmuls stay batched libtorch calls
//! (forward and backward: one `bmm` per layer and gradient) while batch norm, tanh, dropout,
//! the mixture likelihood and their derivatives run as plain loops over the [U, B, W]
//! activations. A test checks the result against autograd.

use tch::{Kind, Tensor};

use super::super::engine::Layout;
use super::{Net, NetKind, BN_EPS, BN_MOMENTUM, LOG_DENSITY_FLOOR};

/// Read-only view of a contiguous f32 tensor.
fn values(t: &Tensor) -> &[f32] {
    assert!(t.is_contiguous() && t.kind() == Kind::Float);
    // SAFETY: contiguous f32 CPU tensor of numel() elements, alive as long as the borrow.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, t.numel()) }
}

fn tensor(v: &[f32], shape: [i64; 3]) -> Tensor {
    Tensor::from_slice(v).view(shape)
}

/// tanh through libtorch's vectorised kernel: the scalar libm call is ~10× slower, and it
/// dominated the step.
fn tanh(v: &[f32]) -> Vec<f32> {
    let t = Tensor::from_slice(v).tanh();
    values(&t).to_vec()
}

/// Saved state of one batch-normalised layer: x̂ and 1/√(σ²+ε) per (unit, feature).
struct Norm {
    x_hat: Vec<f32>,
    inv_std: Vec<f32>,
    /// tanh(γ x̂ + β)
    out: Vec<f32>,
}

/// Batch norm over the batch axis of z [U, B, W] then tanh; updates the running statistics.
fn norm_tanh(
    z: &[f32],
    (u, b, w): (usize, usize, usize),
    gamma: &[f32],
    beta: &[f32],
    running: (&Tensor, &Tensor),
) -> Norm {
    let mut mean = vec![0f32; u * w];
    let mut var = vec![0f32; u * w];
    for ui in 0..u {
        let m = &mut mean[ui * w..(ui + 1) * w];
        for bi in 0..b {
            let row = &z[(ui * b + bi) * w..(ui * b + bi + 1) * w];
            for (m, &v) in m.iter_mut().zip(row) {
                *m += v;
            }
        }
        m.iter_mut().for_each(|m| *m /= b as f32);
        let s = &mut var[ui * w..(ui + 1) * w];
        for bi in 0..b {
            let row = &z[(ui * b + bi) * w..(ui * b + bi + 1) * w];
            for ((s, &v), &m) in s.iter_mut().zip(row).zip(&mean[ui * w..(ui + 1) * w]) {
                *s += (v - m) * (v - m);
            }
        }
        s.iter_mut().for_each(|s| *s /= b as f32);
    }
    let inv_std: Vec<f32> = var
        .iter()
        .map(|v| 1.0 / (v + BN_EPS as f32).sqrt())
        .collect();
    let mut x_hat = vec![0f32; u * b * w];
    let mut pre = vec![0f32; u * b * w];
    for ui in 0..u {
        let (g, bt) = (&gamma[ui * w..(ui + 1) * w], &beta[ui * w..(ui + 1) * w]);
        let (m, is) = (&mean[ui * w..(ui + 1) * w], &inv_std[ui * w..(ui + 1) * w]);
        for bi in 0..b {
            let o = (ui * b + bi) * w;
            for k in 0..w {
                let xh = (z[o + k] - m[k]) * is[k];
                x_hat[o + k] = xh;
                pre[o + k] = g[k] * xh + bt[k];
            }
        }
    }
    let out = tanh(&pre);
    let unbiased = b as f32 / (b as f32 - 1.0).max(1.0);
    let var_unbiased: Vec<f32> = var.iter().map(|v| v * unbiased).collect();
    let (mut rm, mut rv) = (running.0.shallow_clone(), running.1.shallow_clone());
    let _ = rm.lerp_(
        &Tensor::from_slice(&mean).view([u as i64, w as i64]),
        BN_MOMENTUM,
    );
    let _ = rv.lerp_(
        &Tensor::from_slice(&var_unbiased).view([u as i64, w as i64]),
        BN_MOMENTUM,
    );
    Norm {
        x_hat,
        inv_std,
        out,
    }
}

/// Backward of tanh(γ x̂ + β) with batch statistics: from d(out) to dz, dγ, dβ.
fn norm_tanh_backward(
    n: &Norm,
    d_out: &[f32],
    (u, b, w): (usize, usize, usize),
    gamma: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut dz = vec![0f32; u * b * w];
    let mut d_gamma = vec![0f32; u * w];
    let mut d_beta = vec![0f32; u * w];
    let mut dy = vec![0f32; u * b * w];
    for i in 0..u * b * w {
        dy[i] = d_out[i] * (1.0 - n.out[i] * n.out[i]);
    }
    for ui in 0..u {
        let (dg, db) = (
            &mut d_gamma[ui * w..(ui + 1) * w],
            &mut d_beta[ui * w..(ui + 1) * w],
        );
        let mut sum_dxh = vec![0f32; w];
        let mut sum_dxh_xh = vec![0f32; w];
        let g = &gamma[ui * w..(ui + 1) * w];
        for bi in 0..b {
            let o = (ui * b + bi) * w;
            for k in 0..w {
                let (d, xh) = (dy[o + k], n.x_hat[o + k]);
                dg[k] += d * xh;
                db[k] += d;
                let dxh = d * g[k];
                sum_dxh[k] += dxh;
                sum_dxh_xh[k] += dxh * xh;
            }
        }
        let is = &n.inv_std[ui * w..(ui + 1) * w];
        let inv_b = 1.0 / b as f32;
        for bi in 0..b {
            let o = (ui * b + bi) * w;
            for k in 0..w {
                let dxh = dy[o + k] * g[k];
                dz[o + k] =
                    is[k] * (dxh - inv_b * sum_dxh[k] - n.x_hat[o + k] * inv_b * sum_dxh_xh[k]);
            }
        }
    }
    (dz, d_gamma, d_beta)
}

/// Sum over the batch axis of [U, B, W] → [U, W].
fn batch_sum(v: &[f32], (u, b, w): (usize, usize, usize)) -> Vec<f32> {
    let mut out = vec![0f32; u * w];
    for ui in 0..u {
        for bi in 0..b {
            let row = &v[(ui * b + bi) * w..(ui * b + bi + 1) * w];
            for (o, &x) in out[ui * w..(ui + 1) * w].iter_mut().zip(row) {
                *o += x;
            }
        }
    }
    out
}

/// One worker's share of a training step: its units' losses and gradients.
type StepJob = Box<dyn FnOnce() -> (Tensor, Vec<Tensor>) + Send>;

/// What a DARMDN training step needs of its net: the layouts and the shape, owned, so that a
/// worker thread can step a range of units with its own copy.
#[derive(Clone)]
struct MixtureStep {
    params: Layout,
    buffers: Layout,
    width: usize,
    components: usize,
    blocks: usize,
}

impl Net {
    /// Per-unit mean losses [U] and the gradient of their sum, one tensor per parameter
    /// entry ([U, shape…]), for DARMDN units on unit inputs x [U, B, in] and targets
    /// y [U, B, 1]: a training-mode step (batch statistics, dropout), as autograd computes
    /// it. Updates the batch-norm running statistics in `buffers`.
    #[cfg(test)]
    pub(super) fn dim_mixture_step(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        y: &Tensor,
    ) -> (Tensor, Vec<Tensor>) {
        self.dim_mixture_step_in(params, buffers, x, y, 1)
    }

    /// [`Net::dim_mixture_step`] with the units split into up to `workers` contiguous ranges,
    /// each stepped on a thread of its own. Every unit's arithmetic is its own (per-unit
    /// matmuls, batch statistics and likelihoods), and the dropout masks are drawn up front in
    /// the single-thread stream order, so the result is the same bit for bit for every count.
    pub(super) fn dim_mixture_step_in(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        y: &Tensor,
        workers: usize,
    ) -> (Tensor, Vec<Tensor>) {
        assert_eq!(self.kind, NetKind::DimMixture);
        let (u, b) = (x.size()[0] as usize, x.size()[1] as usize);
        let per_block = u * b * self.width;
        let masks: Vec<Vec<f32>> = (0..self.blocks())
            .map(|_| {
                if self.dropout > 0.0 {
                    self.dropout_values(per_block)
                } else {
                    vec![]
                }
            })
            .collect();
        // At least two units per worker: libtorch's batched matmul of a single tiny matrix
        // (DARMDN(1)'s one-output mean head) can round differently from the same matrix
        // inside a batch, while multi-unit ranges match (the test below checks the presets'
        // shapes).
        let workers = workers.clamp(1, (u / 2).max(1));
        if workers == 1 {
            let masks: Vec<&[f32]> = masks.iter().map(Vec::as_slice).collect();
            return self.mixture_step().units(params, buffers, x, y, &masks);
        }
        // Balanced contiguous ranges of units.
        let ranges: Vec<(usize, usize)> = (0..workers)
            .map(|k| (k * u / workers, (k + 1) * u / workers))
            .filter(|(a, b)| b > a)
            .collect();
        let step = self.mixture_step();
        let unit_values = b * self.width;
        let jobs: Vec<StepJob> = ranges
            .iter()
            .map(|&(a, e)| {
                let narrow = |t: &Tensor| t.narrow(0, a as i64, (e - a) as i64);
                let params: Vec<Tensor> = params.iter().map(narrow).collect();
                let buffers: Vec<Tensor> = buffers.iter().map(narrow).collect();
                let (x, y) = (narrow(x), narrow(y));
                let masks: Vec<Vec<f32>> = masks
                    .iter()
                    .map(|m| {
                        if m.is_empty() {
                            vec![]
                        } else {
                            m[a * unit_values..e * unit_values].to_vec()
                        }
                    })
                    .collect();
                let step = step.clone();
                Box::new(move || {
                    let masks: Vec<&[f32]> = masks.iter().map(Vec::as_slice).collect();
                    step.units(&params, &buffers, &x, &y, &masks)
                }) as Box<dyn FnOnce() -> _ + Send>
            })
            .collect();
        let results = super::super::workers::run_all(jobs);
        let losses = Tensor::cat(&results.iter().map(|r| &r.0).collect::<Vec<_>>(), 0);
        let grads = (0..self.params.len())
            .map(|i| Tensor::cat(&results.iter().map(|r| &r.1[i]).collect::<Vec<_>>(), 0))
            .collect();
        (losses, grads)
    }

    fn mixture_step(&self) -> MixtureStep {
        MixtureStep {
            params: self.params.clone(),
            buffers: self.buffers.clone(),
            width: self.width,
            components: self.components,
            blocks: self.blocks(),
        }
    }
}

impl MixtureStep {
    fn p<'a>(&self, params: &'a [Tensor], name: &str) -> &'a Tensor {
        &params[self.params.index(name)]
    }

    fn linear(&self, params: &[Tensor], x: &Tensor, w: &str, b: &str) -> Tensor {
        self.p(params, b).baddbmm(x, self.p(params, w), 1.0, 1.0)
    }

    /// The step on units x [U, B, in], y [U, B, 1] with this step's dropout masks, one per
    /// residual block ([U, B, W] values each; empty without dropout).
    fn units(
        &self,
        params: &[Tensor],
        buffers: &[Tensor],
        x: &Tensor,
        y: &Tensor,
        masks: &[&[f32]],
    ) -> (Tensor, Vec<Tensor>) {
        let _guard = tch::no_grad_guard();
        let (u, b) = (x.size()[0] as usize, x.size()[1] as usize);
        let (w, d) = (self.width, self.components);
        let dims = (u, b, w);
        let shape = [u as i64, b as i64, w as i64];
        let contiguous = |name: &str| self.p(params, name).contiguous();
        let mut grads: Vec<Option<Tensor>> = (0..self.params.len()).map(|_| None).collect();
        let mut put = |name: &str, g: Tensor| grads[self.params.index(name)] = Some(g);

        // Forward, keeping what the backward pass needs.
        let x = x.contiguous();
        let h0_t = self.linear(params, &x, "w0", "b0").tanh();
        let mut h_in = vec![h0_t.contiguous()];
        struct Block<'m> {
            norm0: Norm,
            mask: Option<&'m [f32]>,
            r1: Tensor,
            norm1: Norm,
        }
        let mut blocks = vec![];
        for blk in 0..self.blocks {
            let h = h_in.last().expect("input").shallow_clone();
            let bn = |half: usize| {
                (
                    contiguous(&format!("block{blk}_gamma{half}")),
                    contiguous(&format!("block{blk}_beta{half}")),
                    buffers[self.buffers.index(&format!("block{blk}_mean{half}"))].shallow_clone(),
                    buffers[self.buffers.index(&format!("block{blk}_var{half}"))].shallow_clone(),
                )
            };
            let z0 = self
                .linear(
                    params,
                    &h,
                    &format!("block{blk}_w0"),
                    &format!("block{blk}_b0"),
                )
                .contiguous();
            let (g0, b0, m0, v0) = bn(0);
            let norm0 = norm_tanh(values(&z0), dims, values(&g0), values(&b0), (&m0, &v0));
            let (r1_values, mask) = if !masks[blk].is_empty() {
                let mask = masks[blk];
                let r: Vec<f32> = norm0.out.iter().zip(mask).map(|(a, m)| a * m).collect();
                (r, Some(mask))
            } else {
                (norm0.out.clone(), None)
            };
            let r1 = tensor(&r1_values, shape);
            let z1 = self
                .linear(
                    params,
                    &r1,
                    &format!("block{blk}_w1"),
                    &format!("block{blk}_b1"),
                )
                .contiguous();
            let (g1, b1, m1, v1) = bn(1);
            let norm1 = norm_tanh(values(&z1), dims, values(&g1), values(&b1), (&m1, &v1));
            let next: Vec<f32> = values(&h)
                .iter()
                .zip(&norm1.out)
                .map(|(a, c)| a + c)
                .collect();
            h_in.push(tensor(&next, shape));
            blocks.push(Block {
                norm0,
                mask,
                r1,
                norm1,
            });
        }
        let h = h_in.last().expect("output").shallow_clone();
        let heads = self.linear(params, &h, "heads_w", "heads_b").contiguous();
        let hv = values(&heads);
        let width_heads = 2 * w + d;
        let mut logits = vec![0f32; u * b * d];
        for r in 0..u * b {
            let row = &hv[r * width_heads..(r + 1) * width_heads];
            logits[r * d..(r + 1) * d].copy_from_slice(&row[2 * w..]);
        }
        let hid_mu_t = heads.narrow(2, 0, w as i64).tanh().contiguous();
        let hid_sigma_t = heads.narrow(2, w as i64, w as i64).tanh().contiguous();
        let (hid_mu, hid_sigma) = (values(&hid_mu_t), values(&hid_sigma_t));
        let mu_t = self
            .p(params, "mu_b")
            .baddbmm(&hid_mu_t, self.p(params, "mu_w"), 1.0, 1.0)
            .contiguous();
        let ls_t = self
            .p(params, "sigma_b")
            .baddbmm(&hid_sigma_t, self.p(params, "sigma_w"), 1.0, 1.0)
            .contiguous();
        let (mu, ls) = (values(&mu_t), values(&ls_t));
        let y = y.contiguous();
        let yv = values(&y);

        // Mixture negative log-likelihood per row and its derivatives (mean over the batch).
        let half_log_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
        let floor = LOG_DENSITY_FLOOR as f32;
        let mut losses = vec![0f32; u];
        let mut d_logits = vec![0f32; u * b * d];
        let mut d_mu = vec![0f32; u * b * d];
        let mut d_ls = vec![0f32; u * b * d];
        let inv_b = 1.0 / b as f32;
        let mut z = vec![0f32; d];
        let mut s = vec![0f32; d];
        for r in 0..u * b {
            let o = r * d;
            let a = &logits[o..o + d];
            for k in 0..d {
                let inv_sigma = (-ls[o + k]).exp();
                z[k] = (yv[r] - mu[o + k]) * inv_sigma;
                s[k] = a[k] - 0.5 * z[k] * z[k] - ls[o + k];
            }
            let lse = |v: &[f32]| {
                let m = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                m + v.iter().map(|x| (x - m).exp()).sum::<f32>().ln()
            };
            let (lse1, lse0) = (lse(&s), lse(a));
            let log_p = lse1 - lse0 - half_log_2pi;
            losses[r / b] += -log_p.max(floor) * inv_b;
            if log_p < floor {
                continue;
            }
            for k in 0..d {
                let post = (s[k] - lse1).exp();
                let prior = (a[k] - lse0).exp();
                d_logits[o + k] = -(post - prior) * inv_b;
                d_mu[o + k] = -post * z[k] * (-ls[o + k]).exp() * inv_b;
                d_ls[o + k] = -post * (z[k] * z[k] - 1.0) * inv_b;
            }
        }

        // Backward through the heads.
        let dshape = [u as i64, b as i64, d as i64];
        let (d_mu_t, d_ls_t) = (tensor(&d_mu, dshape), tensor(&d_ls, dshape));
        put("mu_w", hid_mu_t.transpose(1, 2).bmm(&d_mu_t));
        put(
            "mu_b",
            tensor(&batch_sum(&d_mu, (u, b, d)), [u as i64, 1, d as i64]),
        );
        put("sigma_w", hid_sigma_t.transpose(1, 2).bmm(&d_ls_t));
        put(
            "sigma_b",
            tensor(&batch_sum(&d_ls, (u, b, d)), [u as i64, 1, d as i64]),
        );
        let d_hid_mu = d_mu_t
            .bmm(&self.p(params, "mu_w").transpose(1, 2))
            .contiguous();
        let d_hid_sigma = d_ls_t
            .bmm(&self.p(params, "sigma_w").transpose(1, 2))
            .contiguous();
        let (dhm, dhs) = (values(&d_hid_mu), values(&d_hid_sigma));
        let mut d_heads = vec![0f32; u * b * width_heads];
        for r in 0..u * b {
            let row = &mut d_heads[r * width_heads..(r + 1) * width_heads];
            for k in 0..w {
                let (tm, ts) = (hid_mu[r * w + k], hid_sigma[r * w + k]);
                row[k] = dhm[r * w + k] * (1.0 - tm * tm);
                row[w + k] = dhs[r * w + k] * (1.0 - ts * ts);
            }
            row[2 * w..].copy_from_slice(&d_logits[r * d..(r + 1) * d]);
        }
        let d_heads_t = tensor(&d_heads, [u as i64, b as i64, width_heads as i64]);
        put("heads_w", h.transpose(1, 2).bmm(&d_heads_t));
        put(
            "heads_b",
            tensor(
                &batch_sum(&d_heads, (u, b, width_heads)),
                [u as i64, 1, width_heads as i64],
            ),
        );
        let mut dh: Vec<f32> = {
            let t = d_heads_t
                .bmm(&self.p(params, "heads_w").transpose(1, 2))
                .contiguous();
            values(&t).to_vec()
        };

        // Backward through the residual blocks.
        for (blk, block) in blocks.iter().enumerate().rev() {
            let name = |what: &str, half: usize| format!("block{blk}_{what}{half}");
            let g1 = contiguous(&name("gamma", 1));
            let (dz1, dg1, db1) = norm_tanh_backward(&block.norm1, &dh, dims, values(&g1));
            let dz1_t = tensor(&dz1, shape);
            put(&name("w", 1), block.r1.transpose(1, 2).bmm(&dz1_t));
            put(
                &name("b", 1),
                tensor(&batch_sum(&dz1, dims), [u as i64, 1, w as i64]),
            );
            put(&name("gamma", 1), tensor(&dg1, [u as i64, 1, w as i64]));
            put(&name("beta", 1), tensor(&db1, [u as i64, 1, w as i64]));
            let dr1_t = dz1_t
                .bmm(&self.p(params, &name("w", 1)).transpose(1, 2))
                .contiguous();
            let mut dt0 = values(&dr1_t).to_vec();
            if let Some(mask) = block.mask {
                dt0.iter_mut().zip(mask).for_each(|(g, m)| *g *= m);
            }
            let g0 = contiguous(&name("gamma", 0));
            let (dz0, dg0, db0) = norm_tanh_backward(&block.norm0, &dt0, dims, values(&g0));
            let dz0_t = tensor(&dz0, shape);
            put(&name("w", 0), h_in[blk].transpose(1, 2).bmm(&dz0_t));
            put(
                &name("b", 0),
                tensor(&batch_sum(&dz0, dims), [u as i64, 1, w as i64]),
            );
            put(&name("gamma", 0), tensor(&dg0, [u as i64, 1, w as i64]));
            put(&name("beta", 0), tensor(&db0, [u as i64, 1, w as i64]));
            let dx_t = dz0_t
                .bmm(&self.p(params, &name("w", 0)).transpose(1, 2))
                .contiguous();
            // The skip connection passes dh through unchanged.
            dh.iter_mut().zip(values(&dx_t)).for_each(|(g, v)| *g += v);
        }

        // Input layer.
        let h0 = values(&h_in[0]);
        let da0: Vec<f32> = dh.iter().zip(h0).map(|(g, t)| g * (1.0 - t * t)).collect();
        let da0_t = tensor(&da0, shape);
        put("w0", x.transpose(1, 2).bmm(&da0_t));
        put(
            "b0",
            tensor(&batch_sum(&da0, dims), [u as i64, 1, w as i64]),
        );
        let grads = grads
            .into_iter()
            .enumerate()
            .map(|(i, g)| g.unwrap_or_else(|| panic!("no gradient for {}", self.params.name(i))))
            .collect();
        (Tensor::from_slice(&losses), grads)
    }
}

#[cfg(test)]
mod tests {
    use super::super::super::engine::Arch;
    use super::super::super::ModelSpec;
    use super::*;
    use rand::SeedableRng;

    /// The hand-written step equals autograd on the same inputs: losses, every gradient
    /// entry and the running statistics, with and without dropout.
    #[test]
    fn fused_step_matches_autograd() {
        for (dropout, blocks) in [(0.0, 1), (0.1, 1), (0.1, 2)] {
            let spec = ModelSpec::parse("darmdn:10", &[]).unwrap();
            let mut cfg = spec.config.mdn().unwrap().clone();
            cfg.dropout = dropout;
            cfg.width = 24;
            cfg.layers = 1 + 2 * blocks;
            let (fdim, d) = (5, 3);
            let net = Net::new(NetKind::DimMixture, fdim, d, &cfg, &[]);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let units: Vec<f32> = (0..d).flat_map(|j| net.init_unit(j, &mut rng)).collect();
            let flat = Tensor::from_slice(&units).view([d as i64, -1]);
            let leaves: Vec<Tensor> = net
                .params()
                .views(&flat)
                .into_iter()
                .map(|v| v.detach().set_requires_grad(true))
                .collect();
            let buf = |_: ()| {
                Tensor::from_slice(
                    &(0..d)
                        .flat_map(|_| net.init_buffers_unit())
                        .collect::<Vec<_>>(),
                )
                .view([d as i64, -1])
            };
            let (buf_a, buf_b) = (buf(()), buf(()));
            let x = Tensor::randn([1, 40, fdim as i64], (Kind::Float, tch::Device::Cpu));
            let y = Tensor::randn([1, 40, d as i64], (Kind::Float, tch::Device::Cpu));

            net.seed_dropout(99);
            let views_a = net.buffers().views(&buf_a);
            let losses = net.losses(&leaves, &views_a, &x, &y, None, true);
            let expected = Tensor::run_backward(&[losses.sum(Kind::Float)], &leaves, false, false);

            net.seed_dropout(99);
            let full = Tensor::cat(&[&x, &y], 2);
            let inputs = net.unit_inputs(&full);
            let targets = y.permute([0, 2, 1]).reshape([d as i64, 40, 1]);
            let views_b = net.buffers().views(&buf_b);
            let (got_losses, got) = net.dim_mixture_step(&leaves, &views_b, &inputs, &targets);

            let close = |a: &Tensor, b: &Tensor| {
                let scale = b.abs().max().double_value(&[]).max(1e-3);
                (a - b).abs().max().double_value(&[]) / scale
            };
            assert!(close(&got_losses, &losses.detach()) < 1e-5, "losses");
            for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
                assert_eq!(g.size(), e.size(), "{}", net.params().name(i));
                let err = close(g, e);
                assert!(
                    err < 1e-4,
                    "dropout {dropout}, blocks {blocks}: gradient of {} off by {err:.2e}",
                    net.params().name(i)
                );
            }
            assert!(close(&buf_b, &buf_a) < 1e-6, "running statistics");
        }
    }

    /// Splitting a step's units between threads changes nothing: losses, every gradient and
    /// the running statistics are equal bit for bit for 1, 2 and 3 workers, over two steps
    /// (the second starts where the first left the dropout stream), at the presets' shapes:
    /// DARMDN(10) and DARMDN(1) on raw and cos/sin Acrobot (4 and 6 nets), batches of 50.
    #[test]
    fn a_step_split_between_workers_is_bit_identical() {
        for (model, features, dims) in [
            ("darmdn:10", 5, 4),
            ("darmdn:10", 7, 6),
            ("darmdn:1", 5, 4),
            ("darmdn:1", 7, 6),
        ] {
            let spec = ModelSpec::parse(model, &[]).unwrap();
            let cfg = spec.config.mdn().unwrap().clone();
            let b = cfg.trainer.batch as i64;
            let net = Net::new(NetKind::DimMixture, features, dims, &cfg, &[]);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let flat_values: Vec<f32> =
                (0..dims).flat_map(|j| net.init_unit(j, &mut rng)).collect();
            let flat = Tensor::from_slice(&flat_values).view([dims as i64, -1]);
            let leaves = net.params().views(&flat);
            let x = Tensor::randn(
                [dims as i64, b, net.unit_input_dim() as i64],
                (Kind::Float, tch::Device::Cpu),
            );
            let y = Tensor::randn([dims as i64, b, 1], (Kind::Float, tch::Device::Cpu));
            let bits = |t: &Tensor| -> Vec<u32> {
                Vec::<f32>::try_from(t.contiguous().view([-1]))
                    .unwrap()
                    .iter()
                    .map(|v| v.to_bits())
                    .collect()
            };
            let run = |workers: usize| {
                let buffers = Tensor::from_slice(
                    &(0..dims)
                        .flat_map(|_| net.init_buffers_unit())
                        .collect::<Vec<_>>(),
                )
                .view([dims as i64, -1]);
                net.seed_dropout(5);
                let mut out = vec![];
                for _ in 0..2 {
                    let views = net.buffers().views(&buffers);
                    let (losses, grads) = net.dim_mixture_step_in(&leaves, &views, &x, &y, workers);
                    out.push(bits(&losses));
                    out.extend(grads.iter().map(&bits));
                }
                out.push(bits(&buffers));
                out
            };
            let one = run(1);
            assert!(one[0].iter().all(|&v| f32::from_bits(v).is_finite()));
            for workers in [2, 3] {
                assert!(
                    one == run(workers),
                    "{model}, {dims} nets: {workers} workers differ from one"
                );
            }
        }
    }
}
