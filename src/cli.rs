//! The `mbrl` command line: argument parsing and dispatch to the library's stages.

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};

use crate::trace::replay::{replay, ReplayMode};
use crate::trace::{self, csv_io, ReadMode};
use crate::{policy, rollout, system};

#[derive(Parser, Debug)]
#[command(
    name = "mbrl",
    version,
    about = "Micro-data model-based RL: record, check and analyse Acrobot traces (MCAP + Parquet)"
)]
pub struct Cli {
    /// Threads for libtorch's intra-op pool. 1 is fastest for the small nets used here.
    #[arg(long, global = true, default_value_t = 1)]
    pub threads: i32,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a policy on a real system and log the episodes to NAME.mcap and NAME.parquet.
    Record {
        /// System to run: acrobot (raw angles) or acrobot_sincos.
        #[arg(long, value_parser = system_name)]
        system: String,
        /// Policy choosing the actions.
        #[arg(long, default_value = "random")]
        policy: String,
        /// Number of episodes.
        #[arg(long, default_value_t = 10)]
        episodes: u32,
        /// Steps (actions) per episode; each episode stores steps + 1 rows.
        #[arg(long, default_value_t = 200)]
        steps: usize,
        /// Run seed: the same seed gives the same trace, bit for bit.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output base path: writes OUT.mcap and OUT.parquet.
        #[arg(long)]
        out: PathBuf,
    },
    /// Convert a reference CSV (the paper authors' format) into a trace.
    Import {
        /// The CSV file.
        file: PathBuf,
        /// System whose observation columns the file holds.
        #[arg(long, value_parser = system_name)]
        system: String,
        /// Policy name to store with the episodes (the CSV does not say).
        #[arg(long, default_value = "imported")]
        policy: String,
        /// Output base path: writes OUT.mcap and OUT.parquet.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write a trace back in the reference CSV format, losslessly.
    Export {
        /// Trace file (.mcap or .parquet).
        trace: PathBuf,
        /// Output CSV path.
        #[arg(long)]
        csv: PathBuf,
        /// Read the complete episodes of a truncated MCAP instead of failing.
        #[arg(long)]
        recover: bool,
    },
    /// Re-simulate the recorded actions with the real dynamics and report the deviations.
    Replay {
        /// Trace file (.mcap or .parquet).
        trace: PathBuf,
        /// Largest allowed |simulated − recorded| of any observable; exits 1 above it.
        #[arg(long, default_value_t = 1e-9)]
        tolerance: f64,
        /// Step once from every recorded state instead of running each episode open loop
        /// from its initial state (for data stored with rounded values, where chaos amplifies
        /// the rounding over an episode).
        #[arg(long)]
        each_step: bool,
        /// Read the complete episodes of a truncated MCAP instead of failing.
        #[arg(long)]
        recover: bool,
    },
    /// Print episodes, steps, per-observable ranges, rewards and metadata of a trace.
    Info {
        /// Trace file (.mcap or .parquet).
        trace: PathBuf,
        /// Read the complete episodes of a truncated MCAP instead of failing.
        #[arg(long)]
        recover: bool,
    },
}

fn system_name(s: &str) -> Result<String, String> {
    system::by_name(s)
        .map(|_| s.to_string())
        .map_err(|e| e.to_string())
}

fn read_mode(recover: bool) -> ReadMode {
    if recover {
        ReadMode::Recover
    } else {
        ReadMode::Strict
    }
}

pub fn run(cli: Cli) -> Result<()> {
    if cli.threads < 1 {
        bail!("--threads must be at least 1");
    }
    tch::set_num_threads(cli.threads);
    match cli.command {
        Command::Record {
            system,
            policy,
            episodes,
            steps,
            seed,
            out,
        } => {
            if episodes == 0 || steps == 0 {
                bail!("--episodes and --steps must be at least 1");
            }
            let system = system::by_name(&system)?;
            let mut policy = policy::by_name(&policy, system.action_count())?;
            let (mcap, parquet) = rollout::record(rollout::RecordRequest {
                system,
                policy: policy.as_mut(),
                episodes,
                steps,
                seed,
                out: &out,
            })?;
            println!("wrote {} and {}", mcap.display(), parquet.display());
        }
        Command::Import {
            file,
            system,
            policy,
            out,
        } => {
            let mut t = csv_io::import(&file, &system, &policy)?;
            t.meta
                .extra
                .insert("imported_from".into(), file.display().to_string());
            let (mcap, parquet) = trace::write_trace(&t, &out)?;
            println!(
                "imported {} episodes ({} steps) from {} into {} and {}",
                t.episodes.len(),
                t.total_steps(),
                file.display(),
                mcap.display(),
                parquet.display()
            );
        }
        Command::Export {
            trace: path,
            csv,
            recover,
        } => {
            let t = trace::read_trace(&path, read_mode(recover))?;
            csv_io::export(&t, &csv)?;
            println!("wrote {} ({} rows)", csv.display(), t.total_rows());
        }
        Command::Replay {
            trace: path,
            tolerance,
            each_step,
            recover,
        } => {
            let t = trace::read_trace(&path, read_mode(recover))?;
            let system = t.system()?;
            let mode = if each_step {
                ReplayMode::EachStep
            } else {
                ReplayMode::Episode
            };
            let report = replay(&t, system, mode);
            println!(
                "{}: replayed {} transitions ({})",
                path.display(),
                report.transitions,
                if each_step {
                    "each step"
                } else {
                    "open loop per episode"
                }
            );
            for (name, dev) in report.observation_names.iter().zip(&report.max_deviation) {
                println!("  max |deviation| {name:<12} {dev:.3e}");
            }
            println!(
                "  max |deviation| {:<12} {:.3e}",
                "reward", report.max_reward_deviation
            );
            let worst = report.max_observation_deviation();
            if worst > tolerance {
                bail!(
                    "{}: replay deviates by {worst:.3e} > tolerance {tolerance:.1e} (worst at episode {} step {})",
                    path.display(),
                    report.worst.0,
                    report.worst.1
                );
            }
            println!("  ok: within tolerance {tolerance:.1e}");
        }
        Command::Info {
            trace: path,
            recover,
        } => {
            let t = trace::read_trace(&path, read_mode(recover))?;
            let system = t.system()?;
            println!("{}", path.display());
            print!("{}", trace::summary::render(&t, system.observation_names()));
        }
    }
    Ok(())
}
