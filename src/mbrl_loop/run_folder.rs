//! A loop run's folder: `run.json`, one `seed_S/` per seed (its trace, its epochs' models,
//! its `epochs.parquet`), and the lock that marks a seed folder as being run.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::config::{LoopConfig, LoopRun};
use crate::trace::{self, Episode, ReadMode};

/// The folder of one seed of the run in `run`.
pub fn seed_dir(run: &Path, seed: u64) -> PathBuf {
    run.join(format!("seed_{seed}"))
}

fn config_path(run: &Path) -> PathBuf {
    run.join("run.json")
}

/// The definition of the run in `run` (its run.json), as text: reports read it without
/// starting anything a name stands for (a gymnasium bridge, say).
pub fn read_config(run: &Path) -> Result<LoopConfig> {
    let p = config_path(run);
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("{}: not a loop run folder (no run.json)", run.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: unreadable", p.display()))
}

/// Creates the run folder (or checks that an existing one has the same definition).
pub fn prepare(run: &Path, resolved: &LoopRun) -> Result<()> {
    let config = &resolved.config;
    if config_path(run).exists() {
        let existing = read_config(run)?;
        if existing != *config {
            bail!(
                "{}: already holds a run of {} / {} on {}; use --resume or another --out",
                run.display(),
                existing.model,
                existing.planner,
                existing.system
            );
        }
        return Ok(());
    }
    std::fs::create_dir_all(run).with_context(|| format!("{}: cannot create", run.display()))?;
    crate::output::write_bytes(
        &config_path(run),
        serde_json::to_string_pretty(config)?.as_bytes(),
    )
}

/// The name whose advisory lock (`SEED_DIR/.seed.lock`, see `crate::output::Lock`) marks a
/// seed folder as being run, so that a second `mbrl loop` on the same folder (a second
/// terminal, a script run twice) stops instead of interleaving episodes. The kernel drops
/// the lock when its process ends, however it ends.
pub(super) fn seed_lock_name(seed_dir: &Path) -> PathBuf {
    seed_dir.join("seed")
}

/// The process that is running a seed folder now, if any: a seed with fewer epochs than
/// planned is either being run or was stopped and waits for `--resume`.
pub fn running_pid(seed_dir: &Path) -> Option<u32> {
    crate::output::Lock::holder(&seed_lock_name(seed_dir))
}

/// The complete episodes a seed has so far (none for a new run). The MCAP is the seed's
/// source of truth: if a kill came between the renames of the trace pair, its Parquet
/// mirror is one epoch behind, and is rewritten here from the MCAP.
pub(super) fn existing_episodes(dir: &Path, system: &str) -> Result<Vec<Episode>> {
    let mcap = dir.join("trace.mcap");
    if !mcap.exists() {
        return Ok(vec![]);
    }
    let trace = trace::mcap_io::read(&mcap, ReadMode::Strict)
        .with_context(|| mcap.display().to_string())?;
    if trace.meta.system.name() != system {
        bail!(
            "{}: trace is of system '{}', expected '{system}'",
            mcap.display(),
            trace.meta.system.name()
        );
    }
    let parquet = dir.join("trace.parquet");
    if trace::parquet_io::recorded_hash(&parquet) != Some(trace.content_hash()) {
        trace::write_trace(&trace, &dir.join("trace"))?;
    }
    Ok(trace.episodes)
}

/// The file stem of the model an epoch planned with, in the seed's `models` folder.
pub fn epoch_model_name(epoch: usize) -> String {
    format!("epoch_{epoch:03}")
}
