//! The small statistics every report shares: sample mean and standard deviation, the 90 %
//! confidence half-width the paper's tables print, and the centred 5-epoch running mean of
//! its learning curves.

/// Mean and sample standard deviation (ddof 1; 0 for fewer than two values).
pub(crate) fn sample_mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n.max(1.0);
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

/// Mean by compensated (Kahan) summation, `None` for no values: what polars' group-by mean
/// computes, so the report tables read the same numbers bit for bit as when polars' query
/// engine aggregated them.
pub(crate) fn kahan_mean(v: &[f64]) -> Option<f64> {
    match v {
        [] => None,
        [one] => Some(*one),
        _ => {
            let (mut sum, mut err) = (0.0f64, 0.0f64);
            for x in v {
                let y = x - err;
                let next = sum + y;
                let next_err = (next - sum) - y;
                sum = next;
                // As polars: an infinite error term would turn the sum into NaN (inf - inf).
                if next_err.is_finite() {
                    err = next_err;
                }
            }
            Some(sum / v.len() as f64)
        }
    }
}

/// Sample standard deviation (ddof 1) by Welford's online update, `None` for fewer than two
/// values: polars' group-by `std(1)`, to the bit.
pub(crate) fn welford_std(v: &[f64]) -> Option<f64> {
    if v.len() < 2 {
        return None;
    }
    let (mut mean, mut m2) = (0.0f64, 0.0f64);
    for (i, x) in v.iter().enumerate() {
        let delta = x - mean;
        mean += delta / (i + 1) as f64;
        m2 += delta * (x - mean);
    }
    Some((m2 / (v.len() - 1) as f64).sqrt())
}

/// 90 % Gaussian confidence half-width of a mean over `n` values with sample std `std`.
pub(crate) fn ci90(std: f64, n: usize) -> f64 {
    if n < 2 || !std.is_finite() {
        return 0.0;
    }
    1.645 * std / (n as f64).sqrt()
}

/// 90 % two-sided Student-t half-width of a mean over `n` values with sample std `std`
/// (t quantile 0.95 at n − 1 degrees of freedom); None for fewer than two values. For
/// paired differences over a few dozen episodes, where the Gaussian 1.645 of [`ci90`] would
/// be ~3 % (at 30) to 4× (at 2) too narrow.
pub(crate) fn t_ci90(std: f64, n: usize) -> Option<f64> {
    use statrs::distribution::{ContinuousCDF, StudentsT};
    if n < 2 || !std.is_finite() {
        return None;
    }
    let t = StudentsT::new(0.0, 1.0, (n - 1) as f64)
        .ok()?
        .inverse_cdf(0.95);
    Some(t * std / (n as f64).sqrt())
}

/// Centred running mean over `±half` neighbours; near the ends it averages the neighbours
/// that exist (the window shrinks rather than padding with zeros).
pub(crate) fn centred_running_mean(v: &[f64], half: usize) -> Vec<f64> {
    (0..v.len())
        .map(|i| {
            let window = &v[i.saturating_sub(half)..=(i + half).min(v.len() - 1)];
            window.iter().sum::<f64>() / window.len() as f64
        })
        .collect()
}

/// The paper's learning-curve smoothing: a centred 5-epoch running mean.
pub(crate) fn five_epoch_mean(v: &[f64]) -> Vec<f64> {
    centred_running_mean(v, 2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_and_ci_by_hand() {
        // [1, 2, 3, 4]: mean 2.5, ddof-1 variance (2.25 + 0.25 + 0.25 + 2.25) / 3 = 5/3.
        let (m, s) = sample_mean_std(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((s - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert!((ci90(2.0, 4) - 1.645).abs() < 1e-15);
        assert_eq!(ci90(2.0, 1), 0.0);
    }

    #[test]
    fn student_t_half_width_matches_the_closed_forms() {
        // One degree of freedom is Cauchy: t_0.95 = tan(0.45 π); two have
        // t_p = (2p − 1) / sqrt(2 p (1 − p)).
        let one = (0.45 * std::f64::consts::PI).tan();
        let two = 0.9 / (2.0 * 0.95 * 0.05f64).sqrt();
        assert!((t_ci90(2.0f64.sqrt(), 2).unwrap() - one).abs() < 1e-6);
        assert!((t_ci90(3.0f64.sqrt(), 3).unwrap() - two).abs() < 1e-6);
        // Many values: the Gaussian quantile 1.6449.
        assert!((t_ci90(1.0, 1_000_001).unwrap() * 1000.0 - 1.6449).abs() < 1e-3);
        assert_eq!(t_ci90(1.0, 1), None);
    }

    #[test]
    fn running_mean_shrinks_at_the_ends() {
        let v = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0];
        // Index 0 averages 0, 10, 20; index 2 averages 0..=40; index 5 averages 30, 40, 50.
        assert_eq!(
            five_epoch_mean(&v),
            vec![10.0, 15.0, 20.0, 30.0, 35.0, 40.0]
        );
    }
}

/// A byte count for messages: GiB from 1 GiB up, MiB below.
pub(crate) fn size_text(bytes: u64) -> String {
    const MIB: f64 = (1u64 << 20) as f64;
    let mib = bytes as f64 / MIB;
    if mib >= 1024.0 {
        format!("{:.1} GiB", mib / 1024.0)
    } else {
        format!("{mib:.1} MiB")
    }
}
