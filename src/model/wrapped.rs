//! A model's predicted angles wrapped into [−π, π): the adaptor that applies it to any
//! [`Dynamics`], and the rule for when it applies (`--wrap-angles`).
//!
//! Why it is a choice: a logged system's angle is whatever the user's encoder reports,
//! usually wrapped, and a model that drifts past ±π would predict angles the system never
//! shows. The paper's raw-Acrobot models are left unwrapped (its code does not wrap), and
//! `auto` keeps that; `on` and `off` exist to measure the difference.

use anyhow::Result;
use rand_chacha::ChaCha8Rng;

use super::interface::Dynamics;
use crate::system::{ObservableKind, System};

/// When predicted angles are wrapped.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum WrapAngles {
    /// As the system says: logged systems wrap, the built-in ones follow the paper and do not.
    #[default]
    Auto,
    On,
    Off,
}

impl WrapAngles {
    pub fn applies_to(self, system: &dyn System) -> bool {
        match self {
            WrapAngles::Auto => system.wraps_predicted_angles(),
            WrapAngles::On => true,
            WrapAngles::Off => false,
        }
    }
}

/// θ ↦ θ − 2π·⌊(θ + π) / 2π⌋, in [−π, π).
pub fn wrap_angle(theta: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let wrapped = theta - TAU * ((theta + PI) / TAU).floor();
    // Rounding can land exactly on π; the interval is half-open.
    if wrapped >= PI {
        wrapped - TAU
    } else {
        wrapped
    }
}

/// `inner`'s predictions with the angle dimensions wrapped.
pub struct AngleWrapped<'a> {
    inner: &'a dyn Dynamics,
    angles: Vec<usize>,
}

impl<'a> AngleWrapped<'a> {
    /// Wraps `system`'s angle observables when `rule` applies to it; otherwise the adaptor
    /// passes every prediction through unchanged.
    pub fn new(inner: &'a dyn Dynamics, system: &dyn System, rule: WrapAngles) -> Self {
        let angles = if rule.applies_to(system) {
            system
                .spec()
                .observables
                .iter()
                .enumerate()
                .filter(|(_, o)| o.kind == ObservableKind::Angle)
                .map(|(j, _)| j)
                .collect()
        } else {
            vec![]
        };
        AngleWrapped { inner, angles }
    }

    fn wrap(&self, mut rows: Vec<f64>) -> Vec<f64> {
        let d = self.inner.observation_dim();
        if self.angles.is_empty() {
            return rows;
        }
        for row in rows.chunks_mut(d) {
            for &j in &self.angles {
                row[j] = wrap_angle(row[j]);
            }
        }
        rows
    }
}

impl Dynamics for AngleWrapped<'_> {
    fn observation_dim(&self) -> usize {
        self.inner.observation_dim()
    }
    fn is_deterministic(&self) -> bool {
        self.inner.is_deterministic()
    }
    fn predict_mean(&self, observations: &[f64], actions: &[f64]) -> Result<Vec<f64>> {
        Ok(self.wrap(self.inner.predict_mean(observations, actions)?))
    }
    fn sample(
        &self,
        observations: &[f64],
        actions: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<f64>> {
        Ok(self.wrap(self.inner.sample(observations, actions, rng)?))
    }
    // `step` is the trait's: the inner model's mean or draw, through the two above.
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn angles_land_in_the_half_open_interval() {
        for (theta, expected) in [
            (0.0, 0.0),
            (PI, -PI),
            (-PI, -PI),
            (3.0 * PI / 2.0, -PI / 2.0),
            (-3.0 * PI / 2.0, PI / 2.0),
            (7.0, 7.0 - 2.0 * PI),
            (-20.0, -20.0 + 6.0 * PI),
        ] {
            let w = wrap_angle(theta);
            assert!(
                (w - expected).abs() < 1e-12,
                "{theta} → {w}, expected {expected}"
            );
            assert!((-PI..PI).contains(&w));
        }
    }
}
