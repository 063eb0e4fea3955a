//! mbrl: micro-data model-based reinforcement learning around MCAP trace logs.
//!
//! Modules follow the data flow, each importing only earlier ones: [`system`] (real
//! dynamics) → [`trace`] (the data model and its files) → [`policy`] and [`rollout`] (acting
//! and logging) → [`model`] (learned system models) → [`metrics`] (static metrics and
//! simulated futures) → [`planning`] → [`mbrl_loop`] → [`sweep`] (many loop runs) →
//! [`render`] and [`report`]. [`seeds`], [`output`] (safe file writing and run locks),
//! [`interrupt`] (clean stops on signals), [`guard`] (decoder panics as errors),
//! [`progress`] (bars on a terminal, plain lines elsewhere) and [`determinism`] (pinned CPU
//! kernels) are the small shared utilities every stage may use;
//! the command line is a thin internal layer on top, run by hosts through [`run_cli`].
//!
//! The pipeline in a few lines: record a trace, train a model on it, sample from it (the
//! Python package `microbrl`, in `python/`, is built on the same calls).
//!
//! ```
//! use rand::SeedableRng;
//! # fn main() -> anyhow::Result<()> {
//! # let dir = tempfile::tempdir()?;
//! let system = mbrl::system_by_name("pendulum")?;
//! let mut policy = mbrl::policy::RandomPolicy::new(&system.spec().action);
//! let out = dir.path().join("random_pendulum"); // writes .mcap and its .parquet mirror
//! let request = mbrl::rollout::RecordRequest { system, policy: &mut policy, episodes: 3, steps: 50, seed: 0, out: &out };
//! mbrl::rollout::record(request)?;
//! let trace = mbrl::read_trace(&out.with_extension("parquet"), mbrl::ReadMode::Strict)?;
//! let data = mbrl::Transitions::from_trace(&trace)?;
//! let model = mbrl::fit(&mbrl::ModelSpec::parse("darmdn:3", &["epochs=2".into()])?, &data, 0)?;
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
//! let next = model.sample(data.observation(0), data.action(0), &mut rng)?; // one draw of s₁
//! assert_eq!(next.len(), system.spec().observation_dim());
//! # Ok(())
//! # }
//! ```

// The API is documented, and a `pub` item the crate root cannot reach is an internal that
// says so (`pub(crate)`).
#![warn(missing_docs, unreachable_pub)]

// The stages, in data-flow order, and the small host utilities (seeds, safe writing and run
// locks, clean stops on signals, guarded decoders, pinned CPU kernels) are the public API;
// each stage keeps its internals `pub(crate)`. The CLI and the benchmarks are internal: a
// host runs the command line through [`run_cli`].
pub mod determinism;
pub mod guard;
pub mod interrupt;
pub mod mbrl_loop;
pub mod metrics;
pub mod model;
pub mod output;
pub mod planning;
pub mod policy;
pub mod progress;
pub mod render;
pub mod report;
pub mod rollout;
pub mod seeds;
pub mod sweep;
pub mod system;
pub mod trace;

pub(crate) mod bench;
pub(crate) mod cli;
pub(crate) mod stats;

// The library's entry points, as the Python package (`python/`) and other hosts use them: a
// system and its spec, traces, model names, fitting and loading, the model interfaces, and
// the planners. The modules above hold the rest. `fit` trains; `fit_one_checked` trains and
// health-checks (retrying a failed fit), as every command does.
pub use metrics::health::{fit_one_checked, HealthPolicy};
pub use model::{
    fit, load, DensityModel, Dynamics, ModelName, ModelSpec, SystemModel, Transitions,
};
pub use planning::{Planner, PlannerSpec};
pub use system::{by_name as system_by_name, Env, System, SystemSpec};
pub use trace::{read_trace, Episode, ReadMode, Trace};

pub use cli::entry as run_cli;
