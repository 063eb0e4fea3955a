//! The Gym "book" Acrobot, observed two ways (`acrobot`: raw angles; `acrobot_sincos`: Gym's
//! cos/sin observation): the equations of motion, one RK4 control step, the paper's reward and
//! its reference scores.
//!
//! Every constant and every post-step operation follows Gym's `AcrobotEnv` (book variant, no
//! torque noise) so that traces made by Gym, and the paper authors' data, are reproduced to
//! round-off.

use std::f64::consts::PI;
use std::sync::LazyLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{ActionSpace, Observable, ReferenceScores, Simulator, System, SystemSpec};

/// Full physical state: (θ1, θ2, θ̇1, θ̇2).
pub type State = [f64; 4];

/// One control step, in seconds (Gym's `dt`).
pub const DT: f64 = 0.2;
/// Bound of |θ̇1|, in rad/s: the step clips the first joint's velocity to it.
pub const MAX_VEL_1: f64 = 4.0 * PI;
/// Bound of |θ̇2|, in rad/s: the step clips the second joint's velocity to it.
pub const MAX_VEL_2: f64 = 9.0 * PI;
/// Action index → torque.
pub const TORQUES: [f64; 3] = [-1.0, 0.0, 1.0];

const M1: f64 = 1.0;
const M2: f64 = 1.0;
const L1: f64 = 1.0;
const LC1: f64 = 0.5;
const LC2: f64 = 0.5;
const I1: f64 = 1.0;
const I2: f64 = 1.0;
const G: f64 = 9.8;

/// Time derivative of (θ1, θ2, θ̇1, θ̇2) under a constant torque (Gym's `_dsdt`, "book").
fn derivatives(s: &State, torque: f64) -> State {
    let [theta1, theta2, dtheta1, dtheta2] = *s;
    let d1 = M1 * LC1 * LC1 + M2 * (L1 * L1 + LC2 * LC2 + 2.0 * L1 * LC2 * theta2.cos()) + I1 + I2;
    let d2 = M2 * (LC2 * LC2 + L1 * LC2 * theta2.cos()) + I2;
    let phi2 = M2 * LC2 * G * (theta1 + theta2 - PI / 2.0).cos();
    let phi1 = -M2 * L1 * LC2 * (dtheta2 * dtheta2) * theta2.sin()
        - 2.0 * M2 * L1 * LC2 * dtheta2 * dtheta1 * theta2.sin()
        + (M1 * LC1 + M2 * L1) * G * (theta1 - PI / 2.0).cos()
        + phi2;
    let ddtheta2 =
        (torque + d2 / d1 * phi1 - M2 * L1 * LC2 * (dtheta1 * dtheta1) * theta2.sin() - phi2)
            / (M2 * LC2 * LC2 + I2 - d2 * d2 / d1);
    let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    [dtheta1, dtheta2, ddtheta1, ddtheta2]
}

fn axpy(y: &State, a: f64, k: &State) -> State {
    [
        y[0] + a * k[0],
        y[1] + a * k[1],
        y[2] + a * k[2],
        y[3] + a * k[3],
    ]
}

/// Gym's `wrap`: shifts by whole periods, so values already inside are left bit-identical.
pub fn wrap_angle(mut x: f64) -> f64 {
    let diff = 2.0 * PI;
    while x > PI {
        x -= diff;
    }
    while x < -PI {
        x += diff;
    }
    x
}

/// One control step: classical RK4 over [0, DT] with the torque held, then wrap and clip.
pub fn step(s: &State, torque: f64) -> State {
    let half = DT / 2.0;
    let k1 = derivatives(s, torque);
    let k2 = derivatives(&axpy(s, half, &k1), torque);
    let k3 = derivatives(&axpy(s, half, &k2), torque);
    let k4 = derivatives(&axpy(s, DT, &k3), torque);
    let mut next = [0.0; 4];
    for i in 0..4 {
        next[i] = s[i] + DT / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    [
        wrap_angle(next[0]),
        wrap_angle(next[1]),
        next[2].clamp(-MAX_VEL_1, MAX_VEL_1),
        next[3].clamp(-MAX_VEL_2, MAX_VEL_2),
    ]
}

/// The paper's reward, a function of the angles only: 2 − cos θ1 − cos(θ1 + θ2), in [0, 4].
pub fn reward_of_angles(theta1: f64, theta2: f64) -> f64 {
    2.0 - theta1.cos() - (theta1 + theta2).cos()
}

/// Mean reward of the random policy on the Acrobot (the reference random traces).
pub const MAR_RANDOM: f64 = 0.11874351302961099;
/// Mean reward of random shooting (n=100, L=10) on the true dynamics (the reference traces).
pub const MAR_OPTIMUM: f64 = 2.084043129118557;

const REFERENCE: ReferenceScores = ReferenceScores {
    mar_random: MAR_RANDOM,
    mar_optimum: MAR_OPTIMUM,
    source: "the paper authors' reference traces (random policy; RS(100) on the true dynamics)",
};

/// Names of the four full-state components, shared by both observations.
pub const STATE_NAMES: [&str; 4] = ["theta_1", "theta_2", "theta_dot_1", "theta_dot_2"];

fn spec(name: &str, observables: Vec<Observable>) -> SystemSpec {
    SystemSpec {
        name: name.into(),
        dt: DT,
        observables,
        state: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
        action: ActionSpace::Discrete {
            name: "torque".into(),
            values: TORQUES.to_vec(),
        },
        // The paper's episodes are as long as asked (Gym's TimeLimit of 500 is not applied).
        episode_limit: None,
        terminates: false,
        reference: Some(REFERENCE),
    }
}

fn velocities() -> [Observable; 2] {
    [
        Observable::real("theta_dot_1").bounded(-MAX_VEL_1, MAX_VEL_1),
        Observable::real("theta_dot_2").bounded(-MAX_VEL_2, MAX_VEL_2),
    ]
}

static RAW_SPEC: LazyLock<SystemSpec> = LazyLock::new(|| {
    let mut obs = vec![
        Observable::angle("theta_1").bounded(-PI, PI),
        Observable::angle("theta_2").bounded(-PI, PI),
    ];
    obs.extend(velocities());
    spec("acrobot", obs)
});

static SINCOS_SPEC: LazyLock<SystemSpec> = LazyLock::new(|| {
    let mut obs: Vec<Observable> = ["cos_theta_1", "sin_theta_1", "cos_theta_2", "sin_theta_2"]
        .iter()
        .map(|n| Observable::real(n).bounded(-1.0, 1.0))
        .collect();
    obs.extend(velocities());
    spec("acrobot_sincos", obs)
});

/// Acrobot observed by its raw angles: [θ1, θ2, θ̇1, θ̇2].
#[derive(Debug, Clone, Copy, Default)]
pub struct Acrobot;

/// Acrobot observed as [cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2] (Gym's order).
#[derive(Debug, Clone, Copy, Default)]
pub struct AcrobotSincos;

fn initial_state(seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..4).map(|_| rng.random_range(-0.1..=0.1)).collect()
}

fn advance(state: &mut [f64], action: &[f64]) {
    let s: State = state.try_into().expect("an Acrobot state has 4 components");
    state.copy_from_slice(&step(&s, TORQUES[action[0] as usize]));
}

impl System for Acrobot {
    fn spec(&self) -> &SystemSpec {
        &RAW_SPEC
    }
    fn state_from_observation(&self, observation: &[f64]) -> Vec<f64> {
        observation.to_vec()
    }
    fn reward(&self, _observation: &[f64], _action: &[f64], next: &[f64]) -> f64 {
        reward_of_angles(next[0], next[1])
    }
    fn sketch(&self, state: &[f64]) -> Vec<[f32; 2]> {
        link_points(state)
    }
    fn simulator(&self) -> Option<&dyn Simulator> {
        Some(self)
    }
}

impl Simulator for Acrobot {
    fn initial_state(&self, seed: u64) -> Vec<f64> {
        initial_state(seed)
    }
    fn advance(&self, state: &mut [f64], action: &[f64]) {
        advance(state, action)
    }
    fn observe(&self, state: &[f64], out: &mut [f64]) {
        out.copy_from_slice(state);
    }
}

impl System for AcrobotSincos {
    fn spec(&self) -> &SystemSpec {
        &SINCOS_SPEC
    }
    fn state_from_observation(&self, o: &[f64]) -> Vec<f64> {
        vec![o[1].atan2(o[0]), o[3].atan2(o[2]), o[4], o[5]]
    }
    fn reward(&self, _observation: &[f64], _action: &[f64], o: &[f64]) -> f64 {
        // cos(θ1 + θ2) = cos θ1 cos θ2 − sin θ1 sin θ2: no angle recovery needed.
        2.0 - o[0] - (o[0] * o[2] - o[1] * o[3])
    }
    fn sketch(&self, state: &[f64]) -> Vec<[f32; 2]> {
        link_points(state)
    }
    fn simulator(&self) -> Option<&dyn Simulator> {
        Some(self)
    }
    fn linear_recipe_twin(&self) -> Option<&'static str> {
        Some("acrobot")
    }
}

impl Simulator for AcrobotSincos {
    fn initial_state(&self, seed: u64) -> Vec<f64> {
        initial_state(seed)
    }
    fn advance(&self, state: &mut [f64], action: &[f64]) {
        advance(state, action)
    }
    fn observe(&self, state: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&[
            state[0].cos(),
            state[0].sin(),
            state[1].cos(),
            state[1].sin(),
            state[2],
            state[3],
        ]);
    }
}

/// Pivot, elbow and tip of the acrobot (links of length 1, y up, hanging down at rest).
pub fn link_points(s: &[f64]) -> Vec<[f32; 2]> {
    let elbow = [s[0].sin(), -s[0].cos()];
    let tip = [
        elbow[0] + (s[0] + s[1]).sin(),
        elbow[1] - (s[0] + s[1]).cos(),
    ];
    vec![
        [0.0, 0.0],
        [elbow[0] as f32, elbow[1] as f32],
        [tip[0] as f32, tip[1] as f32],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rest_is_an_equilibrium() {
        let s = step(&[0.0; 4], 0.0);
        assert!(s.iter().all(|v| v.abs() < 1e-15), "{s:?}");
    }

    #[test]
    fn velocities_are_clipped_and_angles_wrapped() {
        let s = step(&[3.1, -3.1, 12.5, 28.0], 1.0);
        assert!(s[0].abs() <= PI && s[1].abs() <= PI);
        assert!(s[2].abs() <= MAX_VEL_1 && s[3].abs() <= MAX_VEL_2);
        assert_eq!(wrap_angle(0.5), 0.5);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
    }

    #[test]
    fn sincos_reward_equals_raw_reward() {
        let s = [0.7, -2.1, 0.3, 1.0];
        let raw = Acrobot.reward(&[], &[0.0], &Acrobot.observation_of(&s));
        let sc = AcrobotSincos.reward(&[], &[0.0], &AcrobotSincos.observation_of(&s));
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
    fn reward_bounds() {
        assert_eq!(reward_of_angles(0.0, 0.0), 0.0);
        assert!((reward_of_angles(PI, 0.0) - 4.0).abs() < 1e-12);
    }
}
