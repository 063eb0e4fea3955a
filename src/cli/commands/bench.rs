//! `mbrl bench …`: benchmarks timed side by side with their PyTorch peers.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::cli::values::bounded;
use anyhow::Result;

use crate::bench;

/// What a benchmark needs to run its PyTorch peer on the reference data.
#[derive(clap::Args, Debug)]
pub struct PeerArgs {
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
pub enum BenchCommand {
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

pub fn run(what: BenchCommand, threads: i32) -> Result<ExitCode> {
    let result = match what {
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
