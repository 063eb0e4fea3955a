//! The MBRL loop: epoch 1 runs the random policy; every later epoch trains the model from
//! scratch on all transitions so far and runs the planner with it on the real system.
//!
//! Everything is on disk as it happens and a run can be resumed after any kill: per seed,
//! the trace holds the complete episodes (rewritten atomically after each epoch), each
//! epoch's model is saved, and `epochs.parquet` holds the per-epoch statistics. The trace is
//! the source of truth on resume; training and planning are seeded per (seed, epoch), so a
//! resumed run continues exactly as an uninterrupted one would.
//!
//! By concern: `config` (run.json's text and the run it resolves to), `run_folder` (the
//! folder's layout and locks), `epoch` (one seed, epoch by epoch), `epoch_table`
//! (`epochs.parquet`), `pool` (seed processes, shared with the sweep), `metrics` (MAR,
//! RMAR, MRCP).

pub(crate) mod config;
pub(crate) mod epoch;
pub(crate) mod epoch_table;
pub(crate) mod metrics;
pub(crate) mod pool;
pub(crate) mod run_folder;

use std::path::Path;

use anyhow::{bail, Result};

pub use config::{parse_seeds, LoopConfig, LoopRun, WarmStart, FIRST_WARM_EPOCH};
pub use epoch::{fit_epoch_model, process_cpu_seconds, run_seed};
pub use epoch_table::{read_epoch_rows, read_run_rows, write_epoch_rows, EpochRow};
pub use run_folder::{epoch_model_name, prepare, read_config, running_pid, seed_dir};

use crate::progress::{Pace, Progress};

/// Runs every seed of the run (one after another, or `jobs` child processes at a time; each
/// seed is reproducible on its own either way), then merges the per-seed statistics into
/// `RUN/epochs.parquet`.
pub fn run_all(
    run: &Path,
    resolved: &LoopRun,
    jobs: usize,
    child_args: &[String],
) -> Result<Vec<EpochRow>> {
    let config = &resolved.config;
    if jobs > 1 && config.seeds.len() > 1 {
        let tasks: Vec<pool::SeedTask> = config
            .seeds
            .iter()
            .map(|&seed| pool::SeedTask {
                dir: run.to_path_buf(),
                seed,
                log: None,
            })
            .collect();
        let mut failed = None;
        let mut bar = Progress::new(
            tasks.len() as u64,
            "seeds done",
            &format!("mbrl loop {}", run.display()),
            Pace::Even,
        );
        pool::run(
            &tasks,
            jobs,
            child_args,
            pool::OnFailure::StopAll,
            &mut |i, outcome| {
                match outcome {
                    Ok(()) => bar.set_message(format!("seed {} finished", tasks[i].seed)),
                    Err(why) => {
                        bar.set_message(format!("seed {} failed", tasks[i].seed));
                        failed.get_or_insert((tasks[i].seed, why));
                    }
                }
                bar.inc();
            },
        )?;
        bar.finish();
        if let Some((seed, why)) = failed {
            bail!("{}: seed {seed} failed: {why}", run.display());
        }
    } else {
        for &seed in &config.seeds {
            // Each fit trains on all the data so far: later epochs cost more.
            let mut bar = Progress::new(
                config.epochs as u64,
                "epochs",
                &format!("mbrl loop {} seed {seed}", run.display()),
                Pace::Growing,
            );
            let done = read_epoch_rows(&seed_dir(run, seed).join("epochs.parquet"))?.len();
            bar.resume_from(done as u64);
            run_seed(run, resolved, seed, &mut |row| {
                bar.set_message(format!("MR {:.3}", row.mean_reward));
                bar.set_position(row.epoch as u64);
            })?;
            bar.finish();
        }
    }
    let mut all = vec![];
    for &seed in &config.seeds {
        all.extend(read_epoch_rows(
            &seed_dir(run, seed).join("epochs.parquet"),
        )?);
    }
    write_epoch_rows(&all, &run.join("epochs.parquet"))?;
    Ok(all)
}
