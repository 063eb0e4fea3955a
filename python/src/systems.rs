//! Systems from Python: the names, a system's spec (JSON, which the package turns into a
//! dict), its batched reward and termination rule, and a live environment to step (built-in
//! simulators and the gymnasium bridge). Also the check of a trace that `open_trace` makes
//! before polars reads the Parquet mirror.

use std::path::PathBuf;
use std::sync::Mutex;

use mbrl::system::Environment;
use mbrl::System;
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

use crate::arrays::{self, rows};
use crate::errors::{value_error, OrPyErr};

/// The built-in systems' names.
#[pyfunction]
pub fn system_names() -> Vec<&'static str> {
    mbrl::system::system_names()
}

/// Reads the trace at `path` as the CLI does (strictly, checking its MCAP/Parquet pair and
/// every episode) and returns its metadata (as a string map), its system's spec (JSON), the
/// Parquet mirror's path and its content hash. Reading it also makes a logged system's name
/// known to this process.
#[pyfunction]
pub fn trace_info(
    py: Python<'_>,
    path: PathBuf,
) -> PyResult<(
    std::collections::BTreeMap<String, String>,
    String,
    PathBuf,
    String,
)> {
    py.detach(|| -> anyhow::Result<_> {
        let trace = mbrl::read_trace(&path, mbrl::ReadMode::Strict)?;
        let system = trace.system();
        let hash = trace.content_hash();
        let meta = trace.meta.to_map(&hash);
        let (_, parquet) = mbrl::trace::output_paths(&path.with_extension(""));
        Ok((meta, system.spec().to_json(), parquet, hash))
    })
    .py()
}

/// A system: its spec, its reward and termination rule over batches, and (for a system with
/// an environment) one live episode to reset and step. Usable from any thread (every model
/// holds one, and agents run in thread pools): the live episode sits behind a lock, so two
/// threads stepping one system take turns.
#[pyclass(module = "microbrl._native")]
pub struct NativeSystem {
    pub(crate) system: &'static dyn System,
    env: Mutex<Option<Box<dyn Environment>>>,
}

impl NativeSystem {
    pub fn of(system: &'static dyn System) -> Self {
        NativeSystem {
            system,
            env: Mutex::new(None),
        }
    }

    /// The live episode's lock; a thread that panicked while holding it left an episode
    /// that is still a valid state to reset from.
    fn env(&self) -> std::sync::MutexGuard<'_, Option<Box<dyn Environment>>> {
        self.env
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[pymethods]
impl NativeSystem {
    /// A built-in system by name, `gym:ENV_ID` (the gymnasium bridge), or `log:NAME` once a
    /// trace or model of that logged system has been opened in this process.
    #[new]
    fn new(py: Python<'_>, name: &str) -> PyResult<Self> {
        let system = py.detach(|| mbrl::system_by_name(name)).py()?;
        Ok(NativeSystem::of(system))
    }

    #[getter]
    fn name(&self) -> &str {
        self.system.name()
    }

    #[getter]
    fn spec_json(&self) -> String {
        self.system.spec().to_json()
    }

    /// True for the built-in simulators (their state can be set and the true dynamics
    /// planned on).
    #[getter]
    fn has_simulator(&self) -> bool {
        self.system.simulator().is_some()
    }

    /// False for a logged system (its rewards were computed at import) and a gymnasium
    /// environment whose reward mbrl does not know: `reward` gives NaN.
    #[getter]
    fn has_reward_rule(&self) -> bool {
        self.system.has_reward_rule()
    }

    /// False for a gymnasium environment whose rules mbrl does not know: `terminated` is
    /// then always false, whatever the environment would do.
    #[getter]
    fn has_termination_rule(&self) -> bool {
        self.system.has_termination_rule()
    }

    /// Starts an episode from `seed` and returns its first observation.
    fn reset(&self, py: Python<'_>, seed: u64) -> PyResult<Vec<f64>> {
        let system = self.system;
        py.detach(|| -> anyhow::Result<Vec<f64>> {
            let mut env = self.env();
            if env.is_none() {
                *env = Some(system.environment()?);
            }
            env.as_mut().expect("made above").reset(seed)
        })
        .py()
    }

    /// One step of the live episode: (observation, reward, terminated, truncated). A box
    /// value a few float32 ulps outside its bound is taken at the bound (`admit`).
    fn step(
        &self,
        py: Python<'_>,
        action: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<(Vec<f64>, f64, bool, bool)> {
        let mut action = action
            .as_slice()
            .map_err(|_| value_error("the action is not a contiguous array"))?
            .to_vec();
        self.system.spec().action.admit(&mut action).py()?;
        let name = self.system.name();
        let s = py.detach(|| -> anyhow::Result<_> {
            let mut env = self.env();
            let env = env
                .as_mut()
                .ok_or_else(|| anyhow::anyhow!("{name}: reset() before step()"))?;
            env.step(&action)
        });
        let s = s.py()?;
        Ok((s.observation, s.reward, s.terminated, s.truncated))
    }

    /// The live episode's full state (a bridged system's is its observation).
    fn state(&self) -> PyResult<Vec<f64>> {
        let env = self.env();
        let env = env.as_ref().ok_or_else(|| {
            value_error(format!("{}: reset() before state()", self.system.name()))
        })?;
        Ok(env.state())
    }

    /// The reward of each row's step `observations` —`actions`→ `next`.
    fn reward<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
        actions: PyReadonlyArray2<'py, f64>,
        next: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let spec = self.system.spec();
        let (d, da) = (spec.observation_dim(), spec.action_dim());
        let (o, n) = rows(&observations, "observations", d)?;
        let (a, na) = rows(&actions, "actions", da)?;
        let (x, nx) = rows(&next, "next", d)?;
        arrays::same_count(&[("observations", n), ("actions", na), ("next", nx)])?;
        let r: Vec<f64> = (0..n)
            .map(|i| {
                self.system.reward(
                    &o[i * d..(i + 1) * d],
                    &a[i * da..(i + 1) * da],
                    &x[i * d..(i + 1) * d],
                )
            })
            .collect();
        Ok(PyArray1::from_vec(py, r))
    }

    /// Whether reaching each row's observation ends the episode.
    fn terminated<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let d = self.system.spec().observation_dim();
        let (o, n) = rows(&observations, "observations", d)?;
        let t: Vec<bool> = (0..n)
            .map(|i| self.system.terminated(&o[i * d..(i + 1) * d]))
            .collect();
        Ok(PyArray1::from_vec(py, t))
    }

    /// The first observations of episodes reset from `seeds` (the system's own initial-state
    /// distribution; built-in simulators only).
    fn initial_observations<'py>(
        &self,
        py: Python<'py>,
        seeds: Vec<u64>,
    ) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        let sim = self.system.simulator().ok_or_else(|| {
            value_error(format!(
                "{} has no simulator of ours: give the initial observations (a trace's episode starts)",
                self.system.name()
            ))
        })?;
        let d = self.system.observation_dim();
        let mut out = Vec::with_capacity(seeds.len() * d);
        for &s in &seeds {
            out.extend(sim.observation_of(&sim.initial_state(s)));
        }
        arrays::matrix(py, out, seeds.len(), d)
    }
}
