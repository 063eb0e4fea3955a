//! A planner's name and settings: `rs:100`, `cem:500`, `icem:100`, `mppi:100`, with a
//! `true-` prefix for planning on the true dynamics and optional `,key=value` settings
//! (`icem:100,horizon=30,beta=2.5`). The name is canonical: it lists exactly the settings
//! that differ from the method's defaults, so traces and run folders say what planned them
//! and `--resume` parses it back.

use std::fmt;
use std::str::FromStr;

use anyhow::{bail, Context, Result};

/// A planning method, as a planner's name starts (`rs`, `cem`, `icem`, `mppi`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Random shooting: uniform random sequences, the best one's first action taken.
    RandomShooting,
    /// The cross-entropy method: categorical over discrete actions (the paper's), Gaussian in
    /// a box.
    Cem,
    /// Pinneri et al. 2020, "Sample-efficient cross-entropy method for real-time planning".
    Icem,
    /// Williams et al. 2017, "Information theoretic MPC for model-based reinforcement learning".
    Mppi,
}

impl Method {
    fn key(self) -> &'static str {
        match self {
            Method::RandomShooting => "rs",
            Method::Cem => "cem",
            Method::Icem => "icem",
            Method::Mppi => "mppi",
        }
    }

    /// Iterations per planning step: the paper's CEM uses 5; iCEM's paper 3 for its
    /// real-time settings; MPPI updates its nominal plan once per step (Williams et al.).
    fn default_iterations(self) -> usize {
        match self {
            Method::RandomShooting => 1,
            Method::Cem => 5,
            Method::Icem => 3,
            Method::Mppi => 1,
        }
    }
}

/// The paper's planning horizon L (10 steps, 2 s on Acrobot; only 0.5 s on Pendulum).
pub(super) const DEFAULT_HORIZON: usize = 10;
/// iCEM's coloured-noise exponent: 2.0 is the iCEM paper's choice for most of its tasks
/// (pink noise is 1.0, white 0.0); smoother sequences suit Pendulum-like swing-ups.
pub(super) const DEFAULT_BETA: f64 = 2.0;
/// MPPI's temperature λ, in reward units over the horizon: weights are exp((R − max R)/λ).
/// Measured on the true dynamics (10 episodes × 200 steps, n = 100): λ = 1 averages
/// Acrobot's nearly flat returns from rest into no torque at all (mean reward 0.003); from
/// λ = 0.1 down MPPI matches RS(100), and Pendulum (horizon 30) is the same from 0.3 to 0.03.
pub(super) const DEFAULT_TEMPERATURE: f64 = 0.1;
/// MPPI's noise σ as a fraction of each action dimension's half-width. Measured as above:
/// Acrobot 2.21 ± 0.03 with 1.0 against 2.02 ± 0.08 with 0.5 (RS(100): 2.11 ± 0.06);
/// Pendulum −0.97 ± 0.22 against −0.91 ± 0.17, within each other's CI.
pub(super) const DEFAULT_NOISE: f64 = 1.0;
/// The longest horizon a planner takes: far beyond any useful plan, small enough that the
/// rollout buffers stay bounded.
const MAX_HORIZON: usize = 10_000;

const KNOWN: &str = "rs:N, cem:N, icem:N, mppi:N, and true-rs:N, true-cem:N, true-icem:N, true-mppi:N, each with optional ,horizon=H (all), ,iterations=K (cem, icem, mppi), ,beta=B (icem), ,temperature=T and ,noise=S (mppi)";

/// A planner's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannerSpec {
    /// The method, from the name's head (`rs`, `cem`, `icem`, `mppi`).
    pub method: Method,
    /// RS and CEM: sequences evaluated per planning step (CEM: over all its iterations).
    /// iCEM: the first iteration's population, as the iCEM paper defines N (later iterations
    /// shrink by its decay factor). MPPI: samples per iteration.
    pub sequences: usize,
    /// Planning horizon L in steps (default 10, the paper's).
    pub horizon: usize,
    /// Plan on the true dynamics instead of a model.
    pub on_true_dynamics: bool,
    /// Iterations per planning step (defaults: RS 1, CEM 5, iCEM 3, MPPI 1).
    pub iterations: usize,
    /// CEM's elite size (50), at most half of each iteration's population.
    pub cem_elite: usize,
    /// CEM's smoothing (0.1): the weight of the old distribution when it is refitted to the elite.
    pub cem_smoothing: f64,
    /// iCEM's coloured-noise exponent β.
    pub beta: f64,
    /// MPPI's temperature λ.
    pub temperature: f64,
    /// MPPI's noise σ, a fraction of each action dimension's half-width.
    pub noise: f64,
}

impl PlannerSpec {
    /// Parses a planner name (`icem:100,horizon=30`), refusing unknown methods and bad settings.
    pub fn parse(name: &str) -> Result<Self> {
        let mut parts = name.split(',');
        let head = parts.next().unwrap_or_default();
        let (on_true, rest) = match head.strip_prefix("true-") {
            Some(r) => (true, r),
            None => (false, head),
        };
        let (method, n) = rest
            .split_once(':')
            .with_context(|| format!("unknown planner '{name}' (known: {KNOWN})"))?;
        let method = match method {
            "rs" => Method::RandomShooting,
            "cem" => Method::Cem,
            "icem" => Method::Icem,
            "mppi" => Method::Mppi,
            _ => bail!("unknown planner '{name}' (known: {KNOWN})"),
        };
        let sequences: usize = n.parse().ok().filter(|&n| n >= 1).with_context(|| {
            format!("planner '{name}': the number of sequences must be a positive integer")
        })?;
        let mut spec = PlannerSpec {
            method,
            sequences,
            horizon: DEFAULT_HORIZON,
            on_true_dynamics: on_true,
            iterations: method.default_iterations(),
            cem_elite: 50,
            cem_smoothing: 0.1,
            beta: DEFAULT_BETA,
            temperature: DEFAULT_TEMPERATURE,
            noise: DEFAULT_NOISE,
        };
        for setting in parts {
            let (key, value) = setting.split_once('=').with_context(|| {
                format!("planner '{name}': '{setting}' is not a key=value setting")
            })?;
            spec.set(key, value)
                .with_context(|| format!("planner '{name}'"))?;
        }
        spec.validate()
            .with_context(|| format!("planner '{name}'"))?;
        Ok(spec)
    }

    /// Sets one setting from its text (`horizon`, `iterations`, `beta`, `temperature`,
    /// `noise`), refusing a setting the method does not have.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let m = self.method;
        let applies = match key {
            "horizon" => true,
            "iterations" => m != Method::RandomShooting,
            "beta" => m == Method::Icem,
            "temperature" | "noise" => m == Method::Mppi,
            _ => bail!(
                "unknown setting '{key}' (known: horizon, iterations, beta, temperature, noise)"
            ),
        };
        if !applies {
            bail!("{key} is not a setting of {}", m.key());
        }
        let number = || -> Result<f64> {
            value
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| format!("{key} must be a finite number, got '{value}'"))
        };
        let count = || -> Result<usize> {
            value
                .parse::<usize>()
                .ok()
                .filter(|&v| v >= 1)
                .with_context(|| format!("{key} must be a positive integer, got '{value}'"))
        };
        match key {
            "horizon" => self.horizon = count()?,
            "iterations" => self.iterations = count()?,
            "beta" => self.beta = number()?,
            "temperature" => self.temperature = number()?,
            _ => self.noise = number()?,
        }
        self.validate()
    }

    fn validate(&self) -> Result<()> {
        if self.horizon > MAX_HORIZON {
            bail!(
                "horizon must be at most {MAX_HORIZON}, got {}",
                self.horizon
            );
        }
        if self.method == Method::Cem && self.sequences < self.iterations {
            bail!(
                "CEM needs at least {} sequences (one per iteration)",
                self.iterations
            );
        }
        if !(0.0..=4.0).contains(&self.beta) {
            bail!(
                "beta must be within [0, 4] (0: white noise, 2: the iCEM default), got {}",
                self.beta
            );
        }
        if self.temperature <= 0.0 {
            bail!("temperature must be positive, got {}", self.temperature);
        }
        if self.noise <= 0.0 {
            bail!(
                "noise must be positive (a fraction of each action's half-width), got {}",
                self.noise
            );
        }
        Ok(())
    }

    /// Settings given on the command line (`--horizon`, `--beta`, …) over the name's.
    pub fn with_settings(mut self, settings: &[(&str, String)]) -> Result<Self> {
        let name = self.name();
        for (key, value) in settings {
            self.set(key, value)
                .with_context(|| format!("planner '{name}', --{key}"))?;
        }
        Ok(self)
    }

    /// The canonical name: method, sequences, and only the settings that differ from the defaults.
    pub fn name(&self) -> String {
        let mut s = format!(
            "{}{}:{}",
            if self.on_true_dynamics { "true-" } else { "" },
            self.method.key(),
            self.sequences
        );
        if self.horizon != DEFAULT_HORIZON {
            s += &format!(",horizon={}", self.horizon);
        }
        if self.method != Method::RandomShooting
            && self.iterations != self.method.default_iterations()
        {
            s += &format!(",iterations={}", self.iterations);
        }
        if self.method == Method::Icem && self.beta != DEFAULT_BETA {
            s += &format!(",beta={}", self.beta);
        }
        if self.method == Method::Mppi {
            if self.temperature != DEFAULT_TEMPERATURE {
                s += &format!(",temperature={}", self.temperature);
            }
            if self.noise != DEFAULT_NOISE {
                s += &format!(",noise={}", self.noise);
            }
        }
        s
    }
}

impl FromStr for PlannerSpec {
    type Err = anyhow::Error;
    fn from_str(name: &str) -> Result<Self> {
        PlannerSpec::parse(name)
    }
}

impl fmt::Display for PlannerSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

/// The planner settings every planning command takes besides the planner's name; they
/// override the name's own settings.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct PlannerSettings {
    /// Planning horizon in steps [default: 10, the paper's].
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Iterations per planning step (cem, icem, mppi) [defaults: 5, 3, 1].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// iCEM's coloured-noise exponent β [default: 2.0].
    #[arg(long, allow_hyphen_values = true)]
    pub beta: Option<f64>,
    /// MPPI's temperature λ, in reward units over the horizon [default: 0.1].
    #[arg(long, allow_hyphen_values = true)]
    pub temperature: Option<f64>,
    /// MPPI's noise σ as a fraction of each action's half-width [default: 1.0].
    #[arg(long, allow_hyphen_values = true)]
    pub noise: Option<f64>,
}

impl PlannerSettings {
    /// True when any setting was given.
    pub fn any(&self) -> bool {
        self.horizon.is_some()
            || self.iterations.is_some()
            || self.beta.is_some()
            || self.temperature.is_some()
            || self.noise.is_some()
    }

    /// `spec` with the given settings laid over its own; an error for one its method lacks.
    pub fn apply(&self, spec: PlannerSpec) -> Result<PlannerSpec> {
        let mut given: Vec<(&str, String)> = vec![];
        if let Some(v) = self.horizon {
            given.push(("horizon", v.to_string()));
        }
        if let Some(v) = self.iterations {
            given.push(("iterations", v.to_string()));
        }
        if let Some(v) = self.beta {
            given.push(("beta", v.to_string()));
        }
        if let Some(v) = self.temperature {
            given.push(("temperature", v.to_string()));
        }
        if let Some(v) = self.noise {
            given.push(("noise", v.to_string()));
        }
        spec.with_settings(&given)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_with_their_settings() {
        for name in [
            "rs:100",
            "true-cem:500",
            "icem:100,horizon=30,beta=2.5",
            "true-mppi:50,iterations=2,temperature=0.5,noise=0.3",
        ] {
            assert_eq!(PlannerSpec::parse(name).unwrap().name(), name);
        }
        // Defaults given explicitly are left out of the canonical name.
        let s = PlannerSpec::parse("icem:100,horizon=10,beta=2").unwrap();
        assert_eq!(s.name(), "icem:100");
        assert_eq!((s.iterations, s.beta), (3, 2.0));
    }

    #[test]
    fn bad_settings_are_refused_with_the_reason() {
        for (name, why) in [
            ("icem:0", "positive integer"),
            ("mppi:10,temperature=-1", "temperature must be positive"),
            ("mppi:10,temperature=nan", "finite number"),
            ("rs:10,beta=2", "beta is not a setting of rs"),
            ("icem:10,horizon=0", "positive integer"),
            ("icem:10,beta=9", "within [0, 4]"),
            ("pso:10", "unknown planner"),
            ("icem:10,colour", "key=value"),
        ] {
            let e = format!("{:#}", PlannerSpec::parse(name).unwrap_err());
            assert!(e.contains(why), "{name}: {e}");
        }
        let e = PlannerSettings {
            temperature: Some(-0.5),
            ..Default::default()
        }
        .apply(PlannerSpec::parse("mppi:10").unwrap())
        .unwrap_err();
        assert!(format!("{e:#}").contains("--temperature"), "{e:#}");
    }
}
