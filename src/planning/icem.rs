//! iCEM (Pinneri et al. 2020): the cross-entropy method with temporally correlated
//! (coloured) noise, a shrinking population, elites kept between iterations and shifted to
//! the next time step, and the best sequence seen executed. It searches the box of
//! [`Relaxation`], so discrete action spaces are planned in their continuous relaxation.

use anyhow::Result;

use super::noise::{standard_normal, ColouredNoise};
use super::{Planner, Relaxation, Sequence, WarmStart};

/// Elites K per iteration (the iCEM paper's 10), at most half of the population.
const ELITES: usize = 10;
/// Population decay γ: iteration i samples N·γ^(−i) sequences, at least 2K (iCEM paper).
const DECAY: f64 = 1.25;
/// Fraction ξ of the elites carried to the next iteration and, shifted, to the next step.
const KEEP_FRACTION: f64 = 0.3;
/// Momentum α of the mean and standard deviation updates (iCEM paper's 0.1).
const MOMENTUM: f64 = 0.1;
/// Initial standard deviation in the box's normalised units [−1, 1] (iCEM paper's 0.5).
const INITIAL_STD: f64 = 0.5;

/// The population of iteration `i` for an initial population `n` and `elites` elites.
pub(super) fn population(n: usize, elites: usize, i: usize) -> usize {
    ((n as f64 / DECAY.powi(i as i32)).round() as usize).max(2 * elites)
}

/// The elite size for an initial population `n`.
pub(super) fn elites(n: usize) -> usize {
    ELITES.min(n / 2).max(1)
}

impl Planner<'_> {
    /// One iCEM planning step from `observation`: the best sequence seen (as actions) and its
    /// particle-mean path. The shifted mean and kept elites are left for the next step.
    pub(super) fn icem(
        &mut self,
        observation: &[f64],
        relaxation: &Relaxation,
    ) -> Result<(Sequence, Vec<Vec<f64>>)> {
        let da = relaxation.dim();
        let horizon = self.spec.horizon;
        let dim = horizon * da;
        let k = elites(self.spec.sequences);
        let keep = ((KEEP_FRACTION * k as f64).round() as usize).min(k);
        let noise = ColouredNoise::new(horizon, self.spec.beta);
        let (mut mean, mut carried) = match self.warm.take() {
            Some(WarmStart::Icem { mean, elites }) => (mean, elites),
            _ => (vec![0.0; dim], vec![]),
        };
        let mut std = vec![INITIAL_STD; dim];
        let mut best: Option<(f64, Vec<f64>, Vec<Vec<f64>>)> = None;
        let mut elite_set: Vec<Vec<f64>> = vec![];
        for i in 0..self.spec.iterations {
            let n = population(self.spec.sequences, k, i);
            let mut population: Vec<Vec<f64>> = (0..n)
                .map(|_| {
                    // Noise is coloured along time, independently per action dimension.
                    let series: Vec<Vec<f64>> =
                        (0..da).map(|_| noise.draw(&mut self.rng)).collect();
                    (0..dim)
                        .map(|j| {
                            let (t, d) = (j / da, j % da);
                            (mean[j] + std[j] * series[d][t]).clamp(-1.0, 1.0)
                        })
                        .collect()
                })
                .collect();
            if i == 0 {
                population.append(&mut carried);
            } else {
                population.extend(elite_set.iter().take(keep).cloned());
            }
            if i + 1 == self.spec.iterations {
                // The mean itself is a candidate in the last iteration (iCEM paper).
                population.push(mean.clone());
            }
            let actions: Vec<Sequence> = population
                .iter()
                .map(|u| relaxation.to_actions(u))
                .collect();
            let (scores, paths) = self.evaluate(observation, &actions)?;
            self.evaluated += actions.len();
            let mut order: Vec<usize> = (0..population.len()).collect();
            order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
            let top = order[0];
            if best.as_ref().is_none_or(|b| scores[top] > b.0) {
                best = Some((scores[top], population[top].clone(), paths[top].clone()));
            }
            elite_set = order[..k.min(order.len())]
                .iter()
                .map(|&j| population[j].clone())
                .collect();
            for j in 0..dim {
                let m = elite_set.iter().map(|e| e[j]).sum::<f64>() / elite_set.len() as f64;
                let var = elite_set.iter().map(|e| (e[j] - m).powi(2)).sum::<f64>()
                    / elite_set.len() as f64;
                mean[j] = MOMENTUM * mean[j] + (1.0 - MOMENTUM) * m;
                std[j] = MOMENTUM * std[j] + (1.0 - MOMENTUM) * var.sqrt();
            }
        }
        // Shift by one step for the next planning step; the new last step starts at the
        // box's centre (the mean) or a fresh initial draw (the kept elites).
        let shift = |u: &[f64], last: Vec<f64>| -> Vec<f64> {
            u[da..].iter().copied().chain(last).collect()
        };
        let next_mean = shift(&mean, vec![0.0; da]);
        let next_elites = elite_set
            .iter()
            .take(keep)
            .map(|e| {
                let last = (0..da)
                    .map(|_| (INITIAL_STD * standard_normal(&mut self.rng)).clamp(-1.0, 1.0))
                    .collect();
                shift(e, last)
            })
            .collect();
        self.warm = Some(WarmStart::Icem {
            mean: next_mean,
            elites: next_elites,
        });
        let (_, u, path) = best.expect("at least one iteration");
        Ok((relaxation.to_actions(&u), path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_population_shrinks_by_the_decay_down_to_twice_the_elites() {
        let k = elites(100);
        assert_eq!(k, 10);
        let sizes: Vec<usize> = (0..5).map(|i| population(100, k, i)).collect();
        assert_eq!(sizes, vec![100, 80, 64, 51, 41]);
        assert_eq!(population(30, elites(30), 3), 20);
        assert_eq!(elites(3), 1);
    }
}
