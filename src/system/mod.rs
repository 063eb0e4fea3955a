//! Real systems: what can be observed, how it moves, and what it pays.
//!
//! A [`System`] is stateless (dynamics, observation map, reward); [`Env`] adds the one mutable
//! state that a real rollout needs. Planners use [`System::step_batch`] on many states at once.

pub mod acrobot;

use anyhow::{bail, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use acrobot::State;

/// Names of the four full-state components, shared by both Acrobot observations.
pub const STATE_NAMES: [&str; 4] = ["theta_1", "theta_2", "theta_dot_1", "theta_dot_2"];

pub trait System: Send + Sync {
    /// The system's identifier in files and on the command line.
    fn name(&self) -> &'static str;
    fn observation_names(&self) -> &'static [&'static str];
    fn state_names(&self) -> &'static [&'static str] {
        &STATE_NAMES
    }
    fn action_count(&self) -> usize;
    /// The physical input applied for an action index.
    fn torque(&self, action: usize) -> f64;
    /// A fresh initial state; the same seed gives the same state.
    fn initial_state(&self, seed: u64) -> State;
    fn step(&self, state: &State, action: usize) -> State;
    /// Steps every state in place with its own action.
    fn step_batch(&self, states: &mut [State], actions: &[usize]) {
        assert_eq!(states.len(), actions.len(), "one action per state");
        for (s, &a) in states.iter_mut().zip(actions) {
            *s = self.step(s, a);
        }
    }
    /// Writes the observation of `state` into `out` (length = observation_names().len()).
    fn observe(&self, state: &State, out: &mut [f64]);
    /// The full state behind an observation (exact for raw angles, atan2 for sin/cos).
    fn state_from_observation(&self, observation: &[f64]) -> State;
    /// The reward obtained on arriving at `observation`.
    fn reward(&self, observation: &[f64]) -> f64;

    fn observation_dim(&self) -> usize {
        self.observation_names().len()
    }
    fn observation_of(&self, state: &State) -> Vec<f64> {
        let mut out = vec![0.0; self.observation_dim()];
        self.observe(state, &mut out);
        out
    }
}

/// Acrobot observed by its raw angles: [θ1, θ2, θ̇1, θ̇2].
#[derive(Debug, Clone, Copy, Default)]
pub struct Acrobot;

/// Acrobot observed as [cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2] (Gym's order).
#[derive(Debug, Clone, Copy, Default)]
pub struct AcrobotSincos;

fn acrobot_initial_state(seed: u64) -> State {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    std::array::from_fn(|_| rng.random_range(-0.1..=0.1))
}

impl System for Acrobot {
    fn name(&self) -> &'static str {
        "acrobot"
    }
    fn observation_names(&self) -> &'static [&'static str] {
        &STATE_NAMES
    }
    fn action_count(&self) -> usize {
        acrobot::TORQUES.len()
    }
    fn torque(&self, action: usize) -> f64 {
        acrobot::TORQUES[action]
    }
    fn initial_state(&self, seed: u64) -> State {
        acrobot_initial_state(seed)
    }
    fn step(&self, state: &State, action: usize) -> State {
        acrobot::step(state, acrobot::TORQUES[action])
    }
    fn observe(&self, state: &State, out: &mut [f64]) {
        out.copy_from_slice(state);
    }
    fn state_from_observation(&self, observation: &[f64]) -> State {
        [
            observation[0],
            observation[1],
            observation[2],
            observation[3],
        ]
    }
    fn reward(&self, observation: &[f64]) -> f64 {
        acrobot::reward_of_angles(observation[0], observation[1])
    }
}

const SINCOS_NAMES: [&str; 6] = [
    "cos_theta_1",
    "sin_theta_1",
    "cos_theta_2",
    "sin_theta_2",
    "theta_dot_1",
    "theta_dot_2",
];

impl System for AcrobotSincos {
    fn name(&self) -> &'static str {
        "acrobot_sincos"
    }
    fn observation_names(&self) -> &'static [&'static str] {
        &SINCOS_NAMES
    }
    fn action_count(&self) -> usize {
        acrobot::TORQUES.len()
    }
    fn torque(&self, action: usize) -> f64 {
        acrobot::TORQUES[action]
    }
    fn initial_state(&self, seed: u64) -> State {
        acrobot_initial_state(seed)
    }
    fn step(&self, state: &State, action: usize) -> State {
        acrobot::step(state, acrobot::TORQUES[action])
    }
    fn observe(&self, state: &State, out: &mut [f64]) {
        out.copy_from_slice(&[
            state[0].cos(),
            state[0].sin(),
            state[1].cos(),
            state[1].sin(),
            state[2],
            state[3],
        ]);
    }
    fn state_from_observation(&self, o: &[f64]) -> State {
        [o[1].atan2(o[0]), o[3].atan2(o[2]), o[4], o[5]]
    }
    fn reward(&self, o: &[f64]) -> f64 {
        // cos(θ1 + θ2) = cos θ1 cos θ2 − sin θ1 sin θ2: no angle recovery needed.
        2.0 - o[0] - (o[0] * o[2] - o[1] * o[3])
    }
}

pub const SYSTEM_NAMES: [&str; 2] = ["acrobot", "acrobot_sincos"];

/// Looks a system up by its file/CLI name.
pub fn by_name(name: &str) -> Result<&'static dyn System> {
    match name {
        "acrobot" => Ok(&Acrobot),
        "acrobot_sincos" => Ok(&AcrobotSincos),
        other => bail!(
            "unknown system '{other}' (known: {})",
            SYSTEM_NAMES.join(", ")
        ),
    }
}

/// A system with its current state: the thing a policy acts on.
pub struct Env {
    system: &'static dyn System,
    state: State,
}

impl Env {
    pub fn new(system: &'static dyn System) -> Self {
        Env {
            system,
            state: [0.0; 4],
        }
    }
    pub fn system(&self) -> &'static dyn System {
        self.system
    }
    /// Draws a new initial state from `seed` and returns its observation.
    pub fn reset(&mut self, seed: u64) -> Vec<f64> {
        self.state = self.system.initial_state(seed);
        self.system.observation_of(&self.state)
    }
    /// Applies `action`; returns the new observation and the reward obtained on reaching it.
    pub fn step(&mut self, action: usize) -> (Vec<f64>, f64) {
        self.state = self.system.step(&self.state, action);
        let obs = self.system.observation_of(&self.state);
        let reward = self.system.reward(&obs);
        (obs, reward)
    }
    pub fn state(&self) -> State {
        self.state
    }
    pub fn set_state(&mut self, state: State) {
        self.state = state;
    }
}

/// Uniform random action index (the paper's random policy).
pub fn random_action(rng: &mut impl Rng, action_count: usize) -> usize {
    rng.random_range(0..action_count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sincos_reward_equals_raw_reward() {
        let s = [0.7, -2.1, 0.3, 1.0];
        let raw = Acrobot.reward(&Acrobot.observation_of(&s));
        let sc = AcrobotSincos.reward(&AcrobotSincos.observation_of(&s));
        assert!((raw - sc).abs() < 1e-12, "{raw} vs {sc}");
    }

    #[test]
    fn sincos_state_round_trips() {
        let s = [2.9, -0.4, -3.0, 7.5];
        let back = AcrobotSincos.state_from_observation(&AcrobotSincos.observation_of(&s));
        for i in 0..4 {
            assert!((s[i] - back[i]).abs() < 1e-14);
        }
    }

    #[test]
    fn reset_is_seeded_and_in_range() {
        let a = Acrobot.initial_state(7);
        assert_eq!(a, Acrobot.initial_state(7));
        assert_ne!(a, Acrobot.initial_state(8));
        assert!(a.iter().all(|v| v.abs() <= 0.1));
    }

    #[test]
    fn batch_step_equals_single_steps() {
        let mut batch = vec![[0.1, 0.2, 0.3, 0.4], [-1.0, 2.0, 3.0, -4.0]];
        let expected: Vec<State> = batch
            .iter()
            .zip([0, 2])
            .map(|(s, a)| Acrobot.step(s, a))
            .collect();
        Acrobot.step_batch(&mut batch, &[0, 2]);
        assert_eq!(batch, expected);
    }

    #[test]
    fn unknown_system_is_an_error() {
        let err = by_name("cartpole").err().unwrap().to_string();
        assert!(err.contains("cartpole") && err.contains("acrobot_sincos"));
    }
}
