//! Logged systems, `log:NAME`: a system known only from a log that a user brought
//! (`mbrl import-mcap`), with no simulator and no environment. Its spec travels in the
//! trace's metadata, so training, scoring, rendering and reports work from the trace alone;
//! recording, replay, the optimum, the loop and planning refuse it with one line.

use std::sync::Mutex;

use anyhow::{bail, Result};

use super::{System, SystemSpec};

pub(crate) const PREFIX: &str = "log:";

pub(crate) struct LoggedSystem {
    spec: SystemSpec,
}

impl System for LoggedSystem {
    fn spec(&self) -> &SystemSpec {
        &self.spec
    }
    /// The reward was computed or read once, at import; planners never get this far
    /// ([`System::planning_refused`]).
    fn reward(&self, _observation: &[f64], _action: &[f64], _next: &[f64]) -> f64 {
        f64::NAN
    }
    fn has_reward_rule(&self) -> bool {
        false
    }
    /// A user's encoder reports wrapped angles; a model drifting past ±π would predict
    /// angles the system never shows.
    fn wraps_predicted_angles(&self) -> bool {
        true
    }
    fn planning_refused(&self) -> Option<String> {
        Some(format!(
            "{} is a logged system (imported from a log): it has no simulator to record, replay or plan on, and no environment to run a loop in",
            self.spec.name
        ))
    }
}

/// The logged systems met so far in this process.
static KNOWN: Mutex<Vec<&'static LoggedSystem>> = Mutex::new(Vec::new());

/// The logged system a spec describes (an import's, or a trace's embedded one). Two specs of
/// the same name must agree: two different logs imported under one name would otherwise be
/// mixed up by every later stage.
pub(crate) fn from_spec(spec: SystemSpec) -> Result<&'static LoggedSystem> {
    if !spec.name.starts_with(PREFIX) {
        bail!("'{}' is not a {PREFIX}NAME system", spec.name);
    }
    let mut known = KNOWN.lock().expect("registry lock");
    if let Some(s) = known.iter().find(|s| s.spec.name == spec.name) {
        if s.spec != spec {
            bail!(
                "{}: two different logged systems carry this name in one run (their specs differ)",
                spec.name
            );
        }
        return Ok(*s);
    }
    let system: &'static LoggedSystem = Box::leak(Box::new(LoggedSystem { spec }));
    known.push(system);
    Ok(system)
}

/// A logged system already met in this process (through its trace).
pub(crate) fn by_name(name: &str) -> Result<&'static LoggedSystem> {
    let known = KNOWN.lock().expect("registry lock");
    match known.iter().find(|s| s.spec.name == name) {
        Some(s) => Ok(*s),
        None => bail!(
            "{name} is a logged system: it is known only from its trace (written by `mbrl import-mcap`), not by name"
        ),
    }
}
