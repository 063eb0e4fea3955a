//! Trained models from Python: fit one on a trace or load a saved one, then predict, sample,
//! score densities and roll out futures over batches. Heavy calls release the GIL; a fit
//! polls Python's signal handlers at every epoch, so Ctrl-C stops it with a
//! `KeyboardInterrupt` and leaves the interpreter as it was.

use std::borrow::Cow;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use mbrl::model::{self, ClipObservations, Constrained, Density, TrainOptions, WrapAngles};
use mbrl::{Dynamics, ModelSpec, System, SystemModel, Transitions};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::arrays::{self, finite, rows};
use crate::errors::{to_py, value_error, OrPyErr};
use crate::Rng;

/// A trained system model and the system it models.
#[pyclass(module = "microbrl._native")]
pub struct NativeModel {
    /// None once closed.
    inner: Option<Arc<dyn SystemModel>>,
    pub(crate) system: &'static dyn System,
    /// The sidecar as saved (loaded models) or as it would be saved (fitted ones).
    sidecar: String,
}

impl NativeModel {
    fn from_model(inner: Box<dyn SystemModel>, sidecar: String) -> PyResult<Self> {
        let system = inner.system();
        Ok(NativeModel {
            inner: Some(Arc::from(inner)),
            system,
            sidecar,
        })
    }

    /// Fits `spec` on `data` as `mbrl train` does (health-checked, `health` = (attempts,
    /// keep the last unhealthy fit)), from `initial` weights when given, with Ctrl-C
    /// polled at every epoch; `label` names the data in errors.
    #[allow(clippy::too_many_arguments)]
    fn fit_data(
        py: Python<'_>,
        spec: ModelSpec,
        data: Transitions,
        seed: u64,
        max_memory_gib: f64,
        health: (usize, bool),
        initial: Option<model::InitialWeights>,
        label: &str,
    ) -> PyResult<Self> {
        let policy = mbrl::HealthPolicy {
            attempts: health.0.max(1),
            keep_unhealthy: health.1,
        };
        let mut stop: Option<PyErr> = None;
        let result = py.detach(|| -> anyhow::Result<Box<dyn SystemModel>> {
            let options = TrainOptions {
                initial: initial.map(std::rc::Rc::new),
                ..TrainOptions::default()
            };
            model::check_fit_memory(
                &spec,
                data.len(),
                data.observation_dim + data.action_dim,
                data.observation_dim,
                1,
                (max_memory_gib * (1u64 << 30) as f64) as u64,
            )?;
            // Every epoch: a pending Python signal (Ctrl-C) raises mbrl's stop flag, which the
            // trainer's next safe point turns into an error.
            let mut poll = |_: model::EpochProgress<'_>| {
                if stop.is_none() {
                    if let Err(e) = Python::attach(|py| py.check_signals()) {
                        stop = Some(e);
                        mbrl::interrupt::request(mbrl::interrupt::SIGINT);
                    }
                }
            };
            mbrl::fit_one_checked(&spec, &data, seed, &options, policy, "", &mut poll)
                .with_context(|| format!("{label}: training {}", spec.name))
        });
        if let Some(e) = stop {
            mbrl::interrupt::clear();
            return Err(e);
        }
        let model = result.map_err(to_py)?;
        let sidecar = sidecar_of(model.as_ref());
        Self::from_model(model, sidecar)
    }

    /// This model's weights as the start of a fit of `spec` (the same family and
    /// architecture, any budget), read back through its saved file as the loop's warm start
    /// reads the previous epoch's model.
    fn weights_for(&self, py: Python<'_>, spec: &ModelSpec) -> PyResult<model::InitialWeights> {
        let model = self.model()?.clone();
        let system = self.system.name().to_string();
        py.detach(|| -> anyhow::Result<model::InitialWeights> {
            static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
            let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let dir =
                std::env::temp_dir().join(format!("microbrl-start-{}-{n}", std::process::id()));
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("{}: cannot create", dir.display()))?;
            let path = dir.join("start");
            let weights = model
                .save(&path)
                .and_then(|()| model::starting_weights(&path, spec, &system));
            let _ = std::fs::remove_dir_all(&dir);
            weights
        })
        .py()
    }

    pub(crate) fn model(&self) -> PyResult<&Arc<dyn SystemModel>> {
        self.inner
            .as_ref()
            .ok_or_else(|| value_error("this model is closed"))
    }

    /// Observations and actions of one batch, checked: shapes, finite values, actions in the
    /// action space (a bad index would otherwise reach the feature extractor), those a few
    /// ulps outside a bound taken at the bound.
    fn inputs<'a>(
        &self,
        observations: &'a PyReadonlyArray2<'_, f64>,
        actions: &'a PyReadonlyArray2<'_, f64>,
    ) -> PyResult<(&'a [f64], Cow<'a, [f64]>, usize)> {
        let spec = self.system.spec();
        let (o, n) = rows(observations, "observations", spec.observation_dim())?;
        let (a, na) = rows(actions, "actions", spec.action_dim())?;
        arrays::same_count(&[("observations", n), ("actions", na)])?;
        finite(o, "observations")?;
        let a = admit_actions(self.system, a)?;
        Ok((o, a, n))
    }
}

/// The actions as the model takes them: every row checked against the action space, and a
/// box value a few float32 ulps outside its bound moved onto it (`ActionSpace::admit`), so
/// that an agent's rescaled or float32 action is taken as gymnasium's environments take it.
/// The rows are copied only when one had to move.
fn admit_actions<'a>(system: &dyn System, actions: &'a [f64]) -> PyResult<Cow<'a, [f64]>> {
    let space = &system.spec().action;
    let width = space.dim().max(1);
    let mut out = Cow::Borrowed(actions);
    for i in 0..actions.len() / width {
        let row = &actions[i * width..(i + 1) * width];
        if space.check(row).is_ok() {
            continue;
        }
        let mut moved = row.to_vec();
        space
            .admit(&mut moved)
            .map_err(|e| value_error(format!("actions row {i}: {e:#}")))?;
        out.to_mut()[i * width..(i + 1) * width].copy_from_slice(&moved);
    }
    Ok(out)
}

/// The sidecar fields a fitted model would write, before it is saved.
fn sidecar_of(model: &dyn SystemModel) -> String {
    serde_json::json!({
        "model": model.spec(),
        "system": model.system().name(),
        "observation_dim": model.observation_dim(),
        "training": model.training(),
    })
    .to_string()
}

#[pymethods]
impl NativeModel {
    /// Loads a model saved by `mbrl train` (or `save`): `PATH.safetensors` and `PATH.json`.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let (model, sidecar) = py
            .detach(|| -> anyhow::Result<_> {
                let model = mbrl::load(&path)?;
                let (_, json) = model::model_paths(&path);
                let sidecar =
                    std::fs::read_to_string(&json).with_context(|| json.display().to_string())?;
                Ok((model, sidecar))
            })
            .py()?;
        Self::from_model(model, sidecar)
    }

    /// Trains `name` (`darmdn:10`, `pets@reference`, …) with `overrides` (`key=value`) on the
    /// trace at `trace`, seeded `seed`: the same model, bit for bit, as `mbrl train`.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn fit(
        py: Python<'_>,
        name: &str,
        trace: PathBuf,
        overrides: Vec<String>,
        seed: u64,
        max_memory_gib: f64,
        fit_attempts: usize,
        keep_unhealthy: bool,
    ) -> PyResult<Self> {
        let spec = ModelSpec::parse(name, &overrides).py()?;
        let data = py
            .detach(|| -> anyhow::Result<Transitions> {
                let t = mbrl::read_trace(&trace, mbrl::ReadMode::Strict)?;
                Transitions::from_trace(&t).with_context(|| trace.display().to_string())
            })
            .py()?;
        let label = trace.display().to_string();
        let health = (fit_attempts, keep_unhealthy);
        Self::fit_data(py, spec, data, seed, max_memory_gib, health, None, &label)
    }

    /// Trains `name` with `overrides` on transitions held in memory: rows of `observations`
    /// (N × d), `actions` and `next` (N × d) of system `system`, `episodes[i]` the episode
    /// row i belongs to (rows of one episode in step order). Seeded as `fit`: the rows of a
    /// trace, given here, give `fit`'s model of that trace bit for bit. With `start`, the fit
    /// starts from that model's weights (the loop's warm start; same family and
    /// architecture).
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn fit_arrays(
        py: Python<'_>,
        name: &str,
        system: &str,
        observations: PyReadonlyArray2<'_, f64>,
        actions: PyReadonlyArray2<'_, f64>,
        next: PyReadonlyArray2<'_, f64>,
        episodes: Vec<u32>,
        overrides: Vec<String>,
        seed: u64,
        max_memory_gib: f64,
        fit_attempts: usize,
        keep_unhealthy: bool,
        start: Option<PyRef<'_, NativeModel>>,
    ) -> PyResult<Self> {
        let spec = ModelSpec::parse(name, &overrides).py()?;
        let system = py.detach(|| mbrl::system_by_name(system)).py()?;
        let sys_spec = system.spec();
        let (d, da) = (sys_spec.observation_dim(), sys_spec.action_dim());
        let (o, n) = rows(&observations, "observations", d)?;
        let (a, na) = rows(&actions, "actions", da)?;
        let (x, nx) = rows(&next, "next", d)?;
        arrays::same_count(&[
            ("observations", n),
            ("actions", na),
            ("next", nx),
            ("episodes", episodes.len()),
        ])?;
        if n == 0 {
            return Err(value_error("no transitions to fit on"));
        }
        finite(o, "observations")?;
        finite(x, "next")?;
        let a = admit_actions(system, a)?;
        // Steps count from 0 within each run of one episode id, as a trace's rows do.
        let mut step = Vec::with_capacity(n);
        for (i, e) in episodes.iter().enumerate() {
            let s = match i {
                0 => 0,
                _ if episodes[i - 1] == *e => step[i - 1] + 1,
                _ => 0,
            };
            step.push(s);
        }
        let data = Transitions {
            system,
            observation_dim: d,
            observations: o.to_vec(),
            actions: a.into_owned(),
            action_dim: da,
            next: x.to_vec(),
            episode: episodes,
            step,
            source_hash: String::new(),
        };
        let initial = match start {
            None => None,
            Some(m) => Some(m.weights_for(py, &spec)?),
        };
        let health = (fit_attempts, keep_unhealthy);
        Self::fit_data(
            py,
            spec,
            data,
            seed,
            max_memory_gib,
            health,
            initial,
            "arrays",
        )
    }

    /// Writes `PATH.safetensors` and `PATH.json`, as `mbrl train --out PATH` does.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let model = self.model()?.clone();
        py.detach(|| model.save(&path)).py()
    }

    #[getter]
    fn name(&self) -> PyResult<String> {
        Ok(self.model()?.spec().name.to_string())
    }

    #[getter]
    fn family(&self) -> PyResult<String> {
        Ok(self.model()?.spec().config.family().to_string())
    }

    #[getter]
    fn system_name(&self) -> &str {
        self.system.name()
    }

    #[getter]
    fn system_spec_json(&self) -> String {
        self.system.spec().to_json()
    }

    #[getter]
    fn sidecar_json(&self) -> &str {
        &self.sidecar
    }

    #[getter]
    fn deterministic(&self) -> PyResult<bool> {
        Ok(self.model()?.is_deterministic())
    }

    /// "exact" (closed-form mixtures), "kde" (a density over the model's own samples) or
    /// "none" (a deterministic model).
    #[getter]
    fn density(&self) -> PyResult<&'static str> {
        Ok(self.model()?.density().as_str())
    }

    #[getter]
    fn closed(&self) -> bool {
        self.inner.is_none()
    }

    /// Frees the model; later calls raise `ValueError` (planners made from it keep their own
    /// reference).
    fn close(&mut self) {
        self.inner = None;
    }

    /// The mean next observation of each row (N × d).
    fn predict_mean<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
        actions: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (o, a, n) = self.inputs(&observations, &actions)?;
        let model = self.model()?;
        let out = py.detach(|| model.predict_mean(o, &a)).py()?;
        let name = model.spec().name.to_string();
        arrays::predictions(py, out, n, self.system.observation_dim(), &name)
    }

    /// One draw of the next observation of each row (N × d) from `rng`.
    fn sample<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
        actions: PyReadonlyArray2<'py, f64>,
        rng: &mut Rng,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (o, a, n) = self.inputs(&observations, &actions)?;
        let model = self.model()?;
        let g = &mut rng.inner;
        let out = py.detach(|| model.sample(o, &a, g)).py()?;
        let name = model.spec().name.to_string();
        arrays::predictions(py, out, n, self.system.observation_dim(), &name)
    }

    /// The spread of the model's predictive distribution of each row's step (N × d): per
    /// dimension the standard deviation of its predictive column given the observation, the
    /// action and `next`'s earlier dimensions (an autoregressive model's conditional at the
    /// drawn earlier values; a mixture's or an ensemble's whole spread; a KDE model's over
    /// its own samples). Zero for a deterministic model. What MOPO-style penalties and
    /// MBPO's rollout filters are written from.
    fn predictive_std<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
        actions: PyReadonlyArray2<'py, f64>,
        next: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (o, a, n) = self.inputs(&observations, &actions)?;
        let d = self.system.observation_dim();
        let (x, nx) = rows(&next, "next", d)?;
        arrays::same_count(&[("observations", n), ("next", nx)])?;
        finite(x, "next")?;
        let model = self.model()?;
        if model.density() == Density::None {
            return arrays::matrix(py, vec![0.0; n * d], n, d);
        }
        let data = Transitions {
            system: self.system,
            observation_dim: d,
            observations: o.to_vec(),
            actions: a.to_vec(),
            action_dim: self.system.spec().action_dim(),
            next: x.to_vec(),
            episode: vec![0; n],
            step: (0..n as u32).collect(),
            source_hash: String::new(),
        };
        let out = py
            .detach(|| -> anyhow::Result<Vec<f64>> {
                let predictive = model.predictive(&data)?;
                let columns = predictive.columns().context("the model gave no density")?;
                Ok((0..n)
                    .flat_map(|i| columns.iter().map(move |c| c.std(i)))
                    .collect())
            })
            .py()?;
        arrays::matrix(py, out, n, d)
    }

    /// log p(next | observation, action) of each row (N): the product of the model's
    /// per-dimension predictive densities at the true earlier dimensions, or the model's exact
    /// joint density where it has one (RealNVP). A deterministic model has none.
    fn log_density<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
        actions: PyReadonlyArray2<'py, f64>,
        next: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (o, a, n) = self.inputs(&observations, &actions)?;
        let d = self.system.observation_dim();
        let (x, nx) = rows(&next, "next", d)?;
        arrays::same_count(&[("observations", n), ("next", nx)])?;
        finite(x, "next")?;
        let model = self.model()?;
        if model.density() == Density::None {
            return Err(value_error(format!(
                "{} is deterministic and has no density",
                model.spec().name
            )));
        }
        let data = Transitions {
            system: self.system,
            observation_dim: d,
            observations: o.to_vec(),
            actions: a.to_vec(),
            action_dim: self.system.spec().action_dim(),
            next: x.to_vec(),
            episode: vec![0; n],
            step: (0..n as u32).collect(),
            source_hash: String::new(),
        };
        let out = py
            .detach(|| -> anyhow::Result<Vec<f64>> {
                if let Some(joint) = model.joint_log_density(o, &a, x)? {
                    return Ok(joint);
                }
                let predictive = model.predictive(&data)?;
                let columns = predictive.columns().context("the model gave no density")?;
                Ok((0..n)
                    .map(|i| {
                        columns
                            .iter()
                            .enumerate()
                            .map(|(j, c)| c.log_density(i, x[i * d + j]))
                            .sum()
                    })
                    .collect())
            })
            .py()?;
        Ok(PyArray1::from_vec(py, out))
    }

    /// L-step futures: from each row of `observations` (N × d), the model steps through that
    /// row's `actions` (N × L × action_dim), drawing from `rng` (a deterministic model takes
    /// its mean), with predicted angles wrapped as the planners have them. Returns
    /// N × (L + 1) × d, the starts included.
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
        actions: PyReadonlyArray3<'py, f64>,
        rng: &mut Rng,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let spec = self.system.spec();
        let (d, da) = (spec.observation_dim(), spec.action_dim());
        let (o, n) = rows(&observations, "observations", d)?;
        finite(o, "observations")?;
        let shape = actions.shape().to_vec();
        if shape[0] != n || shape[2] != da {
            return Err(value_error(format!(
                "actions has shape {shape:?}, expected ({n}, L, {da})"
            )));
        }
        let steps = shape[1];
        let a = actions
            .as_slice()
            .map_err(|_| value_error("actions is not a C-contiguous array"))?;
        let a = admit_actions(self.system, a)?;
        let model = self.model()?;
        let system = self.system;
        let g = &mut rng.inner;
        let out = py
            .detach(|| -> anyhow::Result<Vec<f64>> {
                let dynamics = Constrained::new(model.as_ref(), system, WrapAngles::Auto);
                let mut paths = vec![0.0; n * (steps + 1) * d];
                let mut current = o.to_vec();
                let mut step_actions = vec![0.0; n * da];
                for h in 0..=steps {
                    for i in 0..n {
                        let at = (i * (steps + 1) + h) * d;
                        paths[at..at + d].copy_from_slice(&current[i * d..(i + 1) * d]);
                    }
                    if h == steps {
                        break;
                    }
                    for i in 0..n {
                        let from = (i * steps + h) * da;
                        step_actions[i * da..(i + 1) * da].copy_from_slice(&a[from..from + da]);
                    }
                    current = dynamics.step(&current, &step_actions, g)?;
                }
                Ok(paths)
            })
            .py()?;
        arrays::finite_predictions(&out, (steps + 1) * d, &model.spec().name.to_string())?;
        PyArray1::from_vec(py, out).reshape([n, steps + 1, d])
    }

    /// One step of a model environment for N rows at once: the model's next observations
    /// (a draw from `rng`, or the mean for a deterministic model; angles wrapped and bounded
    /// observables clipped into their bounds), the system's reward of each step and whether it terminated.
    fn transition<'py>(
        &self,
        py: Python<'py>,
        observations: PyReadonlyArray2<'py, f64>,
        actions: PyReadonlyArray2<'py, f64>,
        rng: &mut Rng,
    ) -> PyResult<(
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
    )> {
        let (o, a, n) = self.inputs(&observations, &actions)?;
        let model = self.model()?;
        let system = self.system;
        let (d, da) = (system.observation_dim(), system.spec().action_dim());
        let g = &mut rng.inner;
        let (next, rewards, ended) = py
            .detach(|| -> anyhow::Result<_> {
                // A gymnasium environment's observations lie in its observation space.
                let dynamics = Constrained::new(model.as_ref(), system, WrapAngles::On)
                    .clipped(system, ClipObservations::On);
                let next = dynamics.step(o, &a, g)?;
                let mut rewards = Vec::with_capacity(n);
                let mut ended = Vec::with_capacity(n);
                for i in 0..n {
                    let row = &next[i * d..(i + 1) * d];
                    rewards.push(system.reward(
                        &o[i * d..(i + 1) * d],
                        &a[i * da..(i + 1) * da],
                        row,
                    ));
                    ended.push(system.terminated(row));
                }
                Ok((next, rewards, ended))
            })
            .py()?;
        Ok((
            arrays::predictions(py, next, n, d, &model.spec().name.to_string())?,
            PyArray1::from_vec(py, rewards),
            PyArray1::from_vec(py, ended),
        ))
    }
}
