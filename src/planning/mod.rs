//! Planners over discrete actions: random shooting and the cross-entropy method, planning
//! through a learned system model or through the true dynamics, re-planning every step.

use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::model::{MixtureColumn, ModelSpec, SystemModel, Transitions};
use crate::policy::Policy;
use crate::system::{State, System};

/// The true dynamics as a (deterministic) system model: planning on it is planning on the
/// real system, through the same code path as a learned model.
pub struct TrueDynamics {
    system: &'static dyn System,
    spec: ModelSpec,
}

impl TrueDynamics {
    pub fn new(system: &'static dyn System) -> Self {
        let mut spec = ModelSpec::parse("darnn_det", &[]).expect("preset");
        spec.name = "true-dynamics".into();
        TrueDynamics { system, spec }
    }
}

impl SystemModel for TrueDynamics {
    fn spec(&self) -> &ModelSpec {
        &self.spec
    }
    fn system(&self) -> &str {
        self.system.name()
    }
    fn observation_dim(&self) -> usize {
        self.system.observation_dim()
    }
    fn is_deterministic(&self) -> bool {
        true
    }
    fn predictive(&self, _data: &Transitions) -> Result<Option<Vec<MixtureColumn>>> {
        Ok(None)
    }
    fn teacher_forced_mean(&self, data: &Transitions) -> Result<Vec<f64>> {
        self.predict_mean(&data.observations, &data.actions)
    }
    fn predict_mean(&self, observations: &[f64], actions: &[u8]) -> Result<Vec<f64>> {
        let d = self.observation_dim();
        let mut states: Vec<State> = observations
            .chunks(d)
            .map(|o| self.system.state_from_observation(o))
            .collect();
        let acts: Vec<usize> = actions.iter().map(|&a| a as usize).collect();
        self.system.step_batch(&mut states, &acts);
        let mut out = vec![0.0; observations.len()];
        for (s, o) in states.iter().zip(out.chunks_mut(d)) {
            self.system.observe(s, o);
        }
        Ok(out)
    }
    fn sample(&self, observations: &[f64], actions: &[u8]) -> Result<Vec<f64>> {
        self.predict_mean(observations, actions)
    }
    fn save(&self, _path: &std::path::Path) -> Result<()> {
        bail!("the true dynamics are not a model file")
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    RandomShooting,
    Cem,
}

/// A planner's settings, parsed from `rs:100`, `cem:500`, `true-rs:100`, `true-cem:500`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerSpec {
    pub method: Method,
    /// Sequences evaluated per planning step (CEM: over all its iterations).
    pub sequences: usize,
    pub horizon: usize,
    /// Plan on the true dynamics instead of a model.
    pub on_true_dynamics: bool,
    pub cem_iterations: usize,
    pub cem_elite: usize,
    pub cem_smoothing: f64,
}

impl PlannerSpec {
    pub fn parse(name: &str) -> Result<Self> {
        let (on_true, rest) = match name.strip_prefix("true-") {
            Some(r) => (true, r),
            None => (false, name),
        };
        let (method, n) = rest.split_once(':').with_context(|| {
            format!("unknown planner '{name}' (known: rs:N, cem:N, true-rs:N, true-cem:N)")
        })?;
        let method = match method {
            "rs" => Method::RandomShooting,
            "cem" => Method::Cem,
            _ => bail!("unknown planner '{name}' (known: rs:N, cem:N, true-rs:N, true-cem:N)"),
        };
        let sequences: usize = n.parse().ok().filter(|&n| n >= 1).with_context(|| {
            format!("planner '{name}': the number of sequences must be a positive integer")
        })?;
        let spec = PlannerSpec {
            method,
            sequences,
            horizon: 10,
            on_true_dynamics: on_true,
            cem_iterations: 5,
            cem_elite: 50,
            cem_smoothing: 0.1,
        };
        if method == Method::Cem && sequences < spec.cem_iterations {
            bail!(
                "planner '{name}': CEM needs at least {} sequences",
                spec.cem_iterations
            );
        }
        Ok(spec)
    }

    pub fn name(&self) -> String {
        let m = match self.method {
            Method::RandomShooting => "rs",
            Method::Cem => "cem",
        };
        format!(
            "{}{m}:{}",
            if self.on_true_dynamics { "true-" } else { "" },
            self.sequences
        )
    }
}

/// A planner bound to the model it plans with; usable as a recording policy.
pub struct Planner<'a> {
    pub spec: PlannerSpec,
    model: &'a dyn SystemModel,
    system: &'static dyn System,
    particles: usize,
    rng: ChaCha8Rng,
    /// Seconds of each planning step so far (for latency statistics).
    pub latencies: Vec<f64>,
    /// With `keep_plans`, every step's (observation, predicted mean trajectory of the chosen
    /// sequence, its actions), for debugging logs.
    pub keep_plans: bool,
    pub plans: Vec<(Vec<f64>, Vec<Vec<f64>>, Vec<u8>)>,
}

impl<'a> Planner<'a> {
    pub fn new(spec: PlannerSpec, model: &'a dyn SystemModel, system: &'static dyn System) -> Self {
        // Deterministic models give identical particles: one is enough.
        let particles = if model.is_deterministic() { 1 } else { 5 };
        Planner {
            spec,
            model,
            system,
            particles,
            rng: ChaCha8Rng::seed_from_u64(0),
            latencies: vec![],
            keep_plans: false,
            plans: vec![],
        }
    }

    /// Returns for each sequence the mean over particles of its summed rewards, and the
    /// particle-mean trajectory of each sequence.
    fn evaluate(
        &self,
        observation: &[f64],
        sequences: &[Vec<u8>],
    ) -> Result<(Vec<f64>, Vec<Vec<Vec<f64>>>)> {
        let d = observation.len();
        let p = self.particles;
        let rows = sequences.len() * p;
        let mut obs: Vec<f64> = observation.iter().copied().cycle().take(rows * d).collect();
        let mut totals = vec![0.0; sequences.len()];
        let mut mean_paths = vec![vec![]; sequences.len()];
        for h in 0..self.spec.horizon {
            let actions: Vec<u8> = sequences
                .iter()
                .flat_map(|s| std::iter::repeat_n(s[h], p))
                .collect();
            obs = if self.model.is_deterministic() {
                self.model.predict_mean(&obs, &actions)?
            } else {
                self.model.sample(&obs, &actions)?
            };
            for (i, path) in mean_paths.iter_mut().enumerate() {
                let mut mean = vec![0.0; d];
                for k in 0..p {
                    let row = &obs[(i * p + k) * d..(i * p + k + 1) * d];
                    totals[i] += self.system.reward(row) / p as f64;
                    for (m, v) in mean.iter_mut().zip(row) {
                        *m += v / p as f64;
                    }
                }
                path.push(mean);
            }
        }
        Ok((totals, mean_paths))
    }

    fn random_sequences(&mut self, n: usize) -> Vec<Vec<u8>> {
        let a = self.system.action_count();
        (0..n)
            .map(|_| {
                (0..self.spec.horizon)
                    .map(|_| self.rng.random_range(0..a) as u8)
                    .collect()
            })
            .collect()
    }

    /// The first action of the best sequence found from `observation`.
    pub fn plan(&mut self, observation: &[f64]) -> Result<usize> {
        let started = Instant::now();
        let (best, path) = match self.spec.method {
            Method::RandomShooting => {
                let seqs = self.random_sequences(self.spec.sequences);
                let (scores, paths) = self.evaluate(observation, &seqs)?;
                let i = argmax(&scores);
                (seqs[i].clone(), paths[i].clone())
            }
            Method::Cem => self.cem(observation)?,
        };
        self.latencies.push(started.elapsed().as_secs_f64());
        let first = best[0] as usize;
        if self.keep_plans {
            self.plans.push((observation.to_vec(), path, best));
        }
        Ok(first)
    }

    fn cem(&mut self, observation: &[f64]) -> Result<(Vec<u8>, Vec<Vec<f64>>)> {
        let a = self.system.action_count();
        let (l, per_iter) = (
            self.spec.horizon,
            self.spec.sequences / self.spec.cem_iterations,
        );
        // An elite as large as the population would select nothing: keep at most half.
        let elite = self.spec.cem_elite.min(per_iter / 2).max(1);
        let mut probs = vec![vec![1.0 / a as f64; a]; l];
        let mut best: Option<(f64, Vec<u8>, Vec<Vec<f64>>)> = None;
        for _ in 0..self.spec.cem_iterations {
            let seqs: Vec<Vec<u8>> = (0..per_iter)
                .map(|_| {
                    probs
                        .iter()
                        .map(|p| categorical(&mut self.rng, p) as u8)
                        .collect()
                })
                .collect();
            let (scores, paths) = self.evaluate(observation, &seqs)?;
            let mut order: Vec<usize> = (0..seqs.len()).collect();
            order.sort_by(|&i, &j| scores[j].total_cmp(&scores[i]).then(i.cmp(&j)));
            if best.as_ref().is_none_or(|b| scores[order[0]] > b.0) {
                best = Some((
                    scores[order[0]],
                    seqs[order[0]].clone(),
                    paths[order[0]].clone(),
                ));
            }
            for (h, p) in probs.iter_mut().enumerate() {
                let mut freq = vec![0.0; a];
                for &i in &order[..elite] {
                    freq[seqs[i][h] as usize] += 1.0 / elite as f64;
                }
                for (old, new) in p.iter_mut().zip(freq) {
                    *old = self.spec.cem_smoothing * *old + (1.0 - self.spec.cem_smoothing) * new;
                }
            }
        }
        let (_, seq, path) = best.expect("at least one iteration");
        Ok((seq, path))
    }
}

fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

fn categorical(rng: &mut ChaCha8Rng, p: &[f64]) -> usize {
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (i, w) in p.iter().enumerate() {
        acc += w;
        if u < acc {
            return i;
        }
    }
    p.len() - 1
}

impl Policy for Planner<'_> {
    fn name(&self) -> String {
        self.spec.name()
    }
    fn begin_episode(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.model.reseed(crate::policy::derive_seed(seed, 7));
    }
    fn act(&mut self, observation: &[f64], _state: &State) -> Result<usize> {
        self.plan(observation)
    }
}

/// p50 and p95 of latencies (seconds).
pub fn latency_percentiles(latencies: &[f64]) -> (f64, f64) {
    if latencies.is_empty() {
        return (0.0, 0.0);
    }
    let mut v = latencies.to_vec();
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.95))
}

/// Runs `f` with the policy `name`: `random`, a planner on a saved model (`rs:N`, `cem:N`
/// with `model`), or a planner on the true dynamics (`true-rs:N`, `true-cem:N`).
pub fn with_policy<R>(
    system: &'static dyn System,
    name: &str,
    model: Option<&std::path::Path>,
    f: impl FnOnce(&mut dyn Policy) -> Result<R>,
) -> Result<R> {
    if name == "random" {
        if model.is_some() {
            bail!("--model is only for planner policies (rs:N, cem:N)");
        }
        return f(&mut crate::policy::RandomPolicy::new(system.action_count()));
    }
    let spec = PlannerSpec::parse(name).map_err(|_| {
        anyhow::anyhow!("unknown policy '{name}' (known: random, rs:N, cem:N with --model, true-rs:N, true-cem:N)")
    })?;
    if spec.on_true_dynamics {
        if model.is_some() {
            bail!("policy {name} plans on the true dynamics and takes no --model");
        }
        let truth = TrueDynamics::new(system);
        return f(&mut Planner::new(spec, &truth, system));
    }
    let path = model.with_context(|| {
        format!("policy {name} plans with a learned model: give --model models/NAME")
    })?;
    let m = crate::model::load(path)?;
    if m.system() != system.name() {
        bail!(
            "{}: a model of {}, but the system is {}",
            path.display(),
            m.system(),
            system.name()
        );
    }
    f(&mut Planner::new(spec, m.as_ref(), system))
}

pub mod recipes;
