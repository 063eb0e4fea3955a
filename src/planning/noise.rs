//! Coloured (power-law) Gaussian noise for iCEM's action sequences: a series whose power
//! spectrum falls as 1/f^β, drawn by the Timmer & König (1995) method that the iCEM authors
//! use through the `colorednoise` package: Gaussian Fourier coefficients scaled by f^(−β/2),
//! then an inverse real FFT (rustfft), normalised to unit variance of the non-constant part.

use std::sync::Arc;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

/// A standard normal draw (Box–Muller).
pub(crate) fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Draws series of one length and one exponent; the FFT plan is made once.
pub(crate) struct ColouredNoise {
    len: usize,
    /// f^(−β/2) for the frequencies 0, 1/n, …, ⌊n/2⌋/n (the zero frequency takes 1/n's).
    scale: Vec<f64>,
    /// The normalisation that gives the series unit variance (without the zero frequency).
    sigma: f64,
    inverse: Arc<dyn Fft<f64>>,
}

impl ColouredNoise {
    pub(crate) fn new(len: usize, beta: f64) -> Self {
        let n = len.max(1);
        let m = n / 2 + 1;
        let scale: Vec<f64> = (0..m)
            .map(|k| (k.max(1) as f64 / n as f64).powf(-beta / 2.0))
            .collect();
        // The highest frequency of an even length has no imaginary part: half its weight.
        let mut w: Vec<f64> = scale[1..].to_vec();
        if let Some(last) = w.last_mut() {
            *last *= (1 + n % 2) as f64 / 2.0;
        }
        let sigma = 2.0 * w.iter().map(|x| x * x).sum::<f64>().sqrt() / n as f64;
        ColouredNoise {
            len: n,
            scale,
            sigma,
            inverse: FftPlanner::new().plan_fft_inverse(n),
        }
    }

    /// One series of `len` values.
    pub(crate) fn draw(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let n = self.len;
        if n == 1 {
            // One value has no spectrum: white noise.
            return vec![standard_normal(rng)];
        }
        let m = self.scale.len();
        let mut half: Vec<Complex<f64>> = self
            .scale
            .iter()
            .map(|&s| Complex::new(s * standard_normal(rng), s * standard_normal(rng)))
            .collect();
        // The zero frequency, and an even length's Nyquist frequency, are real.
        half[0] = Complex::new(half[0].re * 2f64.sqrt(), 0.0);
        if n.is_multiple_of(2) {
            half[m - 1] = Complex::new(half[m - 1].re * 2f64.sqrt(), 0.0);
        }
        // The full Hermitian spectrum, whose inverse transform is real.
        let mut full = vec![Complex::new(0.0, 0.0); n];
        for k in 0..n {
            full[k] = if k < m { half[k] } else { half[n - k].conj() };
        }
        self.inverse.process(&mut full);
        full.iter().map(|c| c.re / n as f64 / self.sigma).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The mean periodogram of many series falls with slope −β on log-log axes (the
    /// defining property), and white noise (β = 0) is uncorrelated.
    #[test]
    fn the_spectrum_falls_as_one_over_f_to_the_beta() {
        let n = 64;
        for beta in [0.0, 1.0, 2.0] {
            let noise = ColouredNoise::new(n, beta);
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let draws = 4000;
            let mut power = vec![0.0; n / 2];
            let mut variance = 0.0;
            for _ in 0..draws {
                let x = noise.draw(&mut rng);
                variance += x.iter().map(|v| v * v).sum::<f64>() / n as f64 / draws as f64;
                // A plain DFT, independent of the FFT that drew the series.
                for (k, p) in power.iter_mut().enumerate().skip(1) {
                    let (mut re, mut im) = (0.0, 0.0);
                    for (t, v) in x.iter().enumerate() {
                        let a = 2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64;
                        re += v * a.cos();
                        im -= v * a.sin();
                    }
                    *p += (re * re + im * im) / draws as f64;
                }
            }
            // Least-squares slope of log power against log frequency over k = 1..n/2.
            let pts: Vec<(f64, f64)> = (1..n / 2)
                .map(|k| ((k as f64).ln(), power[k].ln()))
                .collect();
            let mx = pts.iter().map(|p| p.0).sum::<f64>() / pts.len() as f64;
            let my = pts.iter().map(|p| p.1).sum::<f64>() / pts.len() as f64;
            let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
                / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
            assert!((slope + beta).abs() < 0.08, "beta {beta}: slope {slope}");
            // Unit variance without the zero frequency, which adds 2/n·s0²/(n²σ²)-ish more.
            assert!(
                variance > 0.9 && variance < 1.6,
                "beta {beta}: variance {variance}"
            );
        }
    }

    #[test]
    fn one_step_is_white() {
        let noise = ColouredNoise::new(1, 2.0);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let v: Vec<f64> = (0..2000).map(|_| noise.draw(&mut rng)[0]).collect();
        let var = v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64;
        assert!((var - 1.0).abs() < 0.1, "{var}");
    }
}
