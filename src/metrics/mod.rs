//! Static metrics of a system model on a trace, per dimension and aggregated: the paper's
//! LR, OR, R2, KS (one step, teacher forced) and R2(L), KS(L) (from simulated futures).
//!
//! The definitions are exactly those of the issue; each function here is a formula, the
//! cross-validation protocol lives in `eval`, the check every fit passes in `health`.

pub(crate) mod eval;
pub(crate) mod futures;
pub(crate) mod health;
pub(crate) mod table;

pub use eval::fold_episodes;
pub use health::{fit_one_checked, HealthPolicy, UnhealthyFit};
pub use table::read_calibration;

use crate::model::MixtureColumn;

/// An entry is valid iff the model's density exceeds φ(5).
pub const P_MIN: f64 = 1.4867195147342979e-06;

/// Mean and standard deviation (ddof 0).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

fn gaussian_log_pdf(y: f64, mean: f64, std: f64) -> f64 {
    let z = (y - mean) / std;
    -0.5 * z * z - std.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
}

/// The one-step scores of one dimension (or of all, when aggregated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DensityScores {
    /// Likelihood ratio: exp(mean log-density of the valid entries − mean log-density of
    /// the baseline, the data's own Gaussian or class frequencies); 0 when no entry is valid.
    pub lr: f64,
    /// Outlier rate: the fraction of entries whose density is not above [`P_MIN`].
    pub or: f64,
    /// None for a discrete observable: a CDF with jumps is not uniform at the truth even
    /// under a perfect model, so the statistic measures nothing ([`KS_UNDEFINED`]). The
    /// aggregate averages the continuous dimensions (None when there are none).
    pub ks: Option<f64>,
}

/// Why a discrete observable's KS is null, as the metric table says it.
pub const KS_UNDEFINED: &str =
    "ks is not defined for a discrete observable (its predictive CDF has jumps)";

/// log of the empirical frequency of each value's class: the baseline "density" of a discrete
/// observable, in the role that the data's own Gaussian plays for a real one.
fn class_frequency_log_mass(truth: &[f64]) -> Vec<f64> {
    let mut counts: Vec<(i64, usize)> = vec![];
    let codes: Vec<i64> = truth.iter().map(|v| v.round() as i64).collect();
    for &c in &codes {
        match counts.iter_mut().find(|(k, _)| *k == c) {
            Some((_, n)) => *n += 1,
            None => counts.push((c, 1)),
        }
    }
    let n = truth.len() as f64;
    codes
        .iter()
        .map(|c| {
            let count = counts.iter().find(|(k, _)| k == c).map_or(0, |(_, n)| *n);
            (count as f64 / n).ln()
        })
        .collect()
}

/// Sums that aggregate over dimensions as the definitions require.
#[derive(Debug, Clone, Copy, Default)]
struct LikelihoodSums {
    valid: usize,
    entries: usize,
    valid_log_p: f64,
    baseline_log_p: f64,
}

impl LikelihoodSums {
    fn lr(&self) -> f64 {
        if self.valid == 0 {
            return 0.0;
        }
        let l = self.valid_log_p / self.valid as f64;
        let lb = self.baseline_log_p / self.entries as f64;
        (l - lb).exp()
    }
    fn or(&self) -> f64 {
        1.0 - self.valid as f64 / self.entries as f64
    }
}

/// A discrete column scores probability masses against the class frequencies; a valid entry
/// is one whose mass exceeds the same [`P_MIN`].
fn likelihood_sums(column: &MixtureColumn, truth: &[f64]) -> LikelihoodSums {
    let (m, s) = mean_std(truth);
    let s = if s > 0.0 { s } else { 1.0 };
    let mut sums = LikelihoodSums {
        entries: truth.len(),
        ..Default::default()
    };
    let frequencies = column.discrete.then(|| class_frequency_log_mass(truth));
    for (i, &y) in truth.iter().enumerate() {
        let log_p = column.log_density(i, y);
        if log_p.exp() > P_MIN {
            sums.valid += 1;
            sums.valid_log_p += log_p;
        }
        sums.baseline_log_p += match &frequencies {
            Some(f) => f[i],
            None => gaussian_log_pdf(y, m, s),
        };
    }
    sums
}

/// max_i |F_(i) − i/n| over the sorted CDF values at the truth.
pub fn ks_statistic(mut cdf_values: Vec<f64>) -> f64 {
    cdf_values.sort_by(f64::total_cmp);
    let n = cdf_values.len() as f64;
    cdf_values
        .iter()
        .enumerate()
        .map(|(i, f)| (f - (i + 1) as f64 / n).abs())
        .fold(0.0, f64::max)
}

/// The next observations of `data` by dimension: `truth[j]` holds dimension j's n targets.
pub fn targets_by_dimension(data: &crate::model::Transitions) -> Vec<Vec<f64>> {
    let d = data.observation_dim;
    (0..d)
        .map(|j| (0..data.len()).map(|i| data.next[i * d + j]).collect())
        .collect()
}

/// [`r2`] of each dimension of a row-major n × d `mean` against `truth` (by dimension).
pub fn r2_by_dimension(mean: &[f64], truth: &[Vec<f64>]) -> Vec<f64> {
    let d = truth.len();
    truth
        .iter()
        .enumerate()
        .map(|(j, y)| {
            let pred: Vec<f64> = (0..y.len()).map(|i| mean[i * d + j]).collect();
            r2(&pred, y)
        })
        .collect()
}

/// 1 − MSE / s², s² the variance (ddof 0) of the truth.
pub fn r2(prediction: &[f64], truth: &[f64]) -> f64 {
    let (_, s) = mean_std(truth);
    let mse = prediction
        .iter()
        .zip(truth)
        .map(|(p, t)| (p - t).powi(2))
        .sum::<f64>()
        / truth.len().max(1) as f64;
    if s == 0.0 {
        return if mse == 0.0 { 1.0 } else { f64::NEG_INFINITY };
    }
    1.0 - mse / (s * s)
}

/// The circular variant of [`r2`] for an `angle` dimension: 1 − mean(wrap(p − t)²) / s², the
/// error taken the short way round the circle (wrapped into [−π, π)), s² the variance (ddof
/// 0) of the truth as in the paper's R2. A prediction of −3.1 for a truth of 3.1 is off by
/// 0.08 rad here, by 6.2 in the paper's R2.
pub fn circular_r2(prediction: &[f64], truth: &[f64]) -> f64 {
    let (_, s) = mean_std(truth);
    let mse = prediction
        .iter()
        .zip(truth)
        .map(|(p, t)| crate::system::spec::wrap_angle(p - t).powi(2))
        .sum::<f64>()
        / truth.len().max(1) as f64;
    if s == 0.0 {
        return if mse == 0.0 { 1.0 } else { f64::NEG_INFINITY };
    }
    1.0 - mse / (s * s)
}

/// The circular mean atan2(Σ sin, Σ cos) of angles: the point prediction of an angle whose
/// draws straddle ±π (their plain mean, near 0, would be the opposite side of the circle).
pub fn circular_mean(angles: impl Iterator<Item = f64>) -> f64 {
    let (s, c) = angles.fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
    s.atan2(c)
}

/// The circular mean of row i of a Gaussian mixture, in closed form:
/// arg E[e^{iθ}] = arg Σ_k w_k e^{−σ_k²/2} e^{iμ_k}.
pub fn mixture_circular_mean(column: &MixtureColumn, i: usize) -> f64 {
    let k = column.k;
    let (mut s, mut c) = (0.0, 0.0);
    for j in i * k..(i + 1) * k {
        let (w, m, sd) = (column.weights[j], column.means[j], column.sigmas[j]);
        let damp = w * (-0.5 * sd * sd).exp();
        s += damp * m.sin();
        c += damp * m.cos();
    }
    s.atan2(c)
}

/// Per-dimension density scores and their aggregate (LR over all valid entries, OR over all
/// entries, KS averaged over dimensions). `truth[j]` holds dimension j's n targets.
pub fn density_scores(
    columns: &[MixtureColumn],
    truth: &[Vec<f64>],
) -> (Vec<DensityScores>, DensityScores) {
    let mut total = LikelihoodSums::default();
    let mut per_dim = Vec::with_capacity(columns.len());
    for (column, y) in columns.iter().zip(truth) {
        let sums = likelihood_sums(column, y);
        total.valid += sums.valid;
        total.entries += sums.entries;
        total.valid_log_p += sums.valid_log_p;
        total.baseline_log_p += sums.baseline_log_p;
        let ks = (!column.discrete).then(|| {
            ks_statistic(
                y.iter()
                    .enumerate()
                    .map(|(i, &v)| column.cdf(i, v))
                    .collect(),
            )
        });
        per_dim.push(DensityScores {
            lr: sums.lr(),
            or: sums.or(),
            ks,
        });
    }
    let defined: Vec<f64> = per_dim.iter().filter_map(|d| d.ks).collect();
    let ks = (!defined.is_empty()).then(|| defined.iter().sum::<f64>() / defined.len() as f64);
    (
        per_dim,
        DensityScores {
            lr: total.lr(),
            or: total.or(),
            ks,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr_free::normal;

    /// Box–Muller standard normals, so the tests need no extra crate.
    mod rand_distr_free {
        use rand::Rng;
        pub(super) fn normal(rng: &mut impl Rng) -> f64 {
            let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    fn gaussian_data(n: usize, mean: f64, sd: f64, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| mean + sd * normal(&mut rng)).collect()
    }

    #[test]
    fn true_gaussian_model_has_the_analytic_likelihood_ratio() {
        // y = μ_i + ε with μ_i ~ N(0, 3) and ε ~ N(0, 1), so y ~ N(0, 2²); the model N(μ_i, 1).
        let n = 200_000;
        let mu = gaussian_data(n, 0.0, 3f64.sqrt(), 1);
        let noise = gaussian_data(n, 0.0, 1.0, 2);
        let y: Vec<f64> = mu.iter().zip(&noise).map(|(m, e)| m + e).collect();
        let col = MixtureColumn::gaussian(mu, vec![1.0; n]);
        let (_, all) = density_scores(&[col], &[y]);
        // E log N(y; μ, 1) = −½ − ½ log 2π; E log N(y; 0, 2) = −½ − log 2 − ½ log 2π.
        let expected = 2f64.ln(); // LR = 2
        assert!((all.lr.ln() - expected).abs() < 0.01, "LR {}", all.lr);
        assert!(all.ks.unwrap() < 0.01, "KS {:?}", all.ks);
        assert!(all.or < 1e-5, "OR {}", all.or);
    }

    #[test]
    fn ks_shrinks_with_n_and_penalises_a_shifted_model() {
        let ks_at = |n: usize, shift: f64| {
            let y = gaussian_data(n, 0.0, 1.0, n as u64);
            let col = MixtureColumn::gaussian(vec![shift; n], vec![1.0; n]);
            density_scores(&[col], &[y]).1
        };
        let small = ks_at(100, 0.0).ks.unwrap();
        let large = ks_at(100_000, 0.0).ks.unwrap();
        assert!(large < small && large < 0.01, "{small} → {large}");
        let shifted = ks_at(100_000, 0.5);
        assert!(shifted.ks.unwrap() > 0.15, "{:?}", shifted.ks);
        assert!(shifted.lr < ks_at(100_000, 0.0).lr);
    }

    #[test]
    fn or_counts_exactly_the_entries_below_p_min() {
        // Standard normal density: φ(5) = P_MIN, so |y| < 5 is valid and |y| > 5 is not.
        let y = vec![0.0, 4.9, -4.99, 5.01, -7.0, 1.0, 2.0, 30.0];
        let col = MixtureColumn::gaussian(vec![0.0; y.len()], vec![1.0; y.len()]);
        let (per_dim, all) = density_scores(&[col], &[y.clone()]);
        assert_eq!(all.or, 3.0 / 8.0);
        assert_eq!(per_dim[0].or, 3.0 / 8.0);
        // ℓ averages the valid entries only.
        let valid: Vec<f64> = y.iter().copied().filter(|v| v.abs() < 5.0).collect();
        let l = valid
            .iter()
            .map(|v| gaussian_log_pdf(*v, 0.0, 1.0))
            .sum::<f64>()
            / 5.0;
        let (m, s) = mean_std(&y);
        let lb = y.iter().map(|v| gaussian_log_pdf(*v, m, s)).sum::<f64>() / 8.0;
        assert!((all.lr - (l - lb).exp()).abs() < 1e-12);
    }

    #[test]
    fn aggregate_or_and_lr_pool_the_dimensions() {
        let a = vec![0.0, 6.0];
        let b = vec![0.0, 0.5];
        let col = |n: usize| MixtureColumn::gaussian(vec![0.0; n], vec![1.0; n]);
        let (per_dim, all) = density_scores(&[col(2), col(2)], &[a, b]);
        assert_eq!(per_dim[0].or, 0.5);
        assert_eq!(per_dim[1].or, 0.0);
        assert_eq!(all.or, 0.25);
    }

    #[test]
    fn a_binary_column_scores_masses_against_the_class_frequencies() {
        // Truth 1, 1, 0, 1; the model gives P(1) = 0.9, 0.6, 0.2, 1e-7.
        let p1 = [0.9, 0.6, 0.2, 1e-7];
        let probs: Vec<f64> = p1.iter().flat_map(|p| [1.0 - p, *p]).collect();
        let col = MixtureColumn::categorical(probs, 2);
        let y = vec![1.0, 1.0, 0.0, 1.0];
        let (per_dim, all) = density_scores(std::slice::from_ref(&col), &[y]);
        // The last entry's mass 1e-7 is below φ(5): one invalid entry of four.
        assert_eq!(per_dim[0].or, 0.25);
        let l = (0.9f64.ln() + 0.6f64.ln() + 0.8f64.ln()) / 3.0;
        let lb = (3.0 * 0.75f64.ln() + 0.25f64.ln()) / 4.0;
        assert!((per_dim[0].lr - (l - lb).exp()).abs() < 1e-12);
        assert_eq!(per_dim[0].ks, None);
        assert_eq!(all.ks, None);
        // Beside a real dimension, the aggregate KS is the real one's.
        let real = MixtureColumn::gaussian(vec![0.0; 4], vec![1.0; 4]);
        let (per_dim, all) = density_scores(
            &[col, real],
            &[vec![1.0, 1.0, 0.0, 1.0], vec![-1.0, 0.0, 0.5, 1.0]],
        );
        assert_eq!(all.ks, per_dim[1].ks);
    }

    #[test]
    fn circular_r2_takes_the_short_way_round_and_equals_r2_away_from_the_seam() {
        use std::f64::consts::PI;
        let truth = vec![3.1, -3.1, 0.5, -0.5];
        // Predictions across the seam: off by 2π − 6.2 = 0.0832 rad each the short way round.
        let across = vec![-3.1, 3.1, 0.5, -0.5];
        let (_, s) = mean_std(&truth);
        let short = 2.0 * PI - 6.2;
        let expected = 1.0 - (2.0 * short * short / 4.0) / (s * s);
        assert!((circular_r2(&across, &truth) - expected).abs() < 1e-12);
        assert!(
            r2(&across, &truth) < 0.0,
            "the paper's R2 sees a 6.2 rad error"
        );
        let near = vec![3.0, -3.0, 0.4, -0.6];
        assert!((circular_r2(&near, &truth) - r2(&near, &truth)).abs() < 1e-12);
        // Draws around the seam average to the seam, not to 0.
        let m = circular_mean([3.1, -3.1, 3.0, -3.0].into_iter());
        assert!((m.abs() - PI).abs() < 1e-12, "{m}");
        // A mixture of two components either side of the seam, equal weights and spreads.
        let col = MixtureColumn {
            k: 2,
            weights: vec![0.5, 0.5],
            means: vec![3.0, -2.9],
            sigmas: vec![0.1, 0.1],
            discrete: false,
        };
        let m = mixture_circular_mean(&col, 0);
        let want = circular_mean([3.0, -2.9].into_iter());
        assert!((m - want).abs() < 1e-12 && m < 0.0, "{m} vs {want}");
    }

    #[test]
    fn r2_is_one_for_perfect_and_zero_for_the_mean() {
        let t = vec![1.0, 2.0, 3.0, 4.0];
        assert_eq!(r2(&t, &t), 1.0);
        assert!((r2(&[2.5; 4], &t)).abs() < 1e-12);
        assert_eq!(ks_statistic(vec![0.25, 0.5, 0.75, 1.0]), 0.0);
    }
}
