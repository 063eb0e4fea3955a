//! Gymnasium's MountainCarContinuous-v0: drive an underpowered car up a hill with a force in
//! [−1, 1]. The episode terminates at the goal (position ≥ 0.45, velocity ≥ 0), which pays
//! 100; every step costs 0.1 u².
//!
//! Gymnasium keeps this state in float32 between steps and, under NumPy 2's scalar rules,
//! computes each step in float32 too (Python float constants are rounded to float32 when they
//! meet a float32 value; `math.cos` works in float64). We do the same, so states agree with
//! gymnasium's to float32 round-off. The environment has no physical time step: `dt` is one
//! simulator step, logged as one second.

use std::sync::LazyLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ActionSpace, Observable, Simulator, System, SystemSpec};

const MIN_POSITION: f32 = -1.2;
const MAX_POSITION: f32 = 0.6;
const MAX_SPEED: f32 = 0.07;
const GOAL_POSITION: f32 = 0.45;
const POWER: f32 = 0.0015;
/// Gymnasium's TimeLimit for MountainCarContinuous-v0.
const EPISODE_LIMIT: usize = 999;

static SPEC: LazyLock<SystemSpec> = LazyLock::new(|| SystemSpec {
    name: "mountaincar_continuous".into(),
    dt: 1.0,
    observables: vec![
        Observable::real("position").bounded(f64::from(MIN_POSITION), f64::from(MAX_POSITION)),
        Observable::real("velocity").bounded(-f64::from(MAX_SPEED), f64::from(MAX_SPEED)),
    ],
    state: vec!["position".into(), "velocity".into()],
    action: ActionSpace::Box {
        names: vec!["force".into()],
        low: vec![-1.0],
        high: vec![1.0],
    },
    episode_limit: Some(EPISODE_LIMIT),
    terminates: true,
    reference: None,
});

/// The `mountaincar_continuous` system: Gymnasium's MountainCarContinuous-v0, stepped in
/// float32 as Gymnasium does.
#[derive(Debug, Clone, Copy, Default)]
pub struct MountainCarContinuous;

fn at_goal(position: f32, velocity: f32) -> bool {
    position >= GOAL_POSITION && velocity >= 0.0
}

impl System for MountainCarContinuous {
    fn spec(&self) -> &SystemSpec {
        &SPEC
    }
    fn state_from_observation(&self, observation: &[f64]) -> Vec<f64> {
        observation.to_vec()
    }
    fn reward(&self, _observation: &[f64], action: &[f64], next: &[f64]) -> f64 {
        let goal = if self.terminated(next) { 100.0 } else { 0.0 };
        let u = f64::from(action[0] as f32);
        goal - u * u * 0.1
    }
    /// The hill's surface under the car, from the car's position a little uphill.
    fn sketch(&self, s: &[f64]) -> Vec<[f32; 2]> {
        let height = |x: f32| (3.0 * x).sin() * 0.45 + 0.55;
        let x = s[0] as f32;
        vec![[x, height(x)], [x + 0.05, height(x + 0.05)]]
    }
    fn terminated(&self, o: &[f64]) -> bool {
        at_goal(o[0] as f32, o[1] as f32)
    }
    fn simulator(&self) -> Option<&dyn Simulator> {
        Some(self)
    }
}

impl Simulator for MountainCarContinuous {
    /// Position uniform in [−0.6, −0.4] (rounded to float32), at rest.
    fn initial_state(&self, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let position: f64 = rng.random_range(-0.6..=-0.4);
        vec![f64::from(position as f32), 0.0]
    }
    fn advance(&self, state: &mut [f64], action: &[f64]) {
        let mut position = state[0] as f32;
        let mut velocity = state[1] as f32;
        let force = (action[0] as f32).clamp(-1.0, 1.0);
        let slope = (0.0025 * f64::from(3.0 * position).cos()) as f32;
        velocity += force * POWER - slope;
        velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
        position += velocity;
        position = position.clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        state[0] = f64::from(position);
        state[1] = f64::from(velocity);
    }
    fn observe(&self, state: &[f64], out: &mut [f64]) {
        out.copy_from_slice(state);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_goal_terminates_and_pays() {
        let o = [0.5, 0.01];
        assert!(MountainCarContinuous.terminated(&o));
        assert!((MountainCarContinuous.reward(&o, &[1.0], &o) - 99.9).abs() < 1e-6);
        assert!(!MountainCarContinuous.terminated(&[0.5, -0.01]));
    }

    #[test]
    fn states_stay_float32_and_inside_bounds() {
        let mut s = MountainCarContinuous.initial_state(4);
        for _ in 0..300 {
            MountainCarContinuous.advance(&mut s, &[-1.0]);
            assert_eq!(s[0], f64::from(s[0] as f32));
            assert!((-1.2f32..=0.6).contains(&(s[0] as f32)));
        }
    }
}
