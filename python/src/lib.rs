//! `microbrl._native`: mbrl's library behind NumPy arrays. Everything that crosses is float64,
//! N × d and row-major (the shape the [`mbrl::Dynamics`] trait takes); no tensor crosses. The
//! Python package (`python/microbrl`) shapes the arrays, builds the gymnasium environments
//! on these calls and documents them; this module owns the calls themselves: systems
//! ([`systems`]), trained models ([`models`]), planners ([`planners`]), the CLI in-process
//! ([`cli_main`]), and how mbrl's errors and stops become Python's ([`errors`]).

use pyo3::prelude::*;

mod arrays;
mod errors;
mod models;
mod planners;
mod systems;

/// A seeded stream of draws for the models' samples (mbrl's ChaCha8 generator): the same
/// seed gives the same draws as the Rust API and the CLI.
#[pyclass(module = "microbrl._native")]
pub struct Rng {
    pub(crate) inner: rand_chacha::ChaCha8Rng,
}

#[pymethods]
impl Rng {
    #[new]
    fn new(seed: u64) -> Self {
        use rand::SeedableRng;
        Rng {
            inner: rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Pickling and copying (an environment sent to a `SubprocVecEnv` worker, a
    /// `copy.deepcopy`): the generator's key, stream and position, so that the copy goes on
    /// with the same draws.
    fn __getnewargs__(&self) -> (u64,) {
        (0,)
    }

    fn __getstate__(&self) -> (Vec<u8>, u64, u128) {
        (
            self.inner.get_seed().to_vec(),
            self.inner.get_stream(),
            self.inner.get_word_pos(),
        )
    }

    fn __setstate__(&mut self, state: (Vec<u8>, u64, u128)) -> PyResult<()> {
        use rand::SeedableRng;
        let (key, stream, position) = state;
        let key: [u8; 32] = key
            .try_into()
            .map_err(|_| errors::value_error("an Rng's state holds a 32-byte key"))?;
        let mut inner = rand_chacha::ChaCha8Rng::from_seed(key);
        inner.set_stream(stream);
        inner.set_word_pos(position);
        self.inner = inner;
        Ok(())
    }
}

/// The seeds mbrl's rollouts give episode `index` of a run seeded `run_seed`: the reset's and
/// the policy's (what `mbrl record --seed` uses, so a Python loop can replay a recorded run).
#[pyfunction]
fn episode_seeds(run_seed: u64, index: u32) -> (u64, u64) {
    (
        mbrl::seeds::reset_seed(run_seed, index),
        mbrl::seeds::policy_seed(run_seed, index),
    )
}

/// Runs the `mbrl` command line in this process and returns its exit status. For
/// `python -m microbrl`: it installs the CLI's SIGINT/SIGTERM handling, which belongs to a
/// process of its own, never to a user's interpreter.
#[pyfunction]
fn cli_main(py: Python<'_>, args: Vec<String>) -> PyResult<u8> {
    mbrl::interrupt::install().map_err(|e| {
        pyo3::exceptions::PyOSError::new_err(format!(
            "cannot install the SIGINT/SIGTERM handlers: {e}"
        ))
    })?;
    let argv = std::iter::once("mbrl".to_string()).chain(args);
    Ok(py.detach(|| mbrl::run_cli(argv)))
}

/// libtorch's intra-op threads, shared with the interpreter's torch. mbrl's numbers are the
/// CLI's with one thread (its default), so the package sets one at import.
#[pyfunction]
fn set_threads(threads: i32) -> PyResult<()> {
    if threads < 1 {
        return Err(pyo3::exceptions::PyValueError::new_err(
            "threads must be at least 1",
        ));
    }
    tch::set_num_threads(threads);
    Ok(())
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    tch::set_num_threads(1);
    m.add_class::<Rng>()?;
    m.add(
        "UnhealthyFitError",
        m.py().get_type::<errors::UnhealthyFitError>(),
    )?;
    m.add_class::<systems::NativeSystem>()?;
    m.add_class::<models::NativeModel>()?;
    m.add_class::<planners::NativePlanner>()?;
    m.add_function(wrap_pyfunction!(systems::system_names, m)?)?;
    m.add_function(wrap_pyfunction!(systems::trace_info, m)?)?;
    m.add_function(wrap_pyfunction!(episode_seeds, m)?)?;
    m.add_function(wrap_pyfunction!(cli_main, m)?)?;
    m.add_function(wrap_pyfunction!(set_threads, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
