//! `mbrl bench …`: benchmarks timed side by side with their PyTorch peers.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::cli::values::bounded;
use anyhow::Result;

use crate::bench;

/// What a benchmark needs to run its PyTorch peer on the reference data.
#[derive(clap::Args, Debug)]
pub(crate) struct PeerArgs {
    /// The reference raw-angle linear data set (the benchmarked model learns from it).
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
}

#[derive(clap::Subcommand, Debug)]
pub(crate) enum BenchCommand {
    /// Median seconds of one planning step (100 sequences × 5 particles × 10 steps for RS)
    /// with DARMDN(10), against bench/plan_peer.py.
    Plan {
        /// Planner: rs:100, icem:100 or mppi:100 (the peer implements these).
        #[arg(long, default_value = "rs:100")]
        planner: crate::planning::PlannerSpec,
        /// Timed planning steps (both sides).
        #[arg(long, default_value_t = 20, value_parser = bounded::<usize>(1, 10000))]
        repeats: usize,
        #[command(flatten)]
        peer: PeerArgs,
    },
    /// One raw-Acrobot loop epoch (DARMDN(10) trained from scratch, then a 200-step RS(100)
    /// episode) at each size: one JSON line per size. Give `--set KEY=VALUE` to time other
    /// trainer settings, e.g. `--set stop_at_floor=true`, beside today's defaults.
    Loop {
        /// Transitions the model trains on, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "5000,10000,20000")]
        sizes: Vec<usize>,
        /// Steps of the planned episode (and of the recorded ones).
        #[arg(long, default_value_t = 200, value_parser = bounded::<usize>(1, 100000))]
        steps: usize,
        /// Override a preset field of DARMDN(10) (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also time the loop's warm start with this budget (training epochs) at each size,
        /// printed beside the from-scratch line.
        #[arg(long, value_parser = bounded::<usize>(1, 100000))]
        warm_start: Option<usize>,
    },
    /// The static side of a warm-started loop run: at each epoch and seed, the model the
    /// run planned with beside one trained from scratch on the same rows, scored on their
    /// validation rows and on the episode that epoch ran. One JSON line per (seed, epoch).
    WarmStart {
        /// A loop run folder made with `mbrl loop --warm-start`.
        run: PathBuf,
        /// Loop epochs to compare, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "50,100")]
        epochs: Vec<usize>,
        /// Also refit each compared epoch's warm start (from the previous epoch's saved
        /// model, the run's budget) at this initial learning rate.
        #[arg(long, value_name = "LR")]
        refit_lr: Option<f64>,
        /// Override a preset field of the from-scratch fit only (repeatable), on top of the
        /// run's own overrides: asks whether another from-scratch setting closes the gap
        /// to the warm start, e.g. `--scratch-set plateau_rule=torch`.
        #[arg(long = "scratch-set", value_name = "KEY=VALUE")]
        scratch_overrides: Vec<String>,
    },
    /// Seconds per DARMDN(10) training epoch on the 4,500 training transitions of the
    /// reference linear data, against bench/train_peer.py.
    Train {
        /// Epochs to time (both sides).
        #[arg(long, default_value_t = 3, value_parser = bounded::<usize>(1, 1000))]
        epochs: usize,
        #[command(flatten)]
        peer: PeerArgs,
    },
}

pub(crate) fn run(what: BenchCommand, threads: i32) -> Result<ExitCode> {
    let result = match what {
        BenchCommand::Loop {
            sizes,
            steps,
            overrides,
            seed,
            warm_start,
        } => {
            bench::bench_loop(&sizes, steps, &overrides, seed, warm_start, &mut |line| {
                println!("{line}")
            })?;
            return Ok(ExitCode::SUCCESS);
        }
        BenchCommand::WarmStart {
            run,
            epochs,
            refit_lr,
            scratch_overrides,
        } => {
            bench::bench_warm_start_static(
                &run,
                &epochs,
                refit_lr,
                &scratch_overrides,
                &mut |line| println!("{line}"),
            )?;
            return Ok(ExitCode::SUCCESS);
        }
        BenchCommand::Plan {
            repeats,
            peer,
            planner,
        } => {
            let python = peer.python.unwrap_or_else(bench::default_python);
            bench::bench_plan(
                &peer.csv,
                repeats,
                threads,
                &python,
                &peer.peer_dir,
                &planner,
            )?
        }
        BenchCommand::Train { epochs, peer } => {
            let python = peer.python.unwrap_or_else(bench::default_python);
            bench::bench_train(&peer.csv, epochs, threads, &python, &peer.peer_dir)?
        }
    };
    println!("{result}");
    Ok(ExitCode::SUCCESS)
}
