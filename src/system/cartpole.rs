//! Gymnasium's CartPole-v1: balance a pole on a cart pushed left or right with a fixed force.
//! Explicit Euler at 50 Hz; the episode terminates when the cart leaves ±2.4 m or the pole
//! leans past 12°, and pays 1 per step (the terminating step included).
//!
//! Every constant and the order of every operation follow `CartPoleEnv.step` (Euler
//! integrator, the default reward), so that our steps agree with gymnasium to round-off.

use std::f64::consts::PI;
use std::sync::LazyLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ActionSpace, Observable, Simulator, System, SystemSpec};

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
/// Half the pole's length, as gymnasium's `length`.
const LENGTH: f64 = 0.5;
const FORCE: f64 = 10.0;
const TAU: f64 = 0.02;
const X_THRESHOLD: f64 = 2.4;
/// Gymnasium's TimeLimit for CartPole-v1.
const EPISODE_LIMIT: usize = 500;

fn theta_threshold() -> f64 {
    12.0 * 2.0 * PI / 360.0
}

static SPEC: LazyLock<SystemSpec> = LazyLock::new(|| SystemSpec {
    name: "cartpole".into(),
    dt: TAU,
    observables: vec![
        Observable::real("x"),
        Observable::real("x_dot"),
        Observable::real("theta"),
        Observable::real("theta_dot"),
    ],
    state: ["x", "x_dot", "theta", "theta_dot"]
        .iter()
        .map(|s| s.to_string())
        .collect(),
    action: ActionSpace::Discrete {
        name: "force".into(),
        values: vec![-FORCE, FORCE],
    },
    episode_limit: Some(EPISODE_LIMIT),
    terminates: true,
    reference: None,
});

/// CartPole-v1 observed as [x, ẋ, θ, θ̇] (gymnasium's order), pushed by −10 N or +10 N
/// (action 0 or 1).
#[derive(Debug, Clone, Copy, Default)]
pub struct CartPole;

impl System for CartPole {
    fn spec(&self) -> &SystemSpec {
        &SPEC
    }
    fn state_from_observation(&self, observation: &[f64]) -> Vec<f64> {
        observation.to_vec()
    }
    fn reward(&self, _observation: &[f64], _action: &[f64], _next: &[f64]) -> f64 {
        1.0
    }
    /// The cart's left and right edges, its centre, then the pole's tip (θ = 0 is upright).
    fn sketch(&self, s: &[f64]) -> Vec<[f32; 2]> {
        let (x, theta) = (s[0] as f32, s[2] as f32);
        let pole = 2.0 * LENGTH as f32;
        vec![
            [x - 0.25, 0.0],
            [x + 0.25, 0.0],
            [x, 0.0],
            [x + pole * theta.sin(), pole * theta.cos()],
        ]
    }
    fn terminated(&self, o: &[f64]) -> bool {
        o[0] < -X_THRESHOLD
            || o[0] > X_THRESHOLD
            || o[2] < -theta_threshold()
            || o[2] > theta_threshold()
    }
    fn simulator(&self) -> Option<&dyn Simulator> {
        Some(self)
    }
}

impl Simulator for CartPole {
    /// Each component uniform in [−0.05, 0.05] (gymnasium's reset).
    fn initial_state(&self, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..4).map(|_| rng.random_range(-0.05..=0.05)).collect()
    }
    fn advance(&self, state: &mut [f64], action: &[f64]) {
        let total_mass = MASS_POLE + MASS_CART;
        let polemass_length = MASS_POLE * LENGTH;
        let [x, x_dot, theta, theta_dot] = [state[0], state[1], state[2], state[3]];
        let force = if action[0] == 1.0 { FORCE } else { -FORCE };
        let (costheta, sintheta) = (theta.cos(), theta.sin());
        let temp = (force + polemass_length * (theta_dot * theta_dot) * sintheta) / total_mass;
        let thetaacc = (GRAVITY * sintheta - costheta * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * (costheta * costheta) / total_mass));
        let xacc = temp - polemass_length * thetaacc * costheta / total_mass;
        state[0] = x + TAU * x_dot;
        state[1] = x_dot + TAU * xacc;
        state[2] = theta + TAU * theta_dot;
        state[3] = theta_dot + TAU * thetaacc;
    }
    fn observe(&self, state: &[f64], out: &mut [f64]) {
        out.copy_from_slice(state);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terminates_outside_the_thresholds() {
        assert!(!CartPole.terminated(&[0.0, 0.0, 0.0, 0.0]));
        assert!(CartPole.terminated(&[2.41, 0.0, 0.0, 0.0]));
        assert!(CartPole.terminated(&[0.0, 0.0, -0.21, 0.0]));
        assert!(!CartPole.terminated(&[0.0, 0.0, 0.2, 0.0]));
    }

    #[test]
    fn pushing_right_accelerates_the_cart_right() {
        let mut s = vec![0.0; 4];
        CartPole.advance(&mut s, &[1.0]);
        CartPole.advance(&mut s, &[1.0]);
        assert!(s[0] > 0.0 && s[1] > 0.0 && s[3] < 0.0, "{s:?}");
    }
}
