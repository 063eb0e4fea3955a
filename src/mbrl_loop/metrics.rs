//! Dynamic metrics of an MBRL run: MR per epoch, MAR, RMAR and MRCP(70).
//!
//! The reference scores (MAR_ran, MAR_opt) belong to each system's spec. Two definitions
//! are kept side by side: ours, as the paper's text reads ([`mar`], [`mrcp`]), and the one
//! of the code that produced the paper's numbers (`ramp-kits/rl_simulator`, [`reference`]),
//! which differs in the MAR window, in how RMAR's CI pools seeds, and in MRCP's smoothing
//! and count.

/// MAR: mean of MR over epochs τ ≥ N/2 (1-based epochs, N = the number of epochs).
pub(crate) fn mar(mr: &[f64]) -> f64 {
    let n = mr.len();
    if n == 0 {
        return f64::NAN;
    }
    // Epoch τ (1-based) sits at index τ − 1.
    let from = (n / 2).saturating_sub(1);
    let tail = &mr[from..];
    tail.iter().sum::<f64>() / tail.len() as f64
}

pub(crate) fn rmar(mar: f64, mar_random: f64, mar_optimum: f64) -> f64 {
    (mar - mar_random) / (mar_optimum - mar_random)
}

/// MRCP(p): steps × the first (1-based) epoch whose centred 5-epoch running mean of MR
/// exceeds MAR_ran + p·(MAR_opt − MAR_ran); None when never reached. The running mean at an
/// epoch averages the epochs within ±2 that exist.
pub(crate) fn mrcp(
    mr: &[f64],
    steps: usize,
    p: f64,
    mar_random: f64,
    mar_optimum: f64,
) -> Option<usize> {
    let threshold = mar_random + p * (mar_optimum - mar_random);
    crate::stats::five_epoch_mean(mr)
        .iter()
        .position(|&smooth| smooth > threshold)
        .map(|i| (i + 1) * steps)
}

/// The statistics as the authors' analysis code computes them.
pub(crate) mod reference {
    /// MAR over the epochs whose 0-based id is ≥ N/2: 1-based epochs N/2 + 1 ..= N (50
    /// epochs of 100; ours takes 51).
    pub(crate) fn mar_window(mr: &[f64]) -> &[f64] {
        &mr[mr.len() / 2..]
    }

    /// RMAR and its 90 % CI with the per-epoch MRs of every seed's window pooled into one
    /// sample (ours: a CI across the seeds' RMARs), as `leaderboard.py` computes it: the
    /// normal 1.645 and numpy's default standard deviation (ddof = 0). Returns (RMAR, CI
    /// half-width), both in RMAR units.
    pub(crate) fn rmar_pooled(seeds: &[Vec<f64>], mar_random: f64, mar_optimum: f64) -> (f64, f64) {
        let pooled: Vec<f64> = seeds
            .iter()
            .flat_map(|mr| mar_window(mr).to_vec())
            .collect();
        let (mean, ci) = mean_ci_ddof0(&pooled);
        let span = mar_optimum - mar_random;
        ((mean - mar_random) / span, ci / span)
    }

    /// Mean and 1.645 · σ / √n with the population σ (numpy's `std()`); NaN for no values.
    pub(crate) fn mean_ci_ddof0(v: &[f64]) -> (f64, f64) {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        (mean, 1.645 * var.sqrt() / n.sqrt())
    }

    /// MRCP(p) counting (τ − 1)·T, with τ the first 1-based epoch whose centred 5-epoch
    /// running mean exceeds the threshold (strictly), the mean taken as a zero-padded
    /// convolution (numpy's `convolve(mr, ones(5) / 5, mode="same")`: the first and last two
    /// epochs are divided by 5 whatever exists). Ours counts τ·T and averages what exists.
    /// Over seeds the code takes the mean and the ddof-0 CI of all seeds, so one seed that
    /// never gets there makes the mean infinite.
    pub(crate) fn mrcp(
        mr: &[f64],
        steps: usize,
        p: f64,
        mar_random: f64,
        mar_optimum: f64,
    ) -> Option<usize> {
        let threshold = mar_random + p * (mar_optimum - mar_random);
        (0..mr.len())
            .position(|i| {
                let window = &mr[i.saturating_sub(2)..(i + 3).min(mr.len())];
                window.iter().sum::<f64>() / 5.0 > threshold
            })
            .map(|i| i * steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::system::acrobot::{MAR_OPTIMUM, MAR_RANDOM};

    #[test]
    fn mar_averages_the_second_half() {
        // N = 4: epochs τ ≥ 2 → MR[1..] (1-based epochs 2, 3, 4).
        assert_eq!(mar(&[0.0, 1.0, 2.0, 3.0]), 2.0);
        // N = 100: epochs 50..=100 → 51 values.
        let mr: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(mar(&mr), (50..=100).map(f64::from).sum::<f64>() / 51.0);
    }

    #[test]
    fn the_reference_code_takes_fifty_epochs_pools_seeds_and_pads_with_zeros() {
        // N = 100: 0-based ids 50..=99, i.e. 1-based epochs 51..=100.
        let mr: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(reference::mar_window(&mr).len(), 50);
        assert_eq!(reference::mar_window(&mr)[0], 51.0);
        // Two seeds of 4 epochs: windows [3, 4] and [5, 7] pooled → mean 4.75 over 4 values,
        // population sd √(((−1.75)² + (−0.75)² + 0.25² + 2.25²)/4) = √(8.75/4).
        let (r, ci) = reference::rmar_pooled(
            &[vec![0.0, 0.0, 3.0, 4.0], vec![0.0, 0.0, 5.0, 7.0]],
            1.0,
            3.0,
        );
        assert!((r - (4.75 - 1.0) / 2.0).abs() < 1e-15);
        let expected = 1.645 * (8.75f64 / 4.0).sqrt() / 2.0 / 2.0;
        assert!((ci - expected).abs() < 1e-15);
        // Zero padding: the step at epoch 6 of the test above crosses at epoch 7 with ours;
        // the reference mean is the same inside, so τ = 7 and it counts (7 − 1)·T.
        let thr_mr = [0.1, 0.1, 0.1, 0.1, 0.1, 2.0, 2.0, 2.0, 2.0, 2.0];
        assert_eq!(
            reference::mrcp(&thr_mr, 200, 0.7, MAR_RANDOM, MAR_OPTIMUM),
            Some(6 * 200)
        );
        // At the start, two high epochs are divided by 5, not 3: (3 + 3 + 0.1)/5 = 1.22 is
        // below the threshold (ours reached it at epoch 1).
        assert_eq!(
            reference::mrcp(
                &[3.0, 3.0, 0.1, 0.1, 0.1],
                200,
                0.7,
                MAR_RANDOM,
                MAR_OPTIMUM
            ),
            None
        );
    }

    #[test]
    fn rmar_is_zero_at_random_and_one_at_optimum() {
        assert_eq!(rmar(MAR_RANDOM, MAR_RANDOM, MAR_OPTIMUM), 0.0);
        assert!((rmar(MAR_OPTIMUM, MAR_RANDOM, MAR_OPTIMUM) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn mrcp_finds_the_first_smoothed_crossing_or_never() {
        let thr = MAR_RANDOM + 0.7 * (MAR_OPTIMUM - MAR_RANDOM); // ≈ 1.4945
                                                                 // A step from 0.1 to 2.0 at epoch 6 (1-based): the centred mean at epoch 5 is
                                                                 // (0.1·3 + 2·2)/5 = 0.86, at epoch 6 (0.1·2 + 2·3)/5 = 1.24, at epoch 7 1.62 > thr.
        let mr = [0.1, 0.1, 0.1, 0.1, 0.1, 2.0, 2.0, 2.0, 2.0, 2.0];
        assert!(thr > 1.24 && thr < 1.62);
        assert_eq!(mrcp(&mr, 200, 0.7, MAR_RANDOM, MAR_OPTIMUM), Some(7 * 200));
        assert_eq!(mrcp(&[0.1; 20], 200, 0.7, MAR_RANDOM, MAR_OPTIMUM), None);
        // The window shrinks at the edges: a high first epoch alone does not count…
        assert_eq!(
            mrcp(
                &[3.0, 0.1, 0.1, 0.1, 0.1],
                200,
                0.7,
                MAR_RANDOM,
                MAR_OPTIMUM
            ),
            None
        );
        // …but two high ones at the start do ((3+3+0.1)/3 > thr at epoch 1).
        assert_eq!(
            mrcp(
                &[3.0, 3.0, 0.1, 0.1, 0.1],
                200,
                0.7,
                MAR_RANDOM,
                MAR_OPTIMUM
            ),
            Some(200)
        );
    }
}
