//! Gymnasium's Pendulum-v1: swing a pendulum up with a bounded torque. The state is the
//! unwrapped angle and its rate; the observation is (cos θ, sin θ, θ̇), as in gymnasium.
//!
//! Every constant and the order of every operation follow `PendulumEnv.step` so that our
//! steps agree with gymnasium's float64 state to round-off.

use std::f64::consts::PI;
use std::sync::LazyLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ActionSpace, Observable, Simulator, System, SystemSpec};

const DT: f64 = 0.05;
const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;
const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;
/// Gymnasium's TimeLimit for Pendulum-v1.
const EPISODE_LIMIT: usize = 200;

static SPEC: LazyLock<SystemSpec> = LazyLock::new(|| SystemSpec {
    name: "pendulum".into(),
    dt: DT,
    observables: vec![
        Observable::real("cos_theta").bounded(-1.0, 1.0),
        Observable::real("sin_theta").bounded(-1.0, 1.0),
        Observable::real("theta_dot").bounded(-MAX_SPEED, MAX_SPEED),
    ],
    state: vec!["theta".into(), "theta_dot".into()],
    action: ActionSpace::Box {
        names: vec!["torque".into()],
        low: vec![-MAX_TORQUE],
        high: vec![MAX_TORQUE],
    },
    episode_limit: Some(EPISODE_LIMIT),
    terminates: false,
    reference: None,
});

/// Pendulum-v1 observed as [cos θ, sin θ, θ̇] (gymnasium's order), torque in [−2, 2] N·m.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pendulum;

impl System for Pendulum {
    fn spec(&self) -> &SystemSpec {
        &SPEC
    }
    fn state_from_observation(&self, o: &[f64]) -> Vec<f64> {
        vec![o[1].atan2(o[0]), o[2]]
    }
    /// −(θₙ² + 0.1 θ̇² + 0.001 u²) on the state *before* the step, θₙ the angle in [−π, π].
    fn reward(&self, observation: &[f64], action: &[f64], _next: &[f64]) -> f64 {
        let theta = observation[1].atan2(observation[0]);
        let thdot = observation[2];
        let u = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        -(theta * theta + 0.1 * thdot * thdot + 0.001 * (u * u))
    }
    /// Pivot and tip (θ = 0 is upright).
    fn sketch(&self, state: &[f64]) -> Vec<[f32; 2]> {
        vec![[0.0, 0.0], [state[0].sin() as f32, state[0].cos() as f32]]
    }
    fn simulator(&self) -> Option<&dyn Simulator> {
        Some(self)
    }
}

impl Simulator for Pendulum {
    /// θ uniform in [−π, π], θ̇ uniform in [−1, 1] (gymnasium's default reset bounds).
    fn initial_state(&self, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        vec![rng.random_range(-PI..=PI), rng.random_range(-1.0..=1.0)]
    }
    fn advance(&self, state: &mut [f64], action: &[f64]) {
        let (th, thdot) = (state[0], state[1]);
        let u = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        let newthdot = thdot + (3.0 * G / (2.0 * L) * th.sin() + 3.0 / (M * L * L) * u) * DT;
        let newthdot = newthdot.clamp(-MAX_SPEED, MAX_SPEED);
        state[0] = th + newthdot * DT;
        state[1] = newthdot;
    }
    fn observe(&self, state: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&[state[0].cos(), state[0].sin(), state[1]]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upright_at_rest_is_an_unstable_equilibrium_with_zero_cost() {
        let mut s = vec![0.0, 0.0];
        Pendulum.advance(&mut s, &[0.0]);
        assert_eq!(s, vec![0.0, 0.0]);
        let o = Pendulum.observation_of(&s);
        assert_eq!(Pendulum.reward(&o, &[0.0], &o), 0.0);
    }

    #[test]
    fn torque_and_speed_are_clipped() {
        let mut s = vec![PI / 2.0, 7.99];
        Pendulum.advance(&mut s, &[100.0]);
        assert_eq!(s[1], MAX_SPEED);
        let o = Pendulum.observation_of(&[PI, 0.0]);
        let r = Pendulum.reward(&o, &[5.0], &o);
        assert!((r + (PI * PI + 0.001 * 4.0)).abs() < 1e-12, "{r}");
    }
}
