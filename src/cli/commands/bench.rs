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
    /// The offline A/B of models for the loop: at each epoch of one seed of a loop run,
    /// every candidate is fitted on exactly the data that epoch's fit saw and plans
    /// `--episodes` episodes on the true system with the run's planner, from resets and
    /// planner seeds shared by all candidates (paired differences). One JSON line per fit,
    /// then the summary table (also OUT/summary.md); OUT/episodes.parquet holds every
    /// episode, and a stopped A/B continues where it stopped.
    LoopAb {
        /// A loop run folder.
        run: PathBuf,
        /// The seed of the run whose data the candidates are fitted on.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Loop epochs whose fit data are used, comma-separated (each at least 2).
        #[arg(long, value_delimiter = ',', default_value = "10,25,50,90")]
        epochs: Vec<usize>,
        /// A candidate, `LABEL=MODEL [KEY=VALUE …]` (repeatable; the first is the baseline
        /// of the paired differences). KEY is a model key, or warm_start, warm_start_lr,
        /// warm_start_from for the loop's warm start. Default: the run's model, its
        /// `@reference` settings, standardize=false, width=50, epochs=600, drop_last=true,
        /// and the warm start 50 epochs at lr 1e-4 from epoch 26.
        #[arg(long = "candidate", value_name = "LABEL=MODEL [KEY=VALUE …]")]
        candidates: Vec<String>,
        /// Episodes each fit of a candidate plans at each epoch (the same resets for all).
        #[arg(long, default_value_t = 10, value_parser = bounded::<usize>(1, 100000))]
        episodes: usize,
        /// Fits per candidate and epoch (the first with the loop's fit seed, fit k's seed
        /// the same for every candidate); the CIs are over the fits.
        #[arg(long, default_value_t = 3, value_parser = bounded::<usize>(1, 1000))]
        fits: usize,
        /// Output folder [default: RUN/loop_ab_seed_SEED].
        #[arg(long)]
        out: Option<PathBuf>,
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
        BenchCommand::LoopAb {
            run,
            seed,
            epochs,
            candidates,
            episodes,
            fits,
            out,
        } => {
            use bench::loop_ab::{self, Candidate};
            let candidates = if candidates.is_empty() {
                let config = crate::mbrl_loop::read_config(&run)?;
                loop_ab::default_candidates(&config.model, &config.overrides)?
            } else {
                candidates
                    .iter()
                    .map(|c| Candidate::parse(c))
                    .collect::<Result<Vec<_>>>()?
            };
            let out = out.unwrap_or_else(|| loop_ab::default_out(&run, seed));
            loop_ab::run(
                &loop_ab::LoopAbRequest {
                    run: &run,
                    seed,
                    epochs: &epochs,
                    candidates: &candidates,
                    episodes,
                    fits,
                    out: &out,
                },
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
