//! Real systems: what can be observed, how it moves, and what it pays.
//!
//! A [`System`] is stateless: its [`SystemSpec`] (spaces, timing, episode rules), its dynamics,
//! observation map and reward. [`Env`] adds the one mutable state and the step count that a
//! real rollout needs, and returns gymnasium-style [`Step`]s. Planners use
//! [`Simulator::step_batch`] on many states at once. Adding a system is one file here and one
//! line in [`BUILT_IN`].

pub mod acrobot;
pub mod cartpole;
pub(crate) mod gym;
pub(crate) mod logged;
pub mod mountaincar;
pub mod pendulum;
pub(crate) mod spec;

use anyhow::{bail, Result};
use rand::Rng;

pub use spec::{ActionSpace, Observable, ObservableKind, ReferenceScores, SystemSpec};

/// What every stage knows of a system: its spec, its reward and termination rule (planners
/// apply them to predicted observations), and, for the built-in systems, the simulator.
pub trait System: Send + Sync {
    /// The system's description: name, observables, state, action space, episode limit.
    fn spec(&self) -> &SystemSpec;
    /// The system's identifier in files and on the command line.
    fn name(&self) -> &str {
        &self.spec().name
    }
    /// The reward of the step `observation` —`action`→ `next`.
    fn reward(&self, observation: &[f64], action: &[f64], next: &[f64]) -> f64;
    /// False when [`System::reward`] cannot be computed from observations and actions (a
    /// logged system's rewards were computed once, at import): a model environment then needs
    /// the user's own reward.
    fn has_reward_rule(&self) -> bool {
        true
    }
    /// True when reaching `observation` ends the episode (gymnasium's `terminated`).
    fn terminated(&self, _observation: &[f64]) -> bool {
        false
    }
    /// False when [`System::terminated`] is not the system's rule but a placeholder (a
    /// gymnasium environment whose rules mbrl does not know): a model environment then
    /// needs the user's own. A logged system's rule is its spec's (its episodes never
    /// terminate), so it has one.
    fn has_termination_rule(&self) -> bool {
        true
    }
    /// The full state behind an observation (exact for raw values, atan2 for sin/cos pairs);
    /// a system whose state is hidden logs its observation as the state.
    fn state_from_observation(&self, observation: &[f64]) -> Vec<f64> {
        observation.to_vec()
    }
    /// A line strip that draws the system in `state` (x right, y up), for `render`; empty
    /// when the system has no picture.
    fn sketch(&self, _state: &[f64]) -> Vec<[f32; 2]> {
        vec![]
    }
    /// The simulator of a built-in system; None for a system stepped elsewhere (a bridged
    /// gymnasium environment).
    fn simulator(&self) -> Option<&dyn Simulator> {
        None
    }
    /// Whether a model's predicted angles are wrapped into [−π, π) by default
    /// (`--wrap-angles auto`): logged systems do, the built-in ones follow the paper.
    fn wraps_predicted_angles(&self) -> bool {
        false
    }
    /// Why a planner cannot score predicted futures of this system (None: it can).
    fn planning_refused(&self) -> Option<String> {
        None
    }
    /// A built-in system with this one's simulator and state but its own observation, which
    /// the paper's "linear" recipe fitted ARLin_σ and planned on before recording episodes
    /// as this system sees them: the authors' `acrobot_sincos` linear data are their raw-angle
    /// linear trajectories in cos/sin form (a linear model of cos/sin observations never
    /// swings the acrobot up). None: the recipe plans on the system itself.
    fn linear_recipe_twin(&self) -> Option<&'static str> {
        None
    }
    /// A fresh environment to run episodes on.
    fn environment(&'static self) -> Result<Box<dyn Environment>> {
        match self.simulator() {
            Some(simulator) => Ok(Box::new(Env::new(simulator))),
            None => bail!("{}: no environment to run", self.name()),
        }
    }
    /// Width of an observation (the spec's observation dimension).
    fn observation_dim(&self) -> usize {
        self.spec().observation_dim()
    }
}

/// A system prints as its name: data that hold their system (transitions, models) stay
/// readable in test failures and debug output.
impl std::fmt::Debug for dyn System {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Two systems are one when their specs are: a name is unique within a process (the
/// registries of bridged and logged systems hold one spec per name).
impl PartialEq for dyn System {
    fn eq(&self, other: &Self) -> bool {
        std::ptr::addr_eq(self, other) || self.spec() == other.spec()
    }
}

/// The dynamics of a built-in system, stepped statelessly: planners on the true dynamics and
/// `replay` use them on any state.
pub trait Simulator: System {
    /// A fresh initial state; the same seed gives the same state.
    fn initial_state(&self, seed: u64) -> Vec<f64>;
    /// Advances `state` in place by one control step under `action` (an index for a discrete
    /// space, the input values for a box).
    fn advance(&self, state: &mut [f64], action: &[f64]);
    /// Writes the observation of `state` into `out` (length = the spec's observation dim).
    fn observe(&self, state: &[f64], out: &mut [f64]);

    /// Steps every state (rows of `states`, state_dim each) with its own action (rows of
    /// `actions`, action_dim each), in place.
    fn step_batch(&self, states: &mut [f64], actions: &[f64]) {
        let (ds, da) = (self.spec().state_dim(), self.spec().action_dim());
        assert_eq!(
            states.len() / ds,
            actions.len() / da,
            "one action per state"
        );
        for (s, a) in states.chunks_mut(ds).zip(actions.chunks(da)) {
            self.advance(s, a);
        }
    }
    /// The state after one step from `state` under `action`.
    fn step(&self, state: &[f64], action: &[f64]) -> Vec<f64> {
        let mut next = state.to_vec();
        self.advance(&mut next, action);
        next
    }
    /// The observation of `state`, as a new vector.
    fn observation_of(&self, state: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.observation_dim()];
        self.observe(state, &mut out);
        out
    }
}

/// A running system that episodes are played on: ours (a simulator and its state) or a
/// bridged gymnasium environment. `Send`, so that a host (the Python package) may step it
/// from whichever thread holds it.
pub trait Environment: Send {
    /// Starts an episode from `seed` and returns its first observation.
    fn reset(&mut self, seed: u64) -> Result<Vec<f64>>;
    /// Applies `action`.
    fn step(&mut self, action: &[f64]) -> Result<Step>;
    /// The current full state (a hidden state: the observation).
    fn state(&self) -> Vec<f64>;
}

/// Every built-in system, by name. A new system is one module and one line here.
pub const BUILT_IN: [&'static dyn Simulator; 5] = [
    &acrobot::Acrobot,
    &acrobot::AcrobotSincos,
    &pendulum::Pendulum,
    &cartpole::CartPole,
    &mountaincar::MountainCarContinuous,
];

/// The names of the built-in systems, in [`BUILT_IN`]'s order.
pub fn system_names() -> Vec<&'static str> {
    BUILT_IN.iter().map(|s| s.name()).collect()
}

/// Looks a system up by its file/CLI name: a built-in one, or `gym:ENV_ID` (a gymnasium
/// environment through the bridge, described on first use).
pub fn by_name(name: &str) -> Result<&'static dyn System> {
    if name.starts_with(logged::PREFIX) {
        return Ok(logged::by_name(name)?);
    }
    if let Some(env_id) = name.strip_prefix(gym::PREFIX) {
        return Ok(gym::by_env_id(env_id)?);
    }
    Ok(simulator_by_name(name)?)
}

/// Looks up the system of a file that carries its spec (trace metadata): a bridged or logged
/// system is taken from the spec (no bridge is started; a logged one has no other source); a
/// built-in one by name.
pub fn by_name_with_spec(name: &str, spec_json: Option<&str>) -> Result<&'static dyn System> {
    let from_spec = name.starts_with(logged::PREFIX) || name.starts_with(gym::PREFIX);
    let Some(json) = spec_json.filter(|_| from_spec) else {
        return by_name(name);
    };
    let spec = SystemSpec::from_json(json)
        .map_err(|e| anyhow::anyhow!("the embedded spec of {name} is unreadable: {e}"))?;
    if spec.name != name {
        bail!(
            "the embedded spec is of '{}', the file of '{name}'",
            spec.name
        );
    }
    if name.starts_with(logged::PREFIX) {
        Ok(logged::from_spec(spec)?)
    } else {
        Ok(gym::from_spec(spec)?)
    }
}

/// The reference scores (MAR_ran, MAR_opt) of the system a file names, without starting a
/// bridge: only built-in systems have them, so a bridged or logged one has none.
pub fn reference_scores(name: &str) -> Result<Option<ReferenceScores>> {
    if name.starts_with(gym::PREFIX) || name.starts_with(logged::PREFIX) {
        return Ok(None);
    }
    Ok(simulator_by_name(name)?.spec().reference)
}

/// Looks a built-in system (one with a simulator) up by name.
pub fn simulator_by_name(name: &str) -> Result<&'static dyn Simulator> {
    match BUILT_IN.iter().find(|s| s.name() == name) {
        Some(s) => Ok(*s),
        None if name.starts_with(gym::PREFIX) => bail!(
            "{name} is a bridged gymnasium environment: this needs a built-in system ({})",
            system_names().join(", ")
        ),
        None => bail!(
            "unknown system '{name}' (known: {}, or gym:ENV_ID for a gymnasium environment)",
            system_names().join(", ")
        ),
    }
}

/// What one step of a real system returns (gymnasium's contract).
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub observation: Vec<f64>,
    /// The reward of the step.
    pub reward: f64,
    /// The system ended the episode (a failure or a goal state).
    pub terminated: bool,
    /// The episode limit of the spec was reached.
    pub truncated: bool,
}

/// A simulator with its current state: the thing a policy acts on.
pub struct Env {
    system: &'static dyn Simulator,
    state: Vec<f64>,
    observation: Vec<f64>,
    steps: usize,
}

impl Env {
    /// An environment of `system`, at an all-zero state until [`Env::reset`].
    pub fn new(system: &'static dyn Simulator) -> Self {
        Env {
            system,
            state: vec![0.0; system.spec().state_dim()],
            observation: vec![0.0; system.observation_dim()],
            steps: 0,
        }
    }
    /// The simulator this environment steps.
    pub fn system(&self) -> &'static dyn Simulator {
        self.system
    }
    /// Draws a new initial state from `seed` and returns its observation.
    pub fn reset(&mut self, seed: u64) -> Vec<f64> {
        self.state = self.system.initial_state(seed);
        self.observation = self.system.observation_of(&self.state);
        self.steps = 0;
        self.observation.clone()
    }
    /// Applies `action`: the new observation, the reward of the step, and whether the episode
    /// ended.
    pub fn step(&mut self, action: &[f64]) -> Step {
        self.system.advance(&mut self.state, action);
        let next = self.system.observation_of(&self.state);
        let reward = self.system.reward(&self.observation, action, &next);
        self.steps += 1;
        let terminated = self.system.terminated(&next);
        let truncated = self
            .system
            .spec()
            .episode_limit
            .is_some_and(|l| self.steps >= l);
        self.observation = next.clone();
        Step {
            observation: next,
            reward,
            terminated,
            truncated,
        }
    }
    /// The current full state.
    pub fn state(&self) -> &[f64] {
        &self.state
    }
    /// Puts the simulator in `state` and recomputes the observation; the episode's step
    /// count is left as it is.
    pub fn set_state(&mut self, state: Vec<f64>) {
        self.observation = self.system.observation_of(&state);
        self.state = state;
    }
}

impl Environment for Env {
    fn reset(&mut self, seed: u64) -> Result<Vec<f64>> {
        Ok(Env::reset(self, seed))
    }
    fn step(&mut self, action: &[f64]) -> Result<Step> {
        Ok(Env::step(self, action))
    }
    fn state(&self) -> Vec<f64> {
        self.state.clone()
    }
}

/// A uniformly random action: an index for a discrete space (the paper's random policy),
/// independent uniform values for a box.
pub fn random_action(rng: &mut impl Rng, space: &ActionSpace) -> Vec<f64> {
    match space {
        ActionSpace::Discrete { values, .. } => vec![rng.random_range(0..values.len()) as f64],
        ActionSpace::Box { low, high, .. } => low
            .iter()
            .zip(high)
            .map(|(&l, &h)| rng.random_range(l..=h))
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_found() {
        let names = system_names();
        for n in &names {
            assert_eq!(by_name(n).unwrap().name(), *n);
            assert_eq!(names.iter().filter(|m| m == &n).count(), 1);
        }
    }

    #[test]
    fn unknown_system_is_an_error() {
        let err = by_name("cartpole2").err().unwrap().to_string();
        assert!(err.contains("cartpole2") && err.contains("acrobot_sincos"));
    }

    #[test]
    fn batch_step_equals_single_steps() {
        for system in BUILT_IN {
            let spec = system.spec();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let states: Vec<Vec<f64>> = (0..4).map(|i| system.initial_state(i)).collect();
            let actions: Vec<Vec<f64>> = (0..4)
                .map(|_| random_action(&mut rng, &spec.action))
                .collect();
            let expected: Vec<f64> = states
                .iter()
                .zip(&actions)
                .flat_map(|(s, a)| system.step(s, a))
                .collect();
            let mut batch: Vec<f64> = states.concat();
            system.step_batch(&mut batch, &actions.concat());
            assert_eq!(batch, expected, "{}", system.name());
        }
    }

    use rand::SeedableRng;

    #[test]
    fn every_observation_has_the_spec_dimension_and_maps_back() {
        for system in BUILT_IN {
            let s = system.initial_state(11);
            assert_eq!(s.len(), system.spec().state_dim(), "{}", system.name());
            let o = system.observation_of(&s);
            assert_eq!(o.len(), system.observation_dim());
            let back = system.state_from_observation(&o);
            for (a, b) in s.iter().zip(&back) {
                assert!(
                    (a - b).abs() < 1e-12,
                    "{}: {s:?} vs {back:?}",
                    system.name()
                );
            }
        }
    }
}
