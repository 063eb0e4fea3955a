//! Policies that choose actions on a real system. Each episode's policy randomness comes
//! from its own sub-seed ([`crate::seeds::policy_seed`]), so an episode can be reproduced on
//! its own.

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::system::{random_action, ActionSpace};

/// Chooses an action each step of an episode on a real system (the random policy, planners).
pub trait Policy {
    /// The name written into traces (`random`, `rs:100`, …).
    fn name(&self) -> String;
    /// Called before each episode with the episode's own seed.
    fn begin_episode(&mut self, seed: u64);
    /// The action for `observation` (`[index]` for a discrete space, the input values for a
    /// box); planners fail when their model does.
    fn act(&mut self, observation: &[f64], state: &[f64]) -> Result<Vec<f64>>;
}

/// Uniform over the action indices (the paper's random policy), or uniform in the box.
pub struct RandomPolicy {
    space: ActionSpace,
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// A random policy over `space` (seeded per episode by `begin_episode`).
    pub fn new(space: &ActionSpace) -> Self {
        RandomPolicy {
            space: space.clone(),
            rng: ChaCha8Rng::seed_from_u64(0),
        }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> String {
        "random".into()
    }
    fn begin_episode(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }
    fn act(&mut self, _observation: &[f64], _state: &[f64]) -> Result<Vec<f64>> {
        Ok(random_action(&mut self.rng, &self.space))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_policy_uses_every_action() {
        let space = ActionSpace::Discrete {
            name: "torque".into(),
            values: vec![-1.0, 0.0, 1.0],
        };
        let mut p = RandomPolicy::new(&space);
        p.begin_episode(1);
        let mut seen = [0; 3];
        for _ in 0..300 {
            seen[p.act(&[], &[0.0; 4]).unwrap()[0] as usize] += 1;
        }
        assert!(seen.iter().all(|&c| c > 70), "{seen:?}");
    }

    #[test]
    fn random_box_actions_cover_the_box() {
        let space = ActionSpace::Box {
            names: vec!["torque".into()],
            low: vec![-2.0],
            high: vec![2.0],
        };
        let mut p = RandomPolicy::new(&space);
        p.begin_episode(1);
        let draws: Vec<f64> = (0..500).map(|_| p.act(&[], &[]).unwrap()[0]).collect();
        assert!(draws.iter().all(|v| (-2.0..=2.0).contains(v)));
        assert!(draws.iter().any(|&v| v < -1.9) && draws.iter().any(|&v| v > 1.9));
    }
}
