//! A model's predictions kept where the system can be: angles wrapped into [−π, π)
//! (`--wrap-angles`) and bounded observables clipped into their bounds
//! (`--clip-observations`); the adaptor that applies both to any [`Dynamics`].
//!
//! Why wrapping is a choice: a logged system's angle is whatever the user's encoder reports,
//! usually wrapped, and a model that drifts past ±π would predict angles the system never
//! shows. The paper's raw-Acrobot models are left unwrapped (its code does not wrap), and
//! `auto` keeps that; `on` and `off` exist to measure the difference.
//!
//! Why clipping is a choice: the authors' model environment (`mbrltools/model_env.py` in
//! `ramp-kits/rl_simulator`) clips every sampled step to the gym observation space before
//! feeding it back, so a heavy-tailed draw cannot compound over a simulated future; the
//! paper's text does not say so. Off by default (our futures before the option); `on` clips
//! every observable with bounds except angles, which wrapping handles.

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
    /// Every angle observable is wrapped into [−π, π), whatever the system.
    On,
    /// Predicted angles pass unwrapped.
    Off,
}

impl WrapAngles {
    /// Whether predicted angles of `system` are wrapped under this rule.
    pub fn applies_to(self, system: &dyn System) -> bool {
        match self {
            WrapAngles::Auto => system.wraps_predicted_angles(),
            WrapAngles::On => true,
            WrapAngles::Off => false,
        }
    }
}

/// Whether predicted observations are clipped into the system's observable bounds.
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
pub enum ClipObservations {
    /// Predictions pass unchanged (the default, and what every run before the option did).
    #[default]
    Off,
    /// Every bounded observable that is not an angle is clipped, as the authors' model
    /// environment clips to the gym observation space.
    On,
}

impl ClipObservations {
    /// True when predictions pass unclipped.
    pub fn is_off(&self) -> bool {
        *self == ClipObservations::Off
    }
}

pub(crate) use crate::system::spec::wrap_angle;

/// `inner`'s predictions with the angle dimensions wrapped and, when asked, the bounded ones
/// clipped.
pub struct Constrained<'a> {
    inner: &'a dyn Dynamics,
    angles: Vec<usize>,
    /// (dimension, low, high) of every clipped observable.
    bounds: Vec<(usize, f64, f64)>,
}

impl<'a> Constrained<'a> {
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
        Constrained {
            inner,
            angles,
            bounds: vec![],
        }
    }

    /// Also clips `system`'s bounded observables (angles excepted) when `rule` is on.
    pub fn clipped(mut self, system: &dyn System, rule: ClipObservations) -> Self {
        self.bounds = match rule {
            ClipObservations::Off => vec![],
            ClipObservations::On => system
                .spec()
                .observables
                .iter()
                .enumerate()
                .filter(|(_, o)| o.kind != ObservableKind::Angle)
                .filter_map(|(j, o)| match (o.low, o.high) {
                    (None, None) => None,
                    (low, high) => Some((
                        j,
                        low.unwrap_or(f64::NEG_INFINITY),
                        high.unwrap_or(f64::INFINITY),
                    )),
                })
                .collect(),
        };
        self
    }

    fn wrap(&self, mut rows: Vec<f64>) -> Vec<f64> {
        let d = self.inner.observation_dim();
        if self.angles.is_empty() && self.bounds.is_empty() {
            return rows;
        }
        for row in rows.chunks_mut(d) {
            for &j in &self.angles {
                row[j] = wrap_angle(row[j]);
            }
            for &(j, low, high) in &self.bounds {
                // NaN and ±inf stay as they are: a diverged model shows as such, not as a
                // bound (the Python environments then refuse the step, naming the row).
                if row[j].is_finite() {
                    row[j] = row[j].clamp(low, high);
                }
            }
        }
        rows
    }
}

impl Dynamics for Constrained<'_> {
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

    /// Predicts every observation times `gain` (a model that runs away).
    struct Scaled(f64);
    impl Dynamics for Scaled {
        fn observation_dim(&self) -> usize {
            4
        }
        fn is_deterministic(&self) -> bool {
            true
        }
        fn predict_mean(&self, observations: &[f64], _: &[f64]) -> Result<Vec<f64>> {
            Ok(observations.iter().map(|v| v * self.0).collect())
        }
        fn sample(&self, o: &[f64], a: &[f64], _: &mut ChaCha8Rng) -> Result<Vec<f64>> {
            self.predict_mean(o, a)
        }
    }

    #[test]
    fn clipping_bounds_the_velocities_and_leaves_the_angles_to_wrapping() {
        let acrobot: &'static dyn System = &crate::system::acrobot::Acrobot;
        let model = Scaled(100.0);
        let obs = [0.5, -0.5, 1.0, -1.0, 0.01, 0.02, 0.03, -0.04];
        let plain = Constrained::new(&model, acrobot, WrapAngles::Off)
            .clipped(acrobot, ClipObservations::Off)
            .predict_mean(&obs, &[0.0, 0.0])
            .unwrap();
        assert_eq!(plain, obs.iter().map(|v| v * 100.0).collect::<Vec<_>>());
        let clipped = Constrained::new(&model, acrobot, WrapAngles::Off)
            .clipped(acrobot, ClipObservations::On)
            .predict_mean(&obs, &[0.0, 0.0])
            .unwrap();
        // θ1, θ2 unclipped (50, −50); θ̇1 ∈ ±4π, θ̇2 ∈ ±9π (gym's MAX_VEL_1, MAX_VEL_2); the
        // second row is inside every bound and passes unchanged.
        assert_eq!(
            clipped,
            vec![50.0, -50.0, 4.0 * PI, -9.0 * PI, 1.0, 2.0, 3.0, -4.0]
        );
        let both = Constrained::new(&model, acrobot, WrapAngles::On)
            .clipped(acrobot, ClipObservations::On)
            .predict_mean(&obs, &[0.0, 0.0])
            .unwrap();
        assert_eq!(both[0], wrap_angle(50.0));
        assert_eq!(both[2], 4.0 * PI);
        // sincos: cos and sin clipped into [−1, 1].
        let sincos: &'static dyn System = &crate::system::acrobot::AcrobotSincos;
        struct Six;
        impl Dynamics for Six {
            fn observation_dim(&self) -> usize {
                6
            }
            fn is_deterministic(&self) -> bool {
                true
            }
            fn predict_mean(&self, o: &[f64], _: &[f64]) -> Result<Vec<f64>> {
                Ok(o.iter().map(|v| v * 3.0).collect())
            }
            fn sample(&self, o: &[f64], a: &[f64], _: &mut ChaCha8Rng) -> Result<Vec<f64>> {
                self.predict_mean(o, a)
            }
        }
        let six = Constrained::new(&Six, sincos, WrapAngles::Auto)
            .clipped(sincos, ClipObservations::On)
            .predict_mean(&[0.5, -0.5, 0.2, 0.9, 5.0, -10.0], &[0.0])
            .unwrap();
        assert_eq!(
            six,
            vec![1.0, -1.0, 0.6000000000000001, 1.0, 4.0 * PI, -9.0 * PI]
        );
    }

    #[test]
    fn a_diverged_prediction_is_not_clipped_into_a_bound() {
        let acrobot: &'static dyn System = &crate::system::acrobot::Acrobot;
        for gain in [f64::INFINITY, f64::NEG_INFINITY] {
            let out = Constrained::new(&Scaled(gain), acrobot, WrapAngles::Off)
                .clipped(acrobot, ClipObservations::On)
                .predict_mean(&[0.5, -0.5, 1.0, -1.0], &[0.0])
                .unwrap();
            // θ̇1 = gain·1 and θ̇2 = gain·(−1): left infinite, where a clamp made them ±4π, ±9π.
            assert_eq!((out[2], out[3]), (gain, -gain), "{out:?}");
        }
        let nan = Constrained::new(&Scaled(f64::NAN), acrobot, WrapAngles::Off)
            .clipped(acrobot, ClipObservations::On)
            .predict_mean(&[0.5, -0.5, 1.0, -1.0], &[0.0])
            .unwrap();
        assert!(nan[2].is_nan() && nan[3].is_nan());
    }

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
