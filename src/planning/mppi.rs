//! MPPI (Williams et al. 2017): Gaussian perturbations of a nominal plan, weighted by
//! exp((R − max R)/λ), averaged into the new nominal, whose first action is executed; the
//! nominal is shifted by one step for the next planning step. Like iCEM it searches the box of
//! [`Relaxation`] (the continuous relaxation of a discrete space).

use anyhow::Result;

use super::noise::standard_normal;
use super::{Planner, Relaxation, Sequence, WarmStart};

impl Planner<'_> {
    /// One MPPI planning step from `observation`: the updated nominal plan (as actions) and
    /// its particle-mean path.
    pub(super) fn mppi(
        &mut self,
        observation: &[f64],
        relaxation: &Relaxation,
    ) -> Result<(Sequence, Vec<Vec<f64>>)> {
        let da = relaxation.dim();
        let dim = self.spec.horizon * da;
        let mut nominal = match self.warm.take() {
            Some(WarmStart::Mppi { nominal }) => nominal,
            _ => vec![0.0; dim],
        };
        // σ is given as a fraction of each dimension's half-width, which is 1 in the box's
        // normalised units.
        let sigma = self.spec.noise;
        let lambda = self.spec.temperature;
        for _ in 0..self.spec.iterations {
            // The nominal plan itself is the first sample: with a sharp temperature MPPI then
            // never does worse than the plan it already has.
            let samples: Vec<Vec<f64>> = (0..self.spec.sequences)
                .map(|s| {
                    nominal
                        .iter()
                        .map(|&m| {
                            let e = if s == 0 {
                                0.0
                            } else {
                                sigma * standard_normal(&mut self.rng)
                            };
                            (m + e).clamp(-1.0, 1.0)
                        })
                        .collect()
                })
                .collect();
            let actions: Vec<Sequence> = samples.iter().map(|u| relaxation.to_actions(u)).collect();
            let (returns, _) = self.evaluate(observation, &actions)?;
            self.evaluated += actions.len();
            let best = returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let weights: Vec<f64> = returns
                .iter()
                .map(|r| ((r - best) / lambda).exp())
                .collect();
            let total: f64 = weights.iter().sum();
            // The weighted average of the (clipped) samples: the nominal plus the weighted
            // average of the perturbations actually applied.
            nominal = (0..dim)
                .map(|j| {
                    samples
                        .iter()
                        .zip(&weights)
                        .map(|(u, w)| u[j] * w)
                        .sum::<f64>()
                        / total
                })
                .collect();
        }
        // The executed plan's predicted path, for plan logs (one more sequence evaluated).
        let plan = relaxation.to_actions(&nominal);
        let (_, mut paths) = self.evaluate(observation, std::slice::from_ref(&plan))?;
        self.evaluated += 1;
        self.warm = Some(WarmStart::Mppi {
            nominal: nominal[da..]
                .iter()
                .copied()
                .chain(std::iter::repeat_n(0.0, da))
                .collect(),
        });
        Ok((plan, paths.swap_remove(0)))
    }
}
