//! Dynamic metrics of an MBRL run: MR per epoch, MAR, RMAR and MRCP(70).
//!
//! The reference scores (MAR_ran, MAR_opt) belong to each system's spec.

/// MAR: mean of MR over epochs τ ≥ N/2 (1-based epochs, N = the number of epochs).
pub fn mar(mr: &[f64]) -> f64 {
    let n = mr.len();
    if n == 0 {
        return f64::NAN;
    }
    // Epoch τ (1-based) sits at index τ − 1.
    let from = (n / 2).saturating_sub(1);
    let tail = &mr[from..];
    tail.iter().sum::<f64>() / tail.len() as f64
}

pub fn rmar(mar: f64, mar_random: f64, mar_optimum: f64) -> f64 {
    (mar - mar_random) / (mar_optimum - mar_random)
}

/// MRCP(p): steps × the first (1-based) epoch whose centred 5-epoch running mean of MR
/// exceeds MAR_ran + p·(MAR_opt − MAR_ran); None when never reached. The running mean at an
/// epoch averages the epochs within ±2 that exist.
pub fn mrcp(mr: &[f64], steps: usize, p: f64, mar_random: f64, mar_optimum: f64) -> Option<usize> {
    let threshold = mar_random + p * (mar_optimum - mar_random);
    crate::stats::five_epoch_mean(mr)
        .iter()
        .position(|&smooth| smooth > threshold)
        .map(|i| (i + 1) * steps)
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
