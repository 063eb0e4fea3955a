//! Flag values parsed at the edge: what clap cannot derive from a type's own `FromStr`.

use std::str::FromStr;

use crate::system;
use crate::trace::ReadMode;

/// A built-in system, or `gym:ENV_ID` (described by the bridge when the command runs, so that
/// its failures are reported as one line like every other error).
pub(crate) fn system_name(s: &str) -> Result<String, String> {
    if s.starts_with(system::gym::PREFIX) {
        return Ok(s.to_string());
    }
    resolve_system(s)
        .map(|_| s.to_string())
        .map_err(|e| e.to_string())
}

/// The system a `--system` (or `--plan-on`) value names: the CLI's one lookup of a system by
/// name; everything below takes the system itself.
pub(crate) fn resolve_system(name: &str) -> anyhow::Result<&'static dyn system::System> {
    system::by_name(name)
}

/// `--seeds`: a range `0..3` or a list `0,1,2`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Seeds(pub Vec<u64>);

impl FromStr for Seeds {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        crate::mbrl_loop::parse_seeds(s).map(Seeds)
    }
}

/// A count flag's parser: a whole number in `min..=max`, refused at the edge with one line
/// naming the flag, the value and the range (sizes that would exhaust memory never reach the
/// library).
pub(crate) fn bounded<T>(min: u64, max: u64) -> clap::builder::RangedU64ValueParser<T>
where
    T: TryFrom<u64> + Clone + Send + Sync + 'static,
    <T as TryFrom<u64>>::Error: std::error::Error + Send + Sync + 'static,
{
    clap::builder::RangedU64ValueParser::<T>::new().range(min..=max)
}

/// The splits a metric table scores.
pub(crate) const SPLITS: [&str; 3] = ["train", "valid", "test"];

pub(crate) fn read_mode(recover: bool) -> ReadMode {
    if recover {
        ReadMode::Recover
    } else {
        ReadMode::Strict
    }
}

/// The `--preset` flag of the commands that name models: which preset set every named model
/// takes where its name does not say (`darmdn:10@reference` does).
#[derive(clap::Args, Debug, Clone, Copy)]
pub(crate) struct PresetSet {
    /// Preset set of every model named: paper (Table 6) or reference (the authors' code), as
    /// `@paper` / `@reference` after one name.
    #[arg(long, value_enum, default_value_t = Preset::Paper)]
    pub preset: Preset,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Preset {
    Paper,
    Reference,
}

impl PresetSet {
    pub(crate) fn apply(self, mut name: crate::model::ModelName) -> crate::model::ModelName {
        if self.preset == Preset::Reference {
            name.reference = true;
        }
        name
    }
}

/// The `--max-memory` flag shared by the commands that fit models or simulate futures.
#[derive(clap::Args, Debug, Clone, Copy)]
pub(crate) struct MemoryBudget {
    /// Refuse a request whose estimated memory (model fits, simulated futures) exceeds this
    /// many GiB; the error gives the estimate.
    #[arg(long = "max-memory", value_name = "GIB", default_value_t = 8.0)]
    pub max_memory_gib: f64,
}

impl MemoryBudget {
    pub(crate) fn bytes(self) -> u64 {
        (self.max_memory_gib.max(0.0) * (1u64 << 30) as f64) as u64
    }
}

/// The flags of the commands that fit models: how a fit that fails its health check
/// (`metrics::health`) is retried, and whether its last attempt may be kept.
#[derive(clap::Args, Debug, Clone, Copy)]
pub(crate) struct FitHealthArgs {
    /// Fits a model may take in all when its health check fails (the first and its retries,
    /// each from a seed derived from the fit's).
    #[arg(long, default_value_t = crate::metrics::health::DEFAULT_ATTEMPTS, value_parser = bounded::<usize>(1, 100))]
    pub fit_attempts: usize,
    /// Keep the last attempt of a fit that never passed its health check, marked as such in
    /// its sidecar and tables, instead of failing the command.
    #[arg(long)]
    pub keep_unhealthy: bool,
}

impl FitHealthArgs {
    pub(crate) fn policy(self) -> crate::metrics::health::HealthPolicy {
        crate::metrics::health::HealthPolicy {
            attempts: self.fit_attempts,
            keep_unhealthy: self.keep_unhealthy,
        }
    }
}
