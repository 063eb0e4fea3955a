//! Planners from Python: `rs:N`, `cem:N`, `icem:N`, `mppi:N` (with `,horizon=…` and the
//! other settings the CLI takes) on a trained model, or `true-…` on a built-in simulator's
//! true dynamics. Seeded per episode as `mbrl record` seeds them, so the same seed gives the
//! CLI's actions.

use std::sync::Arc;

use mbrl::planning::TrueDynamics;
use mbrl::policy::Policy;
use mbrl::{Dynamics, Planner, PlannerSpec, System};
use numpy::PyReadonlyArray1;
use pyo3::prelude::*;

use crate::errors::{value_error, OrPyErr};
use crate::models::NativeModel;
use crate::systems::NativeSystem;

#[pyclass(module = "microbrl._native")]
pub struct NativePlanner {
    planner: Planner<'static>,
    system: &'static dyn System,
}

#[pymethods]
impl NativePlanner {
    /// `model` is a trained model of `system`, or None for a `true-…` planner.
    #[new]
    #[pyo3(signature = (name, system, model=None))]
    fn new(name: &str, system: &NativeSystem, model: Option<&NativeModel>) -> PyResult<Self> {
        let spec = PlannerSpec::parse(name).py()?;
        let system = system.system;
        let dynamics: Arc<dyn Dynamics> = match (spec.on_true_dynamics, model) {
            (true, None) => {
                let sim = system.simulator().ok_or_else(|| {
                    value_error(format!(
                        "planner {name}: {} has no simulator of ours, so there are no true dynamics to plan on",
                        system.name()
                    ))
                })?;
                Arc::new(TrueDynamics::new(sim))
            }
            (true, Some(_)) => {
                return Err(value_error(format!(
                    "planner {name} plans on the true dynamics and takes no model"
                )))
            }
            (false, None) => {
                return Err(value_error(format!(
                    "planner {name} plans with a learned model: give one (or use true-{name})"
                )))
            }
            (false, Some(m)) => {
                if m.system.name() != system.name() {
                    return Err(value_error(format!(
                        "a model of {}, but the system is {}",
                        m.system.name(),
                        system.name()
                    )));
                }
                if let Some(why) = system.planning_refused() {
                    return Err(value_error(format!("planner {name}: {why}")));
                }
                let shared: Arc<dyn mbrl::SystemModel> = m.model()?.clone();
                shared
            }
        };
        Ok(NativePlanner {
            planner: Planner::shared(spec, dynamics, system),
            system,
        })
    }

    #[getter]
    fn name(&self) -> String {
        self.planner.spec.name()
    }

    /// Starts an episode: clears the warm start and seeds the planner's draws.
    fn reset(&mut self, seed: u64) {
        self.planner.begin_episode(seed);
    }

    /// The first action of the best sequence found from `observation`.
    fn plan(
        &mut self,
        py: Python<'_>,
        observation: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Vec<f64>> {
        let o = self.checked(&observation)?;
        let planner = &mut self.planner;
        py.detach(|| planner.plan(o)).py()
    }

    /// The whole best sequence found from `observation` (horizon × action values) and the
    /// trajectory the planner predicted for it (horizon × d, the particles' mean), as
    /// mbrl-lib's `plan` against `act`; the planner's state advances as `plan`'s does.
    fn plan_sequence(
        &mut self,
        py: Python<'_>,
        observation: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<(Vec<Vec<f64>>, Vec<Vec<f64>>)> {
        let o = self.checked(&observation)?;
        let planner = &mut self.planner;
        let kept = planner.keep_plans;
        planner.keep_plans = true;
        let planned = py.detach(|| planner.plan(o)).py();
        planner.keep_plans = kept;
        planned?;
        let (_, path, actions) = planner
            .plans
            .pop()
            .ok_or_else(|| value_error("the planner kept no plan"))?;
        Ok((actions, path))
    }
}

impl NativePlanner {
    /// The observation as a planner takes it: d finite values.
    fn checked<'a>(&self, observation: &'a PyReadonlyArray1<'_, f64>) -> PyResult<&'a [f64]> {
        let o = observation
            .as_slice()
            .map_err(|_| value_error("the observation is not a contiguous array"))?;
        let d = self.system.observation_dim();
        if o.len() != d {
            return Err(value_error(format!(
                "the observation has {} values, {} has {d}",
                o.len(),
                self.system.name()
            )));
        }
        crate::arrays::finite(o, "the observation")?;
        Ok(o)
    }
}
