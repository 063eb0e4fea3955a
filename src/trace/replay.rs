//! Checking a logged trace against the simulator by re-running its recorded actions.

use crate::system::Simulator;
use crate::trace::Trace;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ReplayMode {
    /// Re-simulate each episode from its recorded initial state, open loop: a check of the
    /// whole recorded run (chaotic systems amplify any rounding of the stored initial state).
    Episode,
    /// Step once from every recorded state: a check of each transition on its own.
    EachStep,
}

#[derive(Debug, Clone)]
pub(crate) struct ReplayReport {
    pub observation_names: Vec<String>,
    /// Max |simulated − recorded| per observable, then for the reward.
    pub max_deviation: Vec<f64>,
    pub max_reward_deviation: f64,
    /// (episode index, step) where the largest observation deviation occurred.
    pub worst: (u32, usize),
    pub transitions: usize,
}

impl ReplayReport {
    pub(crate) fn max_observation_deviation(&self) -> f64 {
        self.max_deviation.iter().copied().fold(0.0, f64::max)
    }
}

pub(crate) fn replay(trace: &Trace, system: &dyn Simulator, mode: ReplayMode) -> ReplayReport {
    let d = system.observation_dim();
    let mut max_deviation = vec![0.0f64; d];
    let mut max_reward_deviation = 0.0f64;
    let mut worst = (0, 0);
    let mut worst_value = -1.0;
    let mut transitions = 0;
    let mut obs = vec![0.0; d];
    for e in &trace.episodes {
        let mut state = e.states[0].clone();
        for (t, a) in e.actions.iter().enumerate() {
            if mode == ReplayMode::EachStep {
                state.clone_from(&e.states[t]);
            }
            system.advance(&mut state, a);
            system.observe(&state, &mut obs);
            for (j, (sim, rec)) in obs.iter().zip(&e.observations[t + 1]).enumerate() {
                let dev = (sim - rec).abs();
                max_deviation[j] = max_deviation[j].max(dev);
                if dev > worst_value {
                    worst_value = dev;
                    worst = (e.index, t + 1);
                }
            }
            let reward = system.reward(&e.observations[t], a, &obs);
            max_reward_deviation = max_reward_deviation.max((reward - e.rewards[t]).abs());
            transitions += 1;
        }
    }
    ReplayReport {
        observation_names: system
            .spec()
            .observation_names()
            .iter()
            .map(|s| s.to_string())
            .collect(),
        max_deviation,
        max_reward_deviation,
        worst,
        transitions,
    }
}
