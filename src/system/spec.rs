//! The system specification: what a system's observations and actions are, how often it is
//! stepped and when its episodes end. Every later stage (traces, schemas, features, models,
//! planners, reports) takes sizes, names and timing from here, and the spec travels inside
//! each trace's metadata so that a file explains itself.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// How an observable is represented, which decides its model features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind", content = "classes")]
pub enum ObservableKind {
    /// A real number, fed to models as is.
    Real,
    /// An angle in radians: models see [θ, sin θ, cos θ] (the paper's raw-angle features).
    Angle,
    /// 0 or 1.
    Binary,
    /// One of `n` classes, coded 0..n.
    Categorical(u32),
}

impl ObservableKind {
    /// The kind as specs and messages spell it (`real`, `angle`, `binary`, `categorical(n)`).
    pub fn label(&self) -> String {
        match self {
            ObservableKind::Real => "real".into(),
            ObservableKind::Angle => "angle".into(),
            ObservableKind::Binary => "binary".into(),
            ObservableKind::Categorical(n) => format!("categorical({n})"),
        }
    }

    /// Binary and categorical observables take class codes 0..n, not real values.
    pub fn is_discrete(&self) -> bool {
        self.classes().is_some()
    }

    /// True when `v` is one of a discrete observable's codes 0..n (false for real kinds).
    pub fn holds_code(&self, v: f64) -> bool {
        self.classes()
            .is_some_and(|n| v.fract() == 0.0 && (0.0..f64::from(n)).contains(&v))
    }

    /// The number of classes of a discrete observable (2 for a binary one).
    pub fn classes(&self) -> Option<u32> {
        match self {
            ObservableKind::Binary => Some(2),
            ObservableKind::Categorical(n) => Some(*n),
            ObservableKind::Real | ObservableKind::Angle => None,
        }
    }
}

/// θ ↦ θ − 2π·⌊(θ + π) / 2π⌋, in [−π, π): the one meaning of an `angle` observable inside
/// mbrl, whatever convention the source counted turns in (a continuous joint's or a multi-turn
/// encoder's accumulated position). Values already inside are returned bit for bit.
pub(crate) fn wrap_angle(theta: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if (-PI..PI).contains(&theta) {
        return theta;
    }
    let wrapped = theta - TAU * ((theta + PI) / TAU).floor();
    // Rounding can land exactly on π; the interval is half-open.
    if wrapped >= PI {
        wrapped - TAU
    } else {
        wrapped
    }
}

/// One component of the observation: its name, its kind and the bounds it is known to keep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observable {
    /// The observable's name in traces (its field of the observation, its CSV column).
    pub name: String,
    /// How the value is represented (stored flat as `kind` and, when categorical, `classes`).
    #[serde(flatten)]
    pub kind: ObservableKind,
    /// Lowest value the system produces, if known (None for imported data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub low: Option<f64>,
    /// Highest value the system produces, if known (None for imported data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub high: Option<f64>,
}

impl Observable {
    /// An unbounded real observable.
    pub fn real(name: &str) -> Self {
        Observable {
            name: name.into(),
            kind: ObservableKind::Real,
            low: None,
            high: None,
        }
    }
    /// An unbounded angle observable, in radians.
    pub fn angle(name: &str) -> Self {
        Observable {
            kind: ObservableKind::Angle,
            ..Observable::real(name)
        }
    }
    /// The same observable, known to stay within [low, high].
    pub fn bounded(mut self, low: f64, high: f64) -> Self {
        self.low = Some(low);
        self.high = Some(high);
        self
    }
}

/// What a policy may send to the system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "type")]
pub enum ActionSpace {
    /// A choice among fixed inputs: the action is an index into `values`, the applied input
    /// `values[index]` (Acrobot: index 0/1/2 → torque −1/0/+1 N·m).
    Discrete {
        /// The input's name (a Parquet column and a log field).
        name: String,
        /// The inputs the indices choose among, in index order.
        values: Vec<f64>,
    },
    /// A vector of continuous inputs, one per name, each within [low, high].
    Box {
        /// The input names, one per dimension of the action.
        names: Vec<String>,
        /// Lower bound of each input.
        low: Vec<f64>,
        /// Upper bound of each input.
        high: Vec<f64>,
    },
}

impl ActionSpace {
    /// Numbers per action: 1 for a discrete space (the index), one per input for a box.
    pub fn dim(&self) -> usize {
        match self {
            ActionSpace::Discrete { .. } => 1,
            ActionSpace::Box { names, .. } => names.len(),
        }
    }
    /// The applied input names (discrete: the one input the index selects).
    pub fn names(&self) -> Vec<&str> {
        match self {
            ActionSpace::Discrete { name, .. } => vec![name.as_str()],
            ActionSpace::Box { names, .. } => names.iter().map(String::as_str).collect(),
        }
    }
    /// True for a discrete space (the action is an index).
    pub fn is_discrete(&self) -> bool {
        matches!(self, ActionSpace::Discrete { .. })
    }
    /// Number of discrete actions (None for a box).
    pub fn count(&self) -> Option<usize> {
        match self {
            ActionSpace::Discrete { values, .. } => Some(values.len()),
            ActionSpace::Box { .. } => None,
        }
    }
    /// The physical inputs applied for an action (discrete: looks the index up).
    pub fn applied(&self, action: &[f64]) -> Vec<f64> {
        match self {
            ActionSpace::Discrete { values, .. } => vec![values[action[0] as usize]],
            ActionSpace::Box { .. } => action.to_vec(),
        }
    }
    /// Checks one action: a valid index, or finite values inside the box.
    pub fn check(&self, action: &[f64]) -> Result<()> {
        if action.len() != self.dim() {
            bail!(
                "an action has {} values, the action space {}",
                action.len(),
                self.dim()
            );
        }
        match self {
            ActionSpace::Discrete { values, .. } => {
                let a = action[0];
                if a.fract() != 0.0 || a < 0.0 || a as usize >= values.len() {
                    bail!("action {a} is not an action index 0..{}", values.len() - 1);
                }
            }
            ActionSpace::Box { names, low, high } => {
                for (j, v) in action.iter().enumerate() {
                    if !(low[j]..=high[j]).contains(v) {
                        bail!(
                            "action {} = {v} is outside [{}, {}]",
                            names[j],
                            low[j],
                            high[j]
                        );
                    }
                }
            }
        }
        Ok(())
    }
    /// Checks one action as [`ActionSpace::check`] does, but takes a box value that lies
    /// outside its bound by no more than [`ActionSpace::ADMITTED_SLACK`] float32 ulps of the
    /// bound's magnitude, and moves it onto the bound. Agents land there without meaning to:
    /// Stable-Baselines3 rescales its squashed actions by `low + 0.5 (a + 1)(high − low)`,
    /// which gives 0.20000000000000004 for a bound of 0.2, and a float32 action space rounds
    /// −2.2 to −2.2000000476837158; gymnasium's own environments clip such actions.
    pub fn admit(&self, action: &mut [f64]) -> Result<()> {
        if let ActionSpace::Box { low, high, .. } = self {
            for (j, v) in action.iter_mut().enumerate().take(low.len()) {
                let slack = Self::ADMITTED_SLACK
                    * f64::from(f32::EPSILON)
                    * low[j].abs().max(high[j].abs()).max(f64::MIN_POSITIVE);
                if *v < low[j] && *v >= low[j] - slack {
                    *v = low[j];
                } else if *v > high[j] && *v <= high[j] + slack {
                    *v = high[j];
                }
            }
        }
        self.check(action)
    }
    /// How many float32 ulps (of a bound's magnitude) outside its box [`ActionSpace::admit`]
    /// still takes a value: a float32 rounding is at most half of one, Stable-Baselines3's
    /// rescaling a few float64 ulps.
    pub const ADMITTED_SLACK: f64 = 4.0;
    /// Clips a box action into its bounds (a discrete action is returned unchanged).
    pub fn clip(&self, action: &mut [f64]) {
        if let ActionSpace::Box { low, high, .. } = self {
            for (j, v) in action.iter_mut().enumerate() {
                *v = v.clamp(low[j], high[j]);
            }
        }
    }
    /// A one-line human description (`discrete force ∈ {-10, 10}`, `box torque ∈ [-2, 2]`).
    pub fn describe(&self) -> String {
        match self {
            ActionSpace::Discrete { name, values } => format!(
                "discrete {name} ∈ {{{}}}",
                values
                    .iter()
                    .map(|v| format!("{v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            ActionSpace::Box { names, low, high } => format!(
                "box {}",
                names
                    .iter()
                    .enumerate()
                    .map(|(j, n)| format!("{n} ∈ [{}, {}]", low[j], high[j]))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        }
    }
}

/// Mean reward per step of the random policy and of the best known planner on the true
/// dynamics: the two ends of the RMAR scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReferenceScores {
    /// MAR_ran: mean reward per step of the random policy.
    pub mar_random: f64,
    /// MAR_opt: mean reward per step of the best known planner on the true dynamics.
    pub mar_optimum: f64,
    /// Where the two numbers come from.
    #[serde(skip)]
    pub source: &'static str,
}

/// What a system is: its observables, state, actions, control step and episode ending.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemSpec {
    /// The system's identifier in files and on the command line.
    pub name: String,
    /// Seconds between two control steps (the log time between two rows).
    pub dt: f64,
    /// The components of an observation, in the order of its values.
    pub observables: Vec<Observable>,
    /// Names of the full state's components (what `step` advances); may equal the observables.
    pub state: Vec<String>,
    /// What a policy may send to the system.
    pub action: ActionSpace,
    /// Steps after which an episode is truncated (gymnasium's TimeLimit), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode_limit: Option<usize>,
    /// True when the system can end an episode on its own (`terminated`).
    #[serde(default)]
    pub terminates: bool,
    /// The two ends of the RMAR scale (MAR_ran, MAR_opt), where known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<ReferenceScores>,
}

impl SystemSpec {
    /// Numbers per observation (one per observable).
    pub fn observation_dim(&self) -> usize {
        self.observables.len()
    }
    /// Numbers per full state.
    pub fn state_dim(&self) -> usize {
        self.state.len()
    }
    /// Numbers per action (1 for a discrete space).
    pub fn action_dim(&self) -> usize {
        self.action.dim()
    }
    /// The observables' names, in observation order.
    pub fn observation_names(&self) -> Vec<&str> {
        self.observables.iter().map(|o| o.name.as_str()).collect()
    }
    /// The full state's component names, in state order.
    pub fn state_names(&self) -> Vec<&str> {
        self.state.iter().map(String::as_str).collect()
    }
    /// The positions of the `angle` observables.
    pub fn angle_dimensions(&self) -> Vec<usize> {
        (self.observables.iter().enumerate())
            .filter(|(_, o)| o.kind == ObservableKind::Angle)
            .map(|(j, _)| j)
            .collect()
    }
    /// Log time between two rows, in nanoseconds.
    pub fn step_ns(&self) -> u64 {
        (self.dt * 1e9).round() as u64
    }

    /// The spec as one JSON line, for trace metadata.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a spec always serialises")
    }
    /// Reads a spec back from its JSON (trace metadata).
    pub fn from_json(text: &str) -> Result<Self> {
        Ok(serde_json::from_str(text)?)
    }

    /// A multi-line human description (`mbrl systems`, `mbrl info`).
    pub fn describe(&self) -> String {
        let obs: Vec<String> = self
            .observables
            .iter()
            .map(|o| {
                let bounds = match (o.low, o.high) {
                    (Some(l), Some(h)) => format!(" ∈ [{l:.4}, {h:.4}]"),
                    _ => String::new(),
                };
                format!("{} ({}{bounds})", o.name, o.kind.label())
            })
            .collect();
        let limit = self
            .episode_limit
            .map_or("none".to_string(), |l| format!("{l} steps"));
        let reference = self.reference.map_or("none".to_string(), |r| {
            format!(
                "MAR_ran {:.4}, MAR_opt {:.4} ({})",
                r.mar_random, r.mar_optimum, r.source
            )
        });
        format!(
            "{}\n  dt: {} s\n  observation: {}\n  state: {}\n  action: {}\n  episode limit: {limit}\n  terminates: {}\n  reference scores: {reference}",
            self.name,
            self.dt,
            obs.join(", "),
            self.state.join(", "),
            self.action.describe(),
            if self.terminates { "yes" } else { "no" },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> SystemSpec {
        SystemSpec {
            name: "demo".into(),
            dt: 0.05,
            observables: vec![
                Observable::angle("theta"),
                Observable::real("omega").bounded(-8.0, 8.0),
            ],
            state: vec!["theta".into(), "omega".into()],
            action: ActionSpace::Box {
                names: vec!["torque".into()],
                low: vec![-2.0],
                high: vec![2.0],
            },
            episode_limit: Some(200),
            terminates: false,
            reference: None,
        }
    }

    #[test]
    fn spec_round_trips_through_json() {
        let s = spec();
        assert_eq!(SystemSpec::from_json(&s.to_json()).unwrap(), s);
        assert_eq!(s.step_ns(), 50_000_000);
    }

    #[test]
    fn angles_wrap_into_the_half_open_interval_and_inside_values_stay_bit_for_bit() {
        use std::f64::consts::{PI, TAU};
        for theta in [0.0, 1.0, -PI, PI - 1e-12, -3.0] {
            assert_eq!(wrap_angle(theta).to_bits(), theta.to_bits());
        }
        assert_eq!(wrap_angle(PI), -PI);
        for k in [-7.0, -3.0, -1.0, 1.0, 4.0, 11.0] {
            for theta in [0.3, -2.9, 3.1] {
                let w = wrap_angle(theta + k * TAU);
                assert!(
                    (-PI..PI).contains(&w) && (w - theta).abs() < 1e-12,
                    "{k} {theta} {w}"
                );
            }
        }
        assert_eq!(spec().angle_dimensions(), vec![0]);
    }

    #[test]
    fn actions_are_checked_against_the_space() {
        let s = spec();
        assert!(s.action.check(&[1.5]).is_ok());
        assert!(s
            .action
            .check(&[2.5])
            .unwrap_err()
            .to_string()
            .contains("torque"));
        let d = ActionSpace::Discrete {
            name: "force".into(),
            values: vec![-10.0, 10.0],
        };
        assert!(d.check(&[1.0]).is_ok());
        assert!(d.check(&[2.0]).is_err() && d.check(&[0.5]).is_err());
        assert_eq!(d.applied(&[1.0]), vec![10.0]);
    }
}
