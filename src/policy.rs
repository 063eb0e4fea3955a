//! Policies that choose actions on a real system, and the seeding scheme they share.
//!
//! Every episode draws its reset and its policy randomness from seeds derived from
//! (run seed, episode index), so any single episode can be reproduced on its own.

use anyhow::{bail, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::system::{random_action, State};

/// Mixes a run seed with a stream index (SplitMix64 finaliser): distinct, stable sub-seeds.
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed
        ^ stream
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Sub-seed of an episode's reset.
pub fn reset_seed(run_seed: u64, episode: u32) -> u64 {
    derive_seed(run_seed, 2 * u64::from(episode))
}
/// Sub-seed of an episode's policy randomness.
pub fn policy_seed(run_seed: u64, episode: u32) -> u64 {
    derive_seed(run_seed, 2 * u64::from(episode) + 1)
}

pub trait Policy {
    /// The name written into traces (`random`, `rs:100`, …).
    fn name(&self) -> String;
    /// Called before each episode with the episode's own seed.
    fn begin_episode(&mut self, seed: u64);
    /// The action for `observation`; planners fail when their model does.
    fn act(&mut self, observation: &[f64], state: &State) -> Result<usize>;
}

/// Uniform over the action indices: the paper's random policy.
pub struct RandomPolicy {
    action_count: usize,
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(action_count: usize) -> Self {
        RandomPolicy {
            action_count,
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
    fn act(&mut self, _observation: &[f64], _state: &State) -> Result<usize> {
        Ok(random_action(&mut self.rng, self.action_count))
    }
}

pub const POLICY_NAMES: [&str; 1] = ["random"];

/// Builds a policy from its command-line name.
pub fn by_name(name: &str, action_count: usize) -> Result<Box<dyn Policy>> {
    match name {
        "random" => Ok(Box::new(RandomPolicy::new(action_count))),
        other => bail!(
            "unknown policy '{other}' (known: {})",
            POLICY_NAMES.join(", ")
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sub_seeds_differ_and_are_stable() {
        assert_ne!(reset_seed(0, 0), policy_seed(0, 0));
        assert_ne!(reset_seed(0, 1), reset_seed(1, 0));
        assert_eq!(derive_seed(42, 7), derive_seed(42, 7));
    }

    #[test]
    fn random_policy_uses_every_action() {
        let mut p = RandomPolicy::new(3);
        p.begin_episode(1);
        let mut seen = [0; 3];
        for _ in 0..300 {
            seen[p.act(&[], &[0.0; 4]).unwrap()] += 1;
        }
        assert!(seen.iter().all(|&c| c > 70), "{seen:?}");
    }

    #[test]
    fn unknown_policy_is_an_error() {
        assert!(by_name("greedy", 3)
            .err()
            .unwrap()
            .to_string()
            .contains("greedy"));
    }
}
