//! Planners: random shooting, the cross-entropy method, iCEM and MPPI, planning through a
//! learned system model or through the true dynamics, re-planning every step. RS and CEM work
//! on the action space as it is (the paper's categorical CEM over discrete actions, a Gaussian
//! CEM clipped to a box); iCEM and MPPI search a box, a discrete space's continuous relaxation
//! (see [`Relaxation`]). Rollouts stop paying rewards once the system's termination rule fires.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::model::Dynamics;
use crate::policy::Policy;
use crate::system::{ActionSpace, Simulator, System};

/// The true dynamics of a simulator, as the planners see a model: planning on them is
/// planning on the real system, through the same code path as a learned model. They are
/// dynamics only: no density, no file.
pub struct TrueDynamics {
    system: &'static dyn Simulator,
}

impl TrueDynamics {
    /// The true dynamics of `system`.
    pub fn new(system: &'static dyn Simulator) -> Self {
        TrueDynamics { system }
    }
}

impl Dynamics for TrueDynamics {
    fn observation_dim(&self) -> usize {
        self.system.observation_dim()
    }
    fn is_deterministic(&self) -> bool {
        true
    }
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        let d = self.observation_dim();
        let mut states: Vec<f64> = observations
            .chunks(d)
            .flat_map(|o| self.system.state_from_observation(o))
            .collect();
        self.system.step_batch(&mut states, actions);
        let mut out = vec![0.0; observations.len()];
        let ds = self.system.spec().state_dim();
        for (s, o) in states.chunks(ds).zip(out.chunks_mut(d)) {
            self.system.observe(s, o);
        }
        Ok(out)
    }
    fn sample(
        &self,
        observations: &[f64],
        actions: &[f64],
        _rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        self.predict_mean(observations, actions)
    }
}

/// One planning step's record for debugging logs: the observation planned from, the
/// particle-mean trajectory of the chosen sequence, and its actions.
pub type PlanRecord = (Vec<f64>, Vec<Vec<f64>>, Vec<Vec<f64>>);

/// A planner bound to the model it plans with; usable as a recording policy.
pub struct Planner<'a> {
    /// The method and settings it plans with.
    pub spec: PlannerSpec,
    model: ModelRef<'a>,
    system: &'static dyn System,
    particles: usize,
    /// The planner's own choices (sequences, CEM draws).
    rng: ChaCha8Rng,
    /// The model's samples, a stream of their own so that the sequences drawn do not
    /// depend on how many draws the model takes.
    model_rng: ChaCha8Rng,
    /// Seconds of each planning step so far (for latency statistics).
    pub latencies: Vec<f64>,
    /// With `keep_plans`, every step's [`PlanRecord`].
    pub keep_plans: bool,
    /// The planning steps recorded so far (empty unless `keep_plans`).
    pub plans: Vec<PlanRecord>,
    /// Sequences evaluated so far (iCEM's and MPPI's budgets are not `sequences` per step).
    pub evaluated: usize,
    /// iCEM's and MPPI's plan from the previous step of this episode.
    warm: Option<WarmStart>,
}

/// The model a planner plans with: borrowed for the length of a rollout (the CLI's stages),
/// or shared, so that a planner can outlive the scope that made it (the Python package keeps
/// planners as objects of their own).
enum ModelRef<'a> {
    Borrowed(&'a dyn Dynamics),
    Shared(Arc<dyn Dynamics + 'a>),
}

impl ModelRef<'_> {
    fn get(&self) -> &dyn Dynamics {
        match self {
            ModelRef::Borrowed(m) => *m,
            ModelRef::Shared(m) => m.as_ref(),
        }
    }
}

/// An action sequence: `horizon` actions of `action_dim` values each, row-major.
type Sequence = Vec<f64>;

/// What iCEM and MPPI carry from one planning step to the next (shifted by one step).
enum WarmStart {
    Icem {
        mean: Vec<f64>,
        elites: Vec<Vec<f64>>,
    },
    Mppi {
        nominal: Vec<f64>,
    },
}

/// The box iCEM and MPPI search, in normalised units [−1, 1] per action dimension, and how
/// its points become actions: a box space's points are scaled to the box; a discrete space
/// (one dimension of action values) is relaxed to the interval of its values and a point maps
/// to the nearest value's index.
pub struct Relaxation {
    low: Vec<f64>,
    high: Vec<f64>,
    /// A discrete space's action values.
    values: Option<Vec<f64>>,
}

impl Relaxation {
    /// The box searched for `space`: its bounds, or a discrete space's range of values.
    pub fn of(space: &ActionSpace) -> Self {
        match space {
            ActionSpace::Box { low, high, .. } => Relaxation {
                low: low.clone(),
                high: high.clone(),
                values: None,
            },
            ActionSpace::Discrete { values, .. } => Relaxation {
                low: vec![values.iter().copied().fold(f64::INFINITY, f64::min)],
                high: vec![values.iter().copied().fold(f64::NEG_INFINITY, f64::max)],
                values: Some(values.clone()),
            },
        }
    }

    /// Numbers per action (1 for a discrete space).
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// A sequence of normalised points as the actions the system takes.
    pub fn to_actions(&self, u: &[f64]) -> Sequence {
        let da = self.dim();
        u.iter()
            .enumerate()
            .map(|(j, &x)| {
                let (l, h) = (self.low[j % da], self.high[j % da]);
                let a = l + (x.clamp(-1.0, 1.0) + 1.0) / 2.0 * (h - l);
                match &self.values {
                    None => a,
                    Some(values) => {
                        let mut nearest = 0;
                        for (i, v) in values.iter().enumerate() {
                            if (v - a).abs() < (values[nearest] - a).abs() {
                                nearest = i;
                            }
                        }
                        nearest as f64
                    }
                }
            })
            .collect()
    }
}

impl<'a> Planner<'a> {
    /// A planner that borrows its model (5 particles per sequence, 1 for a deterministic model).
    pub fn new(spec: PlannerSpec, model: &'a dyn Dynamics, system: &'static dyn System) -> Self {
        Self::with_model(spec, ModelRef::Borrowed(model), system)
    }

    /// A planner that shares ownership of its model.
    pub fn shared(
        spec: PlannerSpec,
        model: Arc<dyn Dynamics + 'a>,
        system: &'static dyn System,
    ) -> Self {
        Self::with_model(spec, ModelRef::Shared(model), system)
    }

    fn with_model(spec: PlannerSpec, model: ModelRef<'a>, system: &'static dyn System) -> Self {
        // Deterministic models give identical particles: one is enough.
        let particles = if model.get().is_deterministic() { 1 } else { 5 };
        Planner {
            spec,
            model,
            system,
            particles,
            rng: ChaCha8Rng::seed_from_u64(0),
            model_rng: ChaCha8Rng::seed_from_u64(0),
            latencies: vec![],
            keep_plans: false,
            plans: vec![],
            evaluated: 0,
            warm: None,
        }
    }

    fn action_dim(&self) -> usize {
        self.system.spec().action_dim()
    }

    /// Returns for each sequence the mean over particles of its summed rewards (a particle
    /// whose rollout terminated earns nothing more), and the particle-mean trajectory of
    /// each sequence.
    fn evaluate(
        &mut self,
        observation: &[f64],
        sequences: &[Sequence],
    ) -> Result<(Vec<f64>, Vec<Vec<Vec<f64>>>)> {
        let d = observation.len();
        let da = self.action_dim();
        let p = self.particles;
        let rows = sequences.len() * p;
        let terminates = self.system.spec().terminates;
        let mut alive = vec![true; rows];
        let mut obs: Vec<f64> = observation.iter().copied().cycle().take(rows * d).collect();
        let mut totals = vec![0.0; sequences.len()];
        let mut mean_paths = vec![vec![]; sequences.len()];
        for h in 0..self.spec.horizon {
            let actions: Vec<f64> = sequences
                .iter()
                .flat_map(|s| {
                    std::iter::repeat_n(&s[h * da..(h + 1) * da], p)
                        .flatten()
                        .copied()
                })
                .collect();
            let next = self.model.get().step(&obs, &actions, &mut self.model_rng)?;
            for (i, path) in mean_paths.iter_mut().enumerate() {
                let mut mean = vec![0.0; d];
                for k in 0..p {
                    let r = i * p + k;
                    let row = &next[r * d..(r + 1) * d];
                    if alive[r] {
                        let (before, action) =
                            (&obs[r * d..(r + 1) * d], &actions[r * da..(r + 1) * da]);
                        totals[i] += self.system.reward(before, action, row) / p as f64;
                        if terminates && self.system.terminated(row) {
                            alive[r] = false;
                        }
                    }
                    for (m, v) in mean.iter_mut().zip(row) {
                        *m += v / p as f64;
                    }
                }
                path.push(mean);
            }
            obs = next;
        }
        Ok((totals, mean_paths))
    }

    fn random_sequences(&mut self, n: usize) -> Vec<Sequence> {
        let space = &self.system.spec().action;
        let horizon = self.spec.horizon;
        (0..n)
            .map(|_| match space {
                ActionSpace::Discrete { values, .. } => (0..horizon)
                    .map(|_| self.rng.random_range(0..values.len()) as f64)
                    .collect(),
                ActionSpace::Box { low, high, .. } => (0..horizon)
                    .flat_map(|_| {
                        low.iter()
                            .zip(high)
                            .map(|(&l, &u)| self.rng.random_range(l..=u))
                            .collect::<Vec<f64>>()
                    })
                    .collect(),
            })
            .collect()
    }

    /// The first action of the best sequence found from `observation`.
    pub fn plan(&mut self, observation: &[f64]) -> Result<Vec<f64>> {
        let started = Instant::now();
        let (best, path) = match self.spec.method {
            Method::RandomShooting => {
                let seqs = self.random_sequences(self.spec.sequences);
                self.evaluated += seqs.len();
                let (scores, paths) = self.evaluate(observation, &seqs)?;
                let i = argmax(&scores);
                (seqs[i].clone(), paths[i].clone())
            }
            Method::Cem => match &self.system.spec().action {
                ActionSpace::Discrete { values, .. } => {
                    self.categorical_cem(observation, values.len())?
                }
                ActionSpace::Box { low, high, .. } => {
                    let (low, high) = (low.clone(), high.clone());
                    self.gaussian_cem(observation, &low, &high)?
                }
            },
            Method::Icem => {
                let relaxation = Relaxation::of(&self.system.spec().action);
                self.icem(observation, &relaxation)?
            }
            Method::Mppi => {
                let relaxation = Relaxation::of(&self.system.spec().action);
                self.mppi(observation, &relaxation)?
            }
        };
        self.latencies.push(started.elapsed().as_secs_f64());
        let da = self.action_dim();
        let first = best[..da].to_vec();
        if self.keep_plans {
            let actions = best.chunks(da).map(<[f64]>::to_vec).collect();
            self.plans.push((observation.to_vec(), path, actions));
        }
        Ok(first)
    }

    /// Population per iteration and elite size of the CEM.
    fn cem_sizes(&self) -> (usize, usize) {
        let per_iter = self.spec.sequences / self.spec.iterations;
        // An elite as large as the population would select nothing: keep at most half.
        let elite = self.spec.cem_elite.min(per_iter / 2).max(1);
        (per_iter, elite)
    }

    /// Scores a population and keeps the best sequence seen; returns the rank order.
    fn rank(
        &mut self,
        observation: &[f64],
        seqs: &[Sequence],
        best: &mut Option<(f64, Sequence, Vec<Vec<f64>>)>,
    ) -> Result<Vec<usize>> {
        let (scores, paths) = self.evaluate(observation, seqs)?;
        self.evaluated += seqs.len();
        let mut order: Vec<usize> = (0..seqs.len()).collect();
        order.sort_by(|&i, &j| scores[j].total_cmp(&scores[i]).then(i.cmp(&j)));
        if best.as_ref().is_none_or(|b| scores[order[0]] > b.0) {
            *best = Some((
                scores[order[0]],
                seqs[order[0]].clone(),
                paths[order[0]].clone(),
            ));
        }
        Ok(order)
    }

    /// The paper's CEM over discrete actions: a categorical distribution per step, refitted
    /// to the elite's action frequencies.
    fn categorical_cem(
        &mut self,
        observation: &[f64],
        a: usize,
    ) -> Result<(Sequence, Vec<Vec<f64>>)> {
        let l = self.spec.horizon;
        let (per_iter, elite) = self.cem_sizes();
        let mut probs = vec![vec![1.0 / a as f64; a]; l];
        let mut best = None;
        for _ in 0..self.spec.iterations {
            let seqs: Vec<Sequence> = (0..per_iter)
                .map(|_| {
                    probs
                        .iter()
                        .map(|p| categorical(&mut self.rng, p) as f64)
                        .collect()
                })
                .collect();
            let order = self.rank(observation, &seqs, &mut best)?;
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

    /// The Gaussian CEM over a box: a mean and standard deviation per step and input,
    /// starting at the box's centre and half-width, samples clipped to the box, refitted to
    /// the elite with the same smoothing as the categorical CEM.
    fn gaussian_cem(
        &mut self,
        observation: &[f64],
        low: &[f64],
        high: &[f64],
    ) -> Result<(Sequence, Vec<Vec<f64>>)> {
        let (l, da) = (self.spec.horizon, low.len());
        let (per_iter, elite) = self.cem_sizes();
        let mut mean: Vec<f64> = (0..l * da)
            .map(|k| (low[k % da] + high[k % da]) / 2.0)
            .collect();
        let mut std: Vec<f64> = (0..l * da)
            .map(|k| (high[k % da] - low[k % da]) / 2.0)
            .collect();
        let mut best = None;
        for _ in 0..self.spec.iterations {
            let seqs: Vec<Sequence> = (0..per_iter)
                .map(|_| {
                    (0..l * da)
                        .map(|k| {
                            let v = mean[k] + std[k] * noise::standard_normal(&mut self.rng);
                            v.clamp(low[k % da], high[k % da])
                        })
                        .collect()
                })
                .collect();
            let order = self.rank(observation, &seqs, &mut best)?;
            let alpha = self.spec.cem_smoothing;
            for k in 0..l * da {
                let values: Vec<f64> = order[..elite].iter().map(|&i| seqs[i][k]).collect();
                let m = values.iter().sum::<f64>() / elite as f64;
                let var = values.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / elite as f64;
                mean[k] = alpha * mean[k] + (1.0 - alpha) * m;
                std[k] = alpha * std[k] + (1.0 - alpha) * var.sqrt();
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
        self.warm = None;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.model_rng = ChaCha8Rng::seed_from_u64(crate::seeds::derive_seed(seed, 7));
    }
    fn act(&mut self, observation: &[f64], _state: &[f64]) -> Result<Vec<f64>> {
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

/// A recording policy as the command line names it: `random`, or a planner.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicyChoice {
    /// The random policy: uniform over the action indices, or uniform in the box.
    Random,
    /// A planner, on a model or (`true-`) on the true dynamics.
    Planner(PlannerSpec),
}

const POLICIES: &str = "random; rs:N, cem:N, icem:N, mppi:N with --model; true-rs:N, true-cem:N, true-icem:N, true-mppi:N";

impl FromStr for PolicyChoice {
    type Err = anyhow::Error;
    fn from_str(name: &str) -> Result<Self> {
        if name == "random" {
            return Ok(PolicyChoice::Random);
        }
        let method = name.strip_prefix("true-").unwrap_or(name);
        if !["rs:", "cem:", "icem:", "mppi:"]
            .iter()
            .any(|m| method.starts_with(m))
        {
            bail!("unknown policy '{name}' (known: {POLICIES})");
        }
        name.parse().map(PolicyChoice::Planner)
    }
}

impl PolicyChoice {
    /// The policy with command-line planner settings applied; the random policy takes none.
    pub fn with_settings(&self, settings: &PlannerSettings) -> Result<Self> {
        match self {
            PolicyChoice::Random => {
                if settings.any() {
                    bail!("planner settings (--horizon, --beta, …) are for planner policies, not random");
                }
                Ok(PolicyChoice::Random)
            }
            PolicyChoice::Planner(spec) => Ok(PolicyChoice::Planner(settings.apply(spec.clone())?)),
        }
    }
}

impl fmt::Display for PolicyChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PolicyChoice::Random => f.write_str("random"),
            PolicyChoice::Planner(p) => write!(f, "{p}"),
        }
    }
}

/// Runs `f` with `policy`: random, a planner on a saved model (`rs:N`, `cem:N` with
/// `model`), or a planner on the true dynamics (`true-rs:N`, `true-cem:N`).
pub fn with_policy<R>(
    system: &'static dyn System,
    policy: &PolicyChoice,
    model: Option<&std::path::Path>,
    f: impl FnOnce(&mut dyn Policy) -> Result<R>,
) -> Result<R> {
    let spec = match policy {
        PolicyChoice::Random => {
            if model.is_some() {
                bail!("--model is only for planner policies (rs:N, cem:N)");
            }
            return f(&mut crate::policy::RandomPolicy::new(&system.spec().action));
        }
        PolicyChoice::Planner(spec) => spec.clone(),
    };
    let name = spec.name();
    if spec.on_true_dynamics {
        if model.is_some() {
            bail!("policy {name} plans on the true dynamics and takes no --model");
        }
        let simulator = system.simulator().with_context(|| {
            format!("policy {name}: {} has no simulator of ours, so there are no true dynamics to plan on (true-* planners are for the built-in systems)", system.name())
        })?;
        let truth = TrueDynamics::new(simulator);
        return f(&mut Planner::new(spec, &truth, system));
    }
    if let Some(why) = system.planning_refused() {
        bail!("policy {name}: {why}");
    }
    let path = model.with_context(|| {
        format!("policy {name} plans with a learned model: give --model models/NAME")
    })?;
    let m = crate::model::load(path)?;
    if m.system().name() != system.name() {
        bail!(
            "{}: a model of {}, but the system is {}",
            path.display(),
            m.system().name(),
            system.name()
        );
    }
    let mut planner = Planner::new(spec, m.as_ref(), system);
    f(&mut planner)
}

mod icem;
mod mppi;
pub(crate) mod noise;
pub(crate) mod recipes;
pub use recipes::optimum;
mod spec;

pub use spec::{Method, PlannerSettings, PlannerSpec};
