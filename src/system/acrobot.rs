//! The Gym "book" Acrobot: the equations of motion and one RK4 control step.
//!
//! Every constant and every post-step operation follows Gym's `AcrobotEnv` (book variant, no
//! torque noise) so that traces made by Gym, and the paper authors' data, are reproduced to
//! round-off.

use std::f64::consts::PI;

/// Full physical state: (θ1, θ2, θ̇1, θ̇2).
pub type State = [f64; 4];

pub const DT: f64 = 0.2;
pub const MAX_VEL_1: f64 = 4.0 * PI;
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
    fn reward_bounds() {
        assert_eq!(reward_of_angles(0.0, 0.0), 0.0);
        assert!((reward_of_angles(PI, 0.0) - 4.0).abs() < 1e-12);
    }
}
