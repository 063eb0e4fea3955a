//! The `mbrl` command line: argument parsing and dispatch to the library's stages.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use crate::model::{self, ModelSpec, SystemModel, Transitions};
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
    /// Train a system model on a trace and save it (NAME.safetensors + NAME.json sidecar).
    Train {
        /// Model: arlin, darnn, darnn_det, dmdn:D, dmdn_det:D, darmdn:D, darmdn_det:D, pets, pets_det.
        #[arg(long)]
        model: String,
        /// Training trace (.mcap or .parquet).
        #[arg(long)]
        trace: PathBuf,
        /// Output base path: writes OUT.safetensors and OUT.json.
        #[arg(long)]
        out: PathBuf,
        /// Override a preset field, e.g. --set epochs=50 --set lr=1e-3 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Seed of the validation split, initialisation and minibatch order.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Benchmarks, each timed side by side with a plain PyTorch peer (prints one JSON line).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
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

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Seconds per DARMDN(10) training epoch on the 4,500 training transitions of the
    /// reference linear data, against bench/train_peer.py.
    Train {
        /// Epochs to time (both sides).
        #[arg(long, default_value_t = 3)]
        epochs: usize,
        /// The reference raw-angle linear data set.
        #[arg(
            long,
            default_value = "../shared/reference-data/acrobot/linear/X_train.csv"
        )]
        csv: PathBuf,
        /// Python with torch for the peer [default: $MBRL_PYTHON or ~/.cache/mbrl/venv/bin/python].
        #[arg(long)]
        python: Option<PathBuf>,
        /// Folder holding the peer scripts.
        #[arg(long, default_value = "bench")]
        peer_dir: PathBuf,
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
        Command::Train {
            model,
            trace: path,
            out,
            overrides,
            seed,
        } => {
            let spec = ModelSpec::parse(&model, &overrides)?;
            let t = trace::read_trace(&path, ReadMode::Strict)?;
            let data = Transitions::from_trace(&t).with_context(|| path.display().to_string())?;
            let model = train_with_progress(&spec, &data, seed)
                .with_context(|| format!("{}: training {}", path.display(), spec.name))?;
            model.save(&out)?;
            let (weights, json) = crate::model::store::model_paths(&out);
            println!(
                "trained {} on {} transitions of {}; wrote {} and {}",
                spec.name,
                data.len(),
                path.display(),
                weights.display(),
                json.display()
            );
        }
        Command::Bench { what } => match what {
            BenchCommand::Train {
                epochs,
                csv,
                python,
                peer_dir,
            } => {
                let python = python.unwrap_or_else(crate::bench::default_python);
                let result =
                    crate::bench::bench_train(&csv, epochs, cli.threads, &python, &peer_dir)?;
                println!("{result}");
            }
        },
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

/// Fits a model with a progress bar over epochs (epoch, train/val loss summed over nets, lr).
fn train_with_progress(
    spec: &ModelSpec,
    data: &Transitions,
    seed: u64,
) -> Result<Box<dyn SystemModel>> {
    if spec.config.family == model::Family::Arlin {
        return model::fit(spec, data, seed);
    }
    let bar = rollout::progress_bar(spec.config.epochs as u64, "epochs");
    let mut report = |p: model::engine::EpochProgress<'_>| {
        let sum = |v: &[f64]| v.iter().sum::<f64>();
        let lr = p.record.lr.iter().copied().fold(f64::INFINITY, f64::min);
        bar.set_message(format!(
            "train {:.4} val {:.4} lr {lr:.1e}",
            sum(&p.record.train_loss),
            sum(&p.record.val_loss)
        ));
        bar.inc(1);
    };
    let mut models =
        model::neural::fit_many(spec, std::slice::from_ref(data), &[seed], &mut report)?;
    bar.finish_and_clear();
    Ok(Box::new(models.remove(0)))
}
