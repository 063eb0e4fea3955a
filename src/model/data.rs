//! Training data for system models: transitions cut from traces, the paper's feature
//! extractor (driven by the observables' kinds in the system's spec), and standardisation.

use anyhow::{bail, Result};

use crate::system::{ObservableKind, System, SystemSpec};
use crate::trace::Trace;

/// (observation, action) → next observation, never across an episode boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct Transitions {
    /// The system the transitions are of, resolved once where they are made.
    pub system: &'static dyn System,
    /// d: the system's observation dimension (width of a row of `observations` and `next`).
    pub observation_dim: usize,
    /// n × d, row-major.
    pub observations: Vec<f64>,
    /// n × action_dim, row-major: the index of a discrete action, the values of a box action.
    pub actions: Vec<f64>,
    /// Width of a row of `actions` (1 for a discrete action).
    pub action_dim: usize,
    /// n × d, row-major.
    pub next: Vec<f64>,
    /// Episode index of each transition (for per-episode cross-validation).
    pub episode: Vec<u32>,
    /// Step of each transition within its episode.
    pub step: Vec<u32>,
    /// Content hash of the trace the transitions come from.
    pub source_hash: String,
}

impl Transitions {
    /// Every transition of every episode of `trace`, in order; an error when it holds none.
    pub fn from_trace(trace: &Trace) -> Result<Self> {
        let system = trace.system();
        let d = system.observation_dim();
        let mut t = Transitions {
            system,
            observation_dim: d,
            observations: vec![],
            actions: vec![],
            action_dim: system.spec().action_dim(),
            next: vec![],
            episode: vec![],
            step: vec![],
            source_hash: trace.content_hash(),
        };
        for e in &trace.episodes {
            for (s, a) in e.actions.iter().enumerate() {
                t.observations.extend_from_slice(&e.observations[s]);
                t.next.extend_from_slice(&e.observations[s + 1]);
                t.actions.extend_from_slice(a);
                t.episode.push(e.index);
                t.step.push(s as u32);
            }
        }
        if t.is_empty() {
            bail!("the trace holds no transitions");
        }
        Ok(t)
    }

    /// The number of transitions n.
    pub fn len(&self) -> usize {
        self.episode.len()
    }
    /// No transitions at all.
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }
    /// The action of transition i (`action_dim` values).
    pub fn action(&self, i: usize) -> &[f64] {
        &self.actions[i * self.action_dim..(i + 1) * self.action_dim]
    }
    /// The observation transition i starts from (d values).
    pub fn observation(&self, i: usize) -> &[f64] {
        &self.observations[i * self.observation_dim..(i + 1) * self.observation_dim]
    }
    /// The observation transition i leads to (d values).
    pub fn next_observation(&self, i: usize) -> &[f64] {
        &self.next[i * self.observation_dim..(i + 1) * self.observation_dim]
    }

    /// The transitions at `rows`, in that order (rows may repeat: bootstrap resamples).
    pub fn select(&self, rows: &[usize]) -> Transitions {
        let d = self.observation_dim;
        let mut t = Transitions {
            system: self.system,
            observation_dim: d,
            observations: Vec::with_capacity(rows.len() * d),
            actions: Vec::with_capacity(rows.len() * self.action_dim),
            action_dim: self.action_dim,
            next: Vec::with_capacity(rows.len() * d),
            episode: Vec::with_capacity(rows.len()),
            step: Vec::with_capacity(rows.len()),
            source_hash: self.source_hash.clone(),
        };
        for &i in rows {
            t.observations.extend_from_slice(self.observation(i));
            t.next.extend_from_slice(self.next_observation(i));
            t.actions.extend_from_slice(self.action(i));
            t.episode.push(self.episode[i]);
            t.step.push(self.step[i]);
        }
        t
    }

    /// The distinct episode indices, in order of first appearance.
    pub fn episodes(&self) -> Vec<u32> {
        let mut seen = vec![];
        for &e in &self.episode {
            if seen.last() != Some(&e) && !seen.contains(&e) {
                seen.push(e);
            }
        }
        seen
    }

    /// Rows whose episode is (or, with `keep = false`, is not) in `episodes`.
    pub fn rows_of_episodes(&self, episodes: &[u32], keep: bool) -> Vec<usize> {
        (0..self.len())
            .filter(|&i| episodes.contains(&self.episode[i]) == keep)
            .collect()
    }
}

/// Width of the feature vector s_t (including the action) for a system.
pub(crate) fn feature_dim(spec: &SystemSpec) -> usize {
    let observed: usize = spec
        .observables
        .iter()
        .map(|o| match o.kind {
            ObservableKind::Angle => 3,
            _ => 1,
        })
        .sum();
    observed + spec.action_dim()
}

/// The paper's features, by observable kind: an `angle` θ gives [θ, sin θ, cos θ], any other
/// kind its value; then the action (a discrete index as a number, the values of a box). Raw
/// Acrobot: [θ1, sin θ1, cos θ1, θ2, sin θ2, cos θ2, θ̇1, θ̇2, a]. Appends to `out`.
pub(crate) fn push_features(
    spec: &SystemSpec,
    observation: &[f64],
    action: &[f64],
    out: &mut Vec<f64>,
) {
    for (o, &v) in spec.observables.iter().zip(observation) {
        match o.kind {
            ObservableKind::Angle => out.extend_from_slice(&[v, v.sin(), v.cos()]),
            _ => out.push(v),
        }
    }
    out.extend_from_slice(action);
}

/// The number of rows in a batch of (observation, action) pairs, checking that both hold the
/// same number of rows for the system's observation and action dimensions.
pub(crate) fn batch_rows(
    spec: &SystemSpec,
    observations: &[f64],
    actions: &[f64],
    d: usize,
) -> Result<usize> {
    let da = spec.action_dim();
    let n = observations.len() / d.max(1);
    if observations.len() != n * d || actions.len() != n * da {
        bail!(
            "{} observation values (dimension {d}) for {} action values (dimension {da})",
            observations.len(),
            actions.len()
        );
    }
    Ok(n)
}

/// Feature rows (n × feature_dim) for many (observation, action) pairs.
pub(crate) fn features(
    spec: &SystemSpec,
    observations: &[f64],
    actions: &[f64],
    d: usize,
) -> Vec<f64> {
    let (n, da) = (observations.len() / d, spec.action_dim());
    let mut out = Vec::with_capacity(n * feature_dim(spec));
    for i in 0..n {
        push_features(
            spec,
            &observations[i * d..(i + 1) * d],
            &actions[i * da..(i + 1) * da],
            &mut out,
        );
    }
    out
}

/// Refuses data whose binary or categorical observables hold anything but their class codes
/// (0..n), naming the observable and the first bad transition: the class heads would
/// otherwise train on a label that does not exist.
pub(crate) fn check_class_codes(spec: &SystemSpec, data: &Transitions) -> Result<()> {
    let d = data.observation_dim;
    for (j, o) in spec.observables.iter().enumerate() {
        let Some(n) = o.kind.classes() else { continue };
        for i in 0..data.len() {
            for v in [data.observations[i * d + j], data.next[i * d + j]] {
                if !o.kind.holds_code(v) {
                    bail!(
                        "observable '{}' is {} (codes 0..{}), but transition {i} (episode {}, step {}) holds {v}",
                        o.name,
                        o.kind.label(),
                        n - 1,
                        data.episode[i],
                        data.step[i]
                    );
                }
            }
        }
    }
    Ok(())
}

/// Per observable, the number of classes of a discrete one and 0 for a real or angle one:
/// what the nets need to give each dimension its head.
pub(crate) fn target_classes(spec: &SystemSpec) -> Vec<u32> {
    spec.observables
        .iter()
        .map(|o| o.kind.classes().unwrap_or(0))
        .collect()
}

/// Column means and standard deviations (ddof 0) of a row-major matrix; constant columns get
/// a standard deviation of 1 so that they pass through unscaled.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Standardizer {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl Standardizer {
    pub(crate) fn fit(rows: &[f64], width: usize) -> Self {
        let n = (rows.len() / width).max(1) as f64;
        let mut mean = vec![0.0; width];
        for r in rows.chunks(width) {
            for (m, v) in mean.iter_mut().zip(r) {
                *m += v / n;
            }
        }
        let mut var = vec![0.0; width];
        for r in rows.chunks(width) {
            for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
                *s += (v - m) * (v - m) / n;
            }
        }
        let std = var
            .into_iter()
            .map(|v| if v.sqrt() > 1e-12 { v.sqrt() } else { 1.0 })
            .collect();
        Standardizer { mean, std }
    }

    /// Mean 0 and standard deviation 1 for every column: values pass through unchanged.
    pub(crate) fn identity(width: usize) -> Self {
        Standardizer {
            mean: vec![0.0; width],
            std: vec![1.0; width],
        }
    }

    /// Leaves the columns marked in `keep` unscaled (mean 0, standard deviation 1): class codes
    /// stay the labels that the class heads are trained on and sample.
    pub(crate) fn pass_through(mut self, keep: &[bool]) -> Self {
        for (j, &k) in keep.iter().enumerate() {
            if k {
                self.mean[j] = 0.0;
                self.std[j] = 1.0;
            }
        }
        self
    }

    pub(crate) fn apply(&self, rows: &[f64]) -> Vec<f32> {
        let w = self.mean.len();
        rows.iter()
            .enumerate()
            .map(|(i, v)| ((v - self.mean[i % w]) / self.std[i % w]) as f32)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::system;

    #[test]
    fn standardizer_centres_and_scales() {
        let rows = [1.0, 5.0, 3.0, 5.0];
        let s = Standardizer::fit(&rows, 2);
        assert_eq!(s.mean, vec![2.0, 5.0]);
        assert_eq!(s.std, vec![1.0, 1.0]);
        assert_eq!(s.apply(&rows), vec![-1.0, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn raw_features_follow_the_paper() {
        let mut out = vec![];
        let spec = system::acrobot::Acrobot.spec();
        push_features(spec, &[0.5, -1.0, 2.0, 3.0], &[2.0], &mut out);
        assert_eq!(feature_dim(system::acrobot::Acrobot.spec()), 9);
        assert_eq!(feature_dim(system::acrobot::AcrobotSincos.spec()), 7);
        assert_eq!(feature_dim(system::pendulum::Pendulum.spec()), 4);
        assert_eq!(out.len(), 9);
        assert_eq!(out[0], 0.5);
        assert_eq!(out[1], 0.5f64.sin());
        assert_eq!(out[5], (-1.0f64).cos());
        assert_eq!(out[8], 2.0);
    }
}
