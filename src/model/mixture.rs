//! One-dimensional predictive distributions, one per row: Gaussian mixtures for real and
//! angle observables, categorical distributions (point masses on the class codes) for binary
//! and categorical ones. The metrics stage scores them (log-density or log-mass, CDF, mean);
//! the standard normal draws the models sample with live here too.

use std::f64::consts::{PI, SQRT_2};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A standard normal draw (Box–Muller), as every model samples its noise.
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()) as f32
}

/// Row-major n × d means from per-dimension mixtures.
pub(crate) fn interleave_means(columns: &[MixtureColumn]) -> Vec<f64> {
    let n = columns.first().map_or(0, MixtureColumn::len);
    (0..n)
        .flat_map(|i| columns.iter().map(move |c| c.mean(i)))
        .collect()
}

/// n mixtures of k components each, stored row-major (row i owns `i*k .. (i+1)*k`).
///
/// A discrete column (a binary or categorical observable) is a mixture of point masses: its
/// component c sits at the class code c with standard deviation 0, its weights are the class
/// probabilities, and its "density" is the probability mass.
#[derive(Debug, Clone, PartialEq)]
pub struct MixtureColumn {
    /// Components per row (the number of classes for a discrete column).
    pub k: usize,
    /// n × k component weights, each row summing to 1 (a discrete column's class probabilities).
    pub weights: Vec<f64>,
    /// n × k component means (a discrete column's class codes 0..k).
    pub means: Vec<f64>,
    /// n × k component standard deviations (0 for a discrete column).
    pub sigmas: Vec<f64>,
    /// True for a column of point masses on class codes (a binary or categorical observable).
    pub discrete: bool,
}

fn normal_log_pdf(y: f64, mu: f64, sigma: f64) -> f64 {
    let z = (y - mu) / sigma;
    -0.5 * z * z - sigma.ln() - 0.5 * (2.0 * PI).ln()
}

fn normal_cdf(y: f64, mu: f64, sigma: f64) -> f64 {
    0.5 * (1.0 + libm::erf((y - mu) / (sigma * SQRT_2)))
}

impl MixtureColumn {
    /// One Gaussian per row (k = 1), of the given means and standard deviations.
    pub fn gaussian(means: Vec<f64>, sigmas: Vec<f64>) -> Self {
        MixtureColumn {
            k: 1,
            weights: vec![1.0; means.len()],
            means,
            sigmas,
            discrete: false,
        }
    }

    /// Class probabilities of n rows over k classes (row-major n × k), coded 0..k.
    pub fn categorical(probabilities: Vec<f64>, k: usize) -> Self {
        let n = probabilities.len() / k;
        MixtureColumn {
            k,
            weights: probabilities,
            means: (0..n).flat_map(|_| (0..k).map(|c| c as f64)).collect(),
            sigmas: vec![0.0; n * k],
            discrete: true,
        }
    }

    /// The class a discrete value codes, None when it is not one of 0..k.
    fn class_of(&self, y: f64) -> Option<usize> {
        let c = y.round();
        ((y - c).abs() < 1e-9 && c >= 0.0 && (c as usize) < self.k).then_some(c as usize)
    }

    /// The number of rows n.
    pub fn len(&self) -> usize {
        self.means.len() / self.k
    }
    /// No rows at all.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (f64, f64, f64)> + '_ {
        let r = i * self.k..(i + 1) * self.k;
        self.weights[r.clone()]
            .iter()
            .zip(&self.means[r.clone()])
            .zip(&self.sigmas[r])
            .map(|((&w, &m), &s)| (w, m, s))
    }

    /// log p_i(y), computed stably (log-sum-exp over the components); for a discrete column
    /// the log probability mass of the class y (−∞ for a value that codes no class).
    pub fn log_density(&self, i: usize, y: f64) -> f64 {
        if self.discrete {
            return self
                .class_of(y)
                .map_or(f64::NEG_INFINITY, |c| self.weights[i * self.k + c].ln());
        }
        let terms: Vec<f64> = self
            .row(i)
            .filter(|(w, _, _)| *w > 0.0)
            .map(|(w, m, s)| w.ln() + normal_log_pdf(y, m, s))
            .collect();
        let max = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if max == f64::NEG_INFINITY {
            return max;
        }
        max + terms.iter().map(|t| (t - max).exp()).sum::<f64>().ln()
    }

    /// p_i(y): the density at y (a discrete column's probability mass of the class y).
    pub fn density(&self, i: usize, y: f64) -> f64 {
        self.log_density(i, y).exp()
    }

    /// P(Y ≤ y); a step function for a discrete column.
    pub fn cdf(&self, i: usize, y: f64) -> f64 {
        if self.discrete {
            return self
                .row(i)
                .filter(|(_, m, _)| *m <= y)
                .map(|(w, _, _)| w)
                .sum();
        }
        self.row(i).map(|(w, m, s)| w * normal_cdf(y, m, s)).sum()
    }

    /// The most probable class of row i (a discrete column's point prediction).
    pub fn mode(&self, i: usize) -> f64 {
        self.row(i)
            .fold((f64::NEG_INFINITY, 0.0), |best, (w, m, _)| {
                if w > best.0 {
                    (w, m)
                } else {
                    best
                }
            })
            .1
    }

    /// The mean of row i's mixture, Σ w μ.
    pub fn mean(&self, i: usize) -> f64 {
        self.row(i).map(|(w, m, _)| w * m).sum()
    }

    /// The standard deviation of row i's mixture: √(Σ w (σ² + μ²) − mean²).
    pub fn std(&self, i: usize) -> f64 {
        let second: f64 = self.row(i).map(|(w, m, s)| w * (s * s + m * m)).sum();
        let mean = self.mean(i);
        (second - mean * mean).max(0.0).sqrt()
    }

    /// A draw from row i given a uniform `u` (component choice) and a standard normal `z`.
    pub fn sample_with(&self, i: usize, u: f64, z: f64) -> f64 {
        let mut acc = 0.0;
        let mut last = (0.0, 1.0);
        for (w, m, s) in self.row(i) {
            acc += w;
            last = (m, s);
            if u < acc {
                return m + s * z;
            }
        }
        last.0 + last.1 * z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_matches_closed_forms() {
        let m = MixtureColumn::gaussian(vec![1.0], vec![2.0]);
        let expected = -0.5 * 0.25 - 2f64.ln() - 0.5 * (2.0 * PI).ln();
        assert!((m.log_density(0, 2.0) - expected).abs() < 1e-12);
        assert!((m.cdf(0, 1.0) - 0.5).abs() < 1e-12);
        assert!((m.cdf(0, 1.0 + 2.0 * 1.96) - 0.975).abs() < 1e-4);
        assert_eq!(m.mean(0), 1.0);
    }

    #[test]
    fn mixture_weights_its_components() {
        let m = MixtureColumn {
            k: 2,
            weights: vec![0.25, 0.75],
            means: vec![-1.0, 3.0],
            sigmas: vec![0.5, 1.0],
            discrete: false,
        };
        assert_eq!(m.mean(0), -0.25 + 2.25);
        let p = 0.25 * normal_log_pdf(0.0, -1.0, 0.5).exp()
            + 0.75 * normal_log_pdf(0.0, 3.0, 1.0).exp();
        assert!((m.density(0, 0.0) - p).abs() < 1e-12);
        assert!((m.cdf(0, 100.0) - 1.0).abs() < 1e-12);
        assert_eq!(m.sample_with(0, 0.1, 0.0), -1.0);
        assert_eq!(m.sample_with(0, 0.9, 1.0), 4.0);
    }

    #[test]
    fn categorical_column_is_a_probability_mass() {
        // Two rows over three classes.
        let m = MixtureColumn::categorical(vec![0.2, 0.3, 0.5, 0.9, 0.05, 0.05], 3);
        assert_eq!(m.len(), 2);
        assert!((m.log_density(0, 2.0) - 0.5f64.ln()).abs() < 1e-15);
        assert!((m.log_density(1, 0.0) - 0.9f64.ln()).abs() < 1e-15);
        // No mass between the codes nor outside them.
        assert_eq!(m.log_density(0, 0.5), f64::NEG_INFINITY);
        assert_eq!(m.log_density(0, 3.0), f64::NEG_INFINITY);
        assert!((m.mean(0) - (0.3 + 2.0 * 0.5)).abs() < 1e-15);
        assert!((m.cdf(0, 1.0) - 0.5).abs() < 1e-15);
        assert_eq!(m.mode(0), 2.0);
        assert_eq!(m.mode(1), 0.0);
        // Sampling picks the class the uniform falls in; the normal draw adds nothing.
        assert_eq!(m.sample_with(0, 0.1, 3.0), 0.0);
        assert_eq!(m.sample_with(0, 0.6, -3.0), 2.0);
    }
}
