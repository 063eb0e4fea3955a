//! Traces: one run of a system under a policy, held in memory and stored as MCAP + Parquet.
//!
//! An episode of T steps holds T+1 observations/states and T actions/rewards: the last row
//! carries the final observation with no action (the reference CSVs' convention). Everything a
//! stage needs to know about a run (system, policy, seed, provenance) travels in [`RunMeta`],
//! and [`Trace::content_hash`] identifies the data independently of when and where it was written.

pub mod csv_io;
pub mod futures_io;
pub mod logs;
pub(crate) mod mcap_io;
pub(crate) mod parquet_io;
pub(crate) mod replay;
pub(crate) mod schema;
pub(crate) mod summary;

pub use parquet_io::recorded_hash;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use sha2::{Digest, Sha256};

use crate::output;
use crate::system::{self, System, SystemSpec};
/// Bumped when the on-disk layout changes incompatibly.
pub const FORMAT_VERSION: &str = "1";
/// The `source` of an episode run on the real system (simulated ones are `model:<name>`).
pub const SOURCE_REAL: &str = "real";

/// One episode of T steps: T+1 observation and state rows, T actions and rewards.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Position of the episode within its run (0-based).
    pub index: u32,
    /// The MBRL epoch (or the reference files' `epoch_id`) the episode belongs to.
    pub epoch: i64,
    /// Name of the policy that chose the actions (`random`, a planner such as `rs:100`).
    pub policy: String,
    /// `real`, or `model:<name>` for simulated data.
    pub source: String,
    /// T+1 observations, in the system's observation order.
    pub observations: Vec<Vec<f64>>,
    /// T+1 full states, in the system's state order.
    pub states: Vec<Vec<f64>>,
    /// T actions: `[index]` for a discrete action space, the input values for a box.
    pub actions: Vec<Vec<f64>>,
    /// T rewards, each obtained after the action of the same row.
    pub rewards: Vec<f64>,
    /// The last step ended the episode by the system's own rule (gymnasium's `terminated`);
    /// otherwise the episode was cut at its length (`truncated`).
    pub terminated: bool,
    /// The seed the environment was reset with (None for imported data): with the logged
    /// actions it reproduces the episode, in gymnasium too for a bridged system. Provenance,
    /// not content: the content hash leaves it out.
    pub reset_seed: Option<u64>,
}

impl Episode {
    /// T, the number of actions taken.
    pub fn steps(&self) -> usize {
        self.actions.len()
    }
    /// T+1, the number of observation rows (the final observation included).
    pub fn rows(&self) -> usize {
        self.observations.len()
    }
    /// Mean reward per step (0 for an episode without steps).
    pub fn mean_reward(&self) -> f64 {
        self.rewards.iter().sum::<f64>() / self.rewards.len().max(1) as f64
    }
}

/// Run-level facts, stored as MCAP metadata and Parquet key-value metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct RunMeta {
    /// The system the run is of, resolved once where the metadata is made or read.
    pub system: &'static dyn System,
    /// Name of the policy or stage that made the run (`random`, `rs:100`, `logged`, `futures`).
    pub policy: String,
    /// None for data that mbrl did not generate (imports).
    pub seed: Option<u64>,
    /// Steps per episode the run was made with (an import: its episodes' length, 0 when
    /// they differ in a CSV, the longest for logs).
    pub episode_length: usize,
    /// Version of the mbrl crate that made the run.
    pub mbrl_version: String,
    /// UTC, RFC 3339; the only field allowed to differ between two runs with the same seed.
    pub created_at: String,
    /// Free-form provenance such as `imported_from`.
    pub extra: BTreeMap<String, String>,
}

impl RunMeta {
    /// The metadata of a run made now by this build, with no extra provenance.
    pub fn new(
        system: &'static dyn System,
        policy: &str,
        seed: Option<u64>,
        episode_length: usize,
    ) -> Self {
        RunMeta {
            system,
            policy: policy.to_string(),
            seed,
            episode_length,
            mbrl_version: env!("CARGO_PKG_VERSION").to_string(),
            created_at: now_rfc3339(),
            extra: BTreeMap::new(),
        }
    }

    /// Flattens to string pairs (with the content hash) for MCAP / Parquet metadata.
    pub fn to_map(&self, content_hash: &str) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("system".into(), self.system.name().to_string());
        m.insert("policy".into(), self.policy.clone());
        m.insert(
            "seed".into(),
            self.seed.map(|s| s.to_string()).unwrap_or_default(),
        );
        m.insert("episode_length".into(), self.episode_length.to_string());
        m.insert("mbrl_version".into(), self.mbrl_version.clone());
        m.insert("created_at".into(), self.created_at.clone());
        m.insert("format_version".into(), FORMAT_VERSION.into());
        m.insert("spec".into(), self.system.spec().to_json());
        if !content_hash.is_empty() {
            m.insert("content_hash".into(), content_hash.into());
        }
        for (k, v) in &self.extra {
            m.insert(format!("extra.{k}"), v.clone());
        }
        m
    }

    /// Reads the metadata back, resolving its system: the one place a file's system name is
    /// looked up (a bridged or logged system from the embedded spec, without its bridge).
    pub fn from_map(m: &BTreeMap<String, String>) -> Result<Self> {
        let get = |k: &str| {
            m.get(k)
                .cloned()
                .with_context(|| format!("run metadata lacks '{k}'"))
        };
        let seed = get("seed")?;
        let episode_length = get("episode_length")?;
        let system = system::by_name_with_spec(&get("system")?, m.get("spec").map(String::as_str))?;
        Ok(RunMeta {
            system,
            policy: get("policy")?,
            seed: if seed.is_empty() {
                None
            } else {
                Some(
                    seed.parse()
                        .context("run metadata 'seed' is not an integer")?,
                )
            },
            episode_length: episode_length
                .parse()
                .context("run metadata 'episode_length' is not an integer")?,
            mbrl_version: get("mbrl_version")?,
            created_at: get("created_at")?,
            extra: m
                .iter()
                .filter_map(|(k, v)| k.strip_prefix("extra.").map(|k| (k.to_string(), v.clone())))
                .collect(),
        })
    }
}

/// A run held in memory: its metadata and its episodes in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Run-level facts (system, policy, seed, provenance).
    pub meta: RunMeta,
    /// The episodes, in the order they were run.
    pub episodes: Vec<Episode>,
}

impl Trace {
    /// The system the run is of.
    pub fn system(&self) -> &'static dyn System {
        self.meta.system
    }
    /// Steps (actions) over all episodes.
    pub fn total_steps(&self) -> usize {
        self.episodes.iter().map(Episode::steps).sum()
    }
    /// Observation rows over all episodes (steps plus one per episode).
    pub fn total_rows(&self) -> usize {
        self.episodes.iter().map(Episode::rows).sum()
    }
    /// The hex SHA-256 of the data ([`ContentHasher`]): the same for the same content,
    /// whenever and wherever it was written.
    pub fn content_hash(&self) -> String {
        let mut h = ContentHasher::new(self.system().spec());
        for e in &self.episodes {
            h.add_episode(e);
        }
        h.finish()
    }
}

/// Checks an episode against its system: shapes, finiteness, non-emptiness, action range.
/// Errors say which episode and row is wrong; callers prefix the file name.
pub fn validate_episode(system: &dyn System, e: &Episode) -> Result<()> {
    let spec = system.spec();
    let d = spec.observation_dim();
    let ep = e.index;
    if e.actions.is_empty() {
        bail!("episode {ep} has no steps (an episode needs at least one action)");
    }
    if e.observations.len() != e.actions.len() + 1 || e.states.len() != e.observations.len() {
        bail!(
            "episode {ep}: {} observations and {} states for {} actions (need actions + 1)",
            e.observations.len(),
            e.states.len(),
            e.actions.len()
        );
    }
    if e.rewards.len() != e.actions.len() {
        bail!(
            "episode {ep}: {} rewards for {} actions",
            e.rewards.len(),
            e.actions.len()
        );
    }
    let names = spec.observation_names();
    for (row, obs) in e.observations.iter().enumerate() {
        if obs.len() != d {
            bail!(
                "episode {ep} step {row}: {} observation values, system {} has {d}",
                obs.len(),
                system.name()
            );
        }
        if let Some(j) = obs.iter().position(|v| !v.is_finite()) {
            bail!("episode {ep} step {row}: {} is {}", names[j], obs[j]);
        }
    }
    for (row, s) in e.states.iter().enumerate() {
        if s.len() != spec.state_dim() {
            bail!(
                "episode {ep} step {row}: {} state values, system {} has {}",
                s.len(),
                system.name(),
                spec.state_dim()
            );
        }
        if let Some(j) = s.iter().position(|v| !v.is_finite()) {
            bail!(
                "episode {ep} step {row}: state {} is {}",
                spec.state[j],
                s[j]
            );
        }
    }
    for (row, a) in e.actions.iter().enumerate() {
        spec.action
            .check(a)
            .with_context(|| format!("episode {ep} step {row} (system {})", system.name()))?;
    }
    if let Some(row) = e.rewards.iter().position(|v| !v.is_finite()) {
        bail!("episode {ep} step {row}: reward is {}", e.rewards[row]);
    }
    Ok(())
}

/// SHA-256 over the data (not the creation time), fed episode by episode so that streaming
/// writers can compute it as they go.
///
/// Discrete actions are hashed as one byte per index and a `terminated` flag only when set, so
/// that the hashes of traces made before box actions and termination existed stay valid.
pub struct ContentHasher {
    hash: Sha256,
    discrete: bool,
}

impl ContentHasher {
    /// A hasher for episodes of the system `spec` describes (its name is hashed first).
    pub fn new(spec: &SystemSpec) -> Self {
        let mut h = Sha256::new();
        h.update(b"mbrl-trace-v1\0");
        h.update(spec.name.as_bytes());
        ContentHasher {
            hash: h,
            discrete: spec.action.is_discrete(),
        }
    }
    /// Feeds one episode; episodes must come in the trace's order.
    pub fn add_episode(&mut self, e: &Episode) {
        let h = &mut self.hash;
        h.update(b"\0episode");
        h.update(e.index.to_le_bytes());
        h.update(e.epoch.to_le_bytes());
        for s in [&e.policy, &e.source] {
            h.update((s.len() as u64).to_le_bytes());
            h.update(s.as_bytes());
        }
        h.update((e.actions.len() as u64).to_le_bytes());
        for (obs, state) in e.observations.iter().zip(&e.states) {
            for v in obs.iter().chain(state) {
                h.update(v.to_bits().to_le_bytes());
            }
        }
        for a in &e.actions {
            if self.discrete {
                h.update([a[0] as u8]);
            } else {
                for v in a {
                    h.update(v.to_bits().to_le_bytes());
                }
            }
        }
        for r in &e.rewards {
            h.update(r.to_bits().to_le_bytes());
        }
        if e.terminated {
            h.update(b"\0terminated");
        }
    }
    /// The digest as 64 lowercase hex digits.
    pub fn finish(self) -> String {
        self.hash
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// How to treat a file whose writer did not finish (no footer, cut mid-record).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReadMode {
    /// An unfinished file is an error.
    #[default]
    Strict,
    /// Keep every complete episode before the damage (MCAP only).
    Recover,
}

/// Reads a trace from `.mcap` or `.parquet`; a path without extension picks whichever exists
/// (Parquet first). Errors name the file.
pub fn read_trace(path: &Path, mode: ReadMode) -> Result<Trace> {
    let path = resolve_trace_path(path)?;
    let result = match extension(&path).as_str() {
        "mcap" | "partial" => mcap_io::read(&path, mode),
        "parquet" => parquet_io::read(&path),
        "csv" => bail!("CSV is an exchange format: bring it in with `mbrl import` first"),
        other => bail!("unknown trace extension '.{other}' (expected .mcap or .parquet)"),
    };
    let trace = result.with_context(|| path.display().to_string())?;
    check_pair(&path, &trace)?;
    Ok(trace)
}

/// A trace's MCAP and Parquet are written as a pair; if the other file of the pair is there
/// and records a different content, one of them is left from another run (a copy, or a kill
/// between the two renames). Reading either would silently disagree with the other, so say
/// which one is stale (the older file).
fn check_pair(path: &Path, trace: &Trace) -> Result<()> {
    let (other, other_hash) = match extension(path).as_str() {
        "mcap" => {
            let other = path.with_extension("parquet");
            let hash = parquet_io::recorded_hash(&other);
            (other, hash)
        }
        "parquet" => {
            let other = path.with_extension("mcap");
            let hash = mcap_io::recorded_hash(&other);
            (other, hash)
        }
        _ => return Ok(()),
    };
    let Some(other_hash) = other_hash else {
        return Ok(());
    };
    let own_hash = trace.content_hash();
    if own_hash == other_hash {
        return Ok(());
    }
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let ((stale, stale_hash), (fresh, fresh_hash)) = if modified(&other) < modified(path) {
        ((other.as_path(), &other_hash), (path, &own_hash))
    } else {
        ((path, &own_hash), (other.as_path(), &other_hash))
    };
    bail!(
        "{}: stale: it holds another trace (content hash {}…) than {} ({}…), which was written later; rerun the command that wrote them, or remove the stale file",
        stale.display(),
        short(stale_hash),
        fresh.display(),
        short(fresh_hash),
    )
}

fn short(hash: &str) -> &str {
    &hash[..hash.len().min(12)]
}

/// Reads a trace and checks that it belongs to `system`.
pub fn read_trace_of(path: &Path, system: &str, mode: ReadMode) -> Result<Trace> {
    let trace = read_trace(path, mode)?;
    if trace.meta.system.name() != system {
        bail!(
            "{}: trace is of system '{}', expected '{system}'",
            path.display(),
            trace.meta.system.name()
        );
    }
    Ok(trace)
}

fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

fn resolve_trace_path(path: &Path) -> Result<PathBuf> {
    if path.exists() {
        return Ok(path.to_path_buf());
    }
    if path.extension().is_none() {
        for ext in ["parquet", "mcap"] {
            let candidate = path.with_extension(ext);
            if candidate.exists() {
                return Ok(candidate);
            }
        }
    }
    // An io::Error of kind NotFound underneath, so that hosts can tell a missing file from a
    // bad one (the Python package raises FileNotFoundError); the line reads as before.
    Err(anyhow::Error::new(std::io::Error::new(
        std::io::ErrorKind::NotFound,
        format!("{}: no such trace file", path.display()),
    )))
}

/// `--out traces/NAME` → (`traces/NAME.mcap`, `traces/NAME.parquet`).
pub fn output_paths(out: &Path) -> (PathBuf, PathBuf) {
    let base = match extension(out).as_str() {
        "mcap" | "parquet" => out.with_extension(""),
        _ => out.to_path_buf(),
    };
    let with = |ext: &str| {
        let mut s = base.clone().into_os_string();
        s.push(".");
        s.push(ext);
        PathBuf::from(s)
    };
    (with("mcap"), with("parquet"))
}

/// Writes a whole trace as MCAP + Parquet; each file appears only once complete.
pub fn write_trace(trace: &Trace, out: &Path) -> Result<(PathBuf, PathBuf)> {
    // Every episode is in memory: a failed write has nothing to keep for `--recover`.
    let mut writer = TraceWriter::open(out, trace.meta.clone(), false)?;
    for e in &trace.episodes {
        writer.write_episode(e)?;
    }
    writer.finish()
}

/// Streams episodes into both files of a trace as they are produced.
///
/// Both files are written under temporary names of their own (`NAME.mcap.<pid>.partial`) and
/// renamed only once both are finished, so an existing trace of the same name survives a
/// failed run, and a second writer of the same trace fails at once (see `crate::output`).
/// The MCAP is flushed after every episode, so a killed writer leaves a `.partial` MCAP
/// whose complete episodes `ReadMode::Recover` reads.
pub struct TraceWriter {
    system: &'static dyn System,
    mcap: mcap_io::McapTraceWriter,
    parquet: parquet_io::ParquetTraceWriter,
    hasher: ContentHasher,
    next_row: u64,
    paths: (PathBuf, PathBuf),
    pending: (output::Pending, output::Pending),
    _lock: output::Lock,
}

impl TraceWriter {
    /// A writer of episodes as they are produced: a failed or killed run leaves its MCAP as
    /// a `.partial` whose complete episodes `--recover` reads.
    pub fn create(out: &Path, meta: RunMeta) -> Result<Self> {
        Self::open(out, meta, true)
    }

    fn open(out: &Path, meta: RunMeta, keep_partial: bool) -> Result<Self> {
        let system = meta.system;
        let paths = output_paths(out);
        let mcap_pending = output::Pending::begin(&paths.0)?;
        // One lock for the pair: the MCAP and the Parquet of a trace are replaced together.
        let pending = (
            if keep_partial {
                mcap_pending.keep_on_failure()
            } else {
                mcap_pending
            },
            output::Pending::begin(&paths.1)?,
        );
        let lock = output::Lock::acquire(pending.0.target())?;
        // A killed writer's MCAP is kept while it has complete episodes to recover.
        pending.0.remove_stale(|partial| {
            mcap_io::read(partial, ReadMode::Recover).is_ok_and(|t| !t.episodes.is_empty())
        });
        pending.1.remove_stale(|_| false);
        let mcap = mcap_io::McapTraceWriter::create(pending.0.temp(), system, &meta)?;
        let parquet = parquet_io::ParquetTraceWriter::create(pending.1.temp(), system, &meta)?;
        Ok(TraceWriter {
            system,
            hasher: ContentHasher::new(system.spec()),
            mcap,
            parquet,
            next_row: 0,
            paths,
            pending,
            _lock: lock,
        })
    }

    /// The MCAP being written, which a failed or stopped run leaves behind.
    pub fn partial_mcap(&self) -> &Path {
        self.pending.0.temp()
    }

    /// Checks `e` against the system and appends it to both files; an invalid episode is
    /// refused and nothing is written.
    pub fn write_episode(&mut self, e: &Episode) -> Result<()> {
        validate_episode(self.system, e)
            .with_context(|| format!("{}: refusing to write", self.paths.0.display()))?;
        self.mcap.write_episode(e, self.next_row)?;
        self.parquet.write_episode(e, self.next_row)?;
        self.hasher.add_episode(e);
        self.next_row += e.rows() as u64;
        Ok(())
    }

    /// Finishes both files (adding the content hash) and moves them into place.
    pub fn finish(self) -> Result<(PathBuf, PathBuf)> {
        let hash = self.hasher.finish();
        self.mcap.finish(&hash)?;
        self.parquet.finish(&hash)?;
        let (mcap, parquet) = self.pending;
        // Both must read back before either replaces the previous pair.
        let unreadable =
            |path: &Path| format!("{}: the finished file does not read back", path.display());
        mcap_io::verify(mcap.temp()).with_context(|| unreadable(&self.paths.0))?;
        output::verify_parquet(parquet.temp()).with_context(|| unreadable(&self.paths.1))?;
        mcap.commit()?;
        parquet.commit()?;
        Ok(self.paths)
    }
}

/// Current UTC time as RFC 3339 (seconds), without a date-time dependency.
/// `SOURCE_DATE_EPOCH` (the reproducible-builds convention) pins it, for byte-identical files.
pub fn now_rfc3339() -> String {
    let pinned = std::env::var("SOURCE_DATE_EPOCH")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok());
    let secs = pinned.unwrap_or_else(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0)
    });
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil-from-days (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// An `angle` observable whose values, as a source brought them, left [−π, π).
#[derive(Debug, Clone, PartialEq)]
pub struct WrappedAngle {
    /// The observable's name.
    pub name: String,
    /// How many of its values were outside, and were wrapped.
    pub outside: usize,
    /// How many of its values were seen in all.
    pub values: usize,
    /// The range the source held.
    pub min: f64,
    /// The upper end of that range (`min` is the lower).
    pub max: f64,
}

impl WrappedAngle {
    fn new(name: &str) -> Self {
        WrappedAngle {
            name: name.to_string(),
            outside: 0,
            values: 0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
        }
    }

    /// Counts one value as the source held it and returns it wrapped.
    fn add(&mut self, logged: f64) -> f64 {
        let wrapped = crate::system::spec::wrap_angle(logged);
        self.values += 1;
        self.min = self.min.min(logged);
        self.max = self.max.max(logged);
        self.outside += usize::from(wrapped.to_bits() != logged.to_bits());
        wrapped
    }

    /// The range and count of `values` of the angle `name`, as `inspect-mcap --spec` reports
    /// them before anything is imported.
    pub fn measure(name: &str, values: impl Iterator<Item = f64>) -> Self {
        let mut w = WrappedAngle::new(name);
        for v in values {
            w.add(v);
        }
        w
    }

    /// One line for the user and for the trace's metadata (`wrapped_angles`).
    pub fn describe(&self) -> String {
        format!(
            "angle '{}' spans [{:.3}, {:.3}] rad in the source: {} of {} values outside [−π, π) were wrapped (the source's values are kept in the state columns)",
            self.name, self.min, self.max, self.outside, self.values
        )
    }
}

/// Wraps the `angle` observables of `rows` into [−π, π) in place, where a source (a CSV file,
/// a user's MCAP log) enters mbrl: a continuous joint or a multi-turn encoder counts turns,
/// and every later stage reads an angle as wrapped. What the source held, per angle that was
/// outside, goes into `meta` (`wrapped_angles`), one line each, for `info` and the importer.
pub fn wrap_observed_angles<'a>(
    spec: &SystemSpec,
    rows: impl Iterator<Item = &'a mut Vec<f64>>,
    meta: &mut RunMeta,
) {
    let angles = spec.angle_dimensions();
    let mut seen: Vec<WrappedAngle> = angles
        .iter()
        .map(|&j| WrappedAngle::new(&spec.observables[j].name))
        .collect();
    for row in rows {
        for (w, &j) in seen.iter_mut().zip(&angles) {
            row[j] = w.add(row[j]);
        }
    }
    let lines: Vec<String> = seen
        .iter()
        .filter(|w| w.outside > 0)
        .map(WrappedAngle::describe)
        .collect();
    if !lines.is_empty() {
        meta.extra.insert("wrapped_angles".into(), lines.join("; "));
    }
}

/// Builds an episode from observations alone (states derived), e.g. for imports and models.
pub fn episode_from_observations(
    system: &dyn System,
    index: u32,
    epoch: i64,
    policy: &str,
    source: &str,
    observations: Vec<Vec<f64>>,
    actions: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    terminated: bool,
) -> Episode {
    let states = observations
        .iter()
        .map(|o| system.state_from_observation(o))
        .collect();
    Episode {
        index,
        epoch,
        policy: policy.to_string(),
        source: source.to_string(),
        observations,
        states,
        actions,
        rewards,
        terminated,
        reset_seed: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_has_the_right_shape() {
        let t = now_rfc3339();
        assert_eq!(t.len(), 20, "{t}");
        assert!(t.starts_with("20") && t.ends_with('Z'));
    }

    #[test]
    fn output_paths_strip_known_extensions() {
        let (m, p) = output_paths(Path::new("traces/run.v2"));
        assert_eq!(m, PathBuf::from("traces/run.v2.mcap"));
        assert_eq!(p, PathBuf::from("traces/run.v2.parquet"));
        let (m, _) = output_paths(Path::new("traces/run.parquet"));
        assert_eq!(m, PathBuf::from("traces/run.mcap"));
    }

    #[test]
    fn meta_round_trips_through_a_map() {
        let mut meta = RunMeta::new(&system::acrobot::Acrobot, "random", Some(3), 200);
        meta.extra.insert("imported_from".into(), "x.csv".into());
        let back = RunMeta::from_map(&meta.to_map("abc")).unwrap();
        assert_eq!(back, meta);
    }
}
