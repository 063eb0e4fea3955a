//! The `mbrl` command line: argument parsing and dispatch to the library's stages.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use crate::model::{self, ModelSpec, SystemModel, Transitions};
use crate::trace::replay::{replay, ReplayMode};
use crate::trace::{self, csv_io, ReadMode};
use crate::{planning, rollout, system};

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
        /// System to run (`mbrl systems` lists them).
        #[arg(long, value_parser = system_name)]
        system: String,
        /// Policy: random, rs:N / cem:N (planning with --model), true-rs:N / true-cem:N
        /// (planning on the true dynamics).
        #[arg(long, default_value = "random")]
        policy: String,
        /// Model file a planner policy plans with (models/NAME).
        #[arg(long)]
        model: Option<PathBuf>,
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
    /// Make a static data set with the paper's recipe.
    Dataset {
        #[command(subcommand)]
        what: DatasetCommand,
    },
    /// Run a planner on the true dynamics: mean reward ± 90 % CI (the paper's Table 5).
    Optimum {
        #[arg(long, value_parser = system_name, default_value = "acrobot")]
        system: String,
        /// Planner: rs:N or cem:N (planned on the true dynamics).
        #[arg(long, default_value = "rs:100")]
        planner: String,
        #[arg(long, default_value_t = 100)]
        episodes: u32,
        #[arg(long, default_value_t = 200)]
        steps: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also write the episodes as a trace (OUT.mcap + OUT.parquet).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The MBRL loop: random epoch 1, then train-from-scratch + plan on the real system.
    Loop {
        #[arg(long, value_parser = system_name)]
        system: Option<String>,
        /// Model trained at every epoch (e.g. darmdn:10).
        #[arg(long)]
        model: Option<String>,
        /// Planner: rs:N or cem:N.
        #[arg(long, default_value = "rs:100")]
        planner: String,
        /// Epochs N (epoch 1 is random).
        #[arg(long, default_value_t = 100)]
        epochs: usize,
        /// Steps per epoch T.
        #[arg(long, default_value_t = 200)]
        steps: usize,
        /// Seeds: a range `0..3` or a list `0,1,2`.
        #[arg(long, default_value = "0..3")]
        seeds: String,
        /// Run folder (runs/NAME).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Continue the run in this folder where it stopped.
        #[arg(long, conflicts_with = "out")]
        resume: Option<PathBuf>,
        /// Seeds run in parallel, as separate processes.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Log the planner's predicted trajectory at every step (MCAP, for debugging).
        #[arg(long)]
        log_plans: bool,
        /// Override a preset field of the model (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Internal: run only this seed (used by --jobs).
        #[arg(long, hide = true)]
        only_seed: Option<u64>,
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
        /// Model: arlin, darnn, darnn_det, dmdn:D, dmdn_det:D, darmdn:D, darmdn_det:D, pets, pets_det, gp, vae, realnvp.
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
    /// Cross-validate models on a trace (and score a test trace): metrics.parquet + futures.mcap.
    Eval {
        /// Comma-separated model names, e.g. darmdn:10,dmdn:10,arlin.
        #[arg(long, value_delimiter = ',', required = true)]
        models: Vec<String>,
        /// Training trace; its episodes are the cross-validation units.
        #[arg(long)]
        train: PathBuf,
        /// Optional test trace (same system), scored by every fold's model.
        #[arg(long)]
        test: Option<PathBuf>,
        /// Output folder: OUT/metrics.parquet and OUT/futures.mcap.
        #[arg(long)]
        out: PathBuf,
        /// Number of folds [default: one per episode of the training trace].
        #[arg(long)]
        folds: Option<usize>,
        /// Horizon L of R2(L) and KS(L).
        #[arg(long, default_value_t = 10)]
        horizon: usize,
        /// Start positions per scored split for R2(L)/KS(L).
        #[arg(long, default_value_t = 100)]
        starts: usize,
        /// Simulated futures per start (deterministic models use one).
        #[arg(long = "futures", default_value_t = 100)]
        futures_per_start: usize,
        /// Override a preset field of every model (repeatable), e.g. --set epochs=50.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Seed of folds' training, start positions and futures.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Rerun recordings (.rrd) of traces, futures and loop runs; open with `rerun FILE.rrd`.
    Render {
        #[command(subcommand)]
        what: RenderCommand,
    },
    /// Markdown reports aggregated with polars from the files of earlier stages.
    Report {
        #[command(subcommand)]
        what: ReportCommand,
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
    /// List the built-in systems with their specifications.
    Systems {
        /// Print each spec as one JSON line instead.
        #[arg(long)]
        json: bool,
    },
    /// Write the JSON Schemas of our MCAP messages for every built-in system into a folder.
    Schemas {
        #[arg(long, default_value = "schemas")]
        out: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
pub enum RenderCommand {
    /// The acrobot's two links over time with observables, action and reward as series
    /// (a real trace, or a futures/plans MCAP whose futures are drawn one after another).
    Trace {
        /// Trace (.mcap/.parquet) or futures file (.mcap).
        trace: PathBuf,
        /// Output recording.
        #[arg(long)]
        out: PathBuf,
        /// Draw at most this many episodes (or futures).
        #[arg(long)]
        episodes: Option<usize>,
    },
    /// The paper's simulated-futures figure: truth (past red, future black), the logged
    /// futures of each model (orange) and a histogram of their values at the horizon.
    Futures {
        /// The trace the futures were scored on.
        #[arg(long)]
        trace: PathBuf,
        /// Futures file written by `mbrl eval` (reports/NAME/futures.mcap).
        #[arg(long)]
        futures: Option<PathBuf>,
        /// Saved models that simulate (and log to OUT.futures.mcap) the futures of listed
        /// models that the futures file lacks.
        #[arg(long, value_delimiter = ',')]
        model_files: Vec<PathBuf>,
        /// Horizon of simulated futures.
        #[arg(long, default_value_t = 10)]
        horizon: usize,
        /// Comma-separated model names as in the eval.
        #[arg(long, value_delimiter = ',', required = true)]
        models: Vec<String>,
        /// Episode index of the start [default: the first start the eval logged].
        #[arg(long, requires = "start")]
        episode: Option<u32>,
        /// Step of the start within the episode.
        #[arg(long, requires = "episode")]
        start: Option<usize>,
        /// Futures per model to draw.
        #[arg(long, default_value_t = 100)]
        count: usize,
        /// Only futures scored on this split (valid, test, train).
        #[arg(long)]
        split: Option<String>,
        /// Output recording.
        #[arg(long)]
        out: PathBuf,
    },
    /// Per model and dimension: sorted model CDF at the truth against uniform quantiles (KS).
    Calibration {
        /// Report folder written by `mbrl eval` (holds calibration.parquet).
        report: PathBuf,
        /// Which scored split to plot.
        #[arg(long, default_value = "valid")]
        split: String,
        /// Output recording.
        #[arg(long)]
        out: PathBuf,
    },
    /// Mean reward per epoch per seed, the 5-epoch smoothed mean over seeds, MAR_opt/MAR_ran.
    Loop {
        /// Run folders (runs/NAME).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Output recording.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
pub enum DatasetCommand {
    /// One random episode, ARLin_σ on it, then random shooting with it: OUT_train / OUT_test.
    Linear {
        #[arg(long, value_parser = system_name)]
        system: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output base path: OUT_random, OUT_arlin, OUT_train, OUT_test.
        #[arg(long)]
        out: PathBuf,
        /// Steps of the random episode the linear model is trained on.
        #[arg(long, default_value_t = 200)]
        random_steps: usize,
        #[arg(long, default_value_t = 10)]
        train_episodes: u32,
        #[arg(long, default_value_t = 40)]
        test_episodes: u32,
        /// Steps per data-set episode.
        #[arg(long, default_value_t = 500)]
        steps: usize,
        /// The planner run with the linear model.
        #[arg(long, default_value = "rs:100")]
        planner: String,
    },
}

#[derive(Subcommand, Debug)]
pub enum ReportCommand {
    /// The paper's Table 3 from loop runs (prints it, saves OUT and the learning curves).
    Loop {
        /// Run folders (runs/NAME).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Where to save the Markdown [default: reports/loop.md]; curves go beside it.
        #[arg(long, default_value = "reports/loop.md")]
        out: PathBuf,
        /// MAR of the random policy [default: the reference traces' 0.11874…].
        #[arg(long)]
        mar_random: Option<f64>,
        /// MAR of the optimum (e.g. measured with `mbrl optimum`) [default: 2.08404…].
        #[arg(long)]
        mar_optimum: Option<f64>,
    },
    /// The paper's Table 4 from `mbrl eval` folders (prints it and saves FIRST/table.md).
    Static {
        /// Report folders (each holding metrics.parquet).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Which scored split to tabulate: valid (cross-validation), test or train.
        #[arg(long, default_value = "valid")]
        split: String,
        /// Where to save the Markdown [default: FIRST/table.md].
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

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

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Median seconds of one RS planning step (100 × 5 × 10) with DARMDN(10), against
    /// bench/plan_peer.py.
    Plan {
        /// Timed planning steps (both sides).
        #[arg(long, default_value_t = 20)]
        repeats: usize,
        #[command(flatten)]
        peer: PeerArgs,
    },
    /// Seconds per DARMDN(10) training epoch on the 4,500 training transitions of the
    /// reference linear data, against bench/train_peer.py.
    Train {
        /// Epochs to time (both sides).
        #[arg(long, default_value_t = 3)]
        epochs: usize,
        #[command(flatten)]
        peer: PeerArgs,
    },
}

/// A built-in system, or `gym:ENV_ID` (described by the bridge when the command runs, so that
/// its failures are reported as one line like every other error).
fn system_name(s: &str) -> Result<String, String> {
    if s.starts_with(system::gym::PREFIX) {
        return Ok(s.to_string());
    }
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
            model,
            episodes,
            steps,
            seed,
            out,
        } => {
            if episodes == 0 || steps == 0 {
                bail!("--episodes and --steps must be at least 1");
            }
            let system = system::by_name(&system)?;
            let (mcap, parquet) =
                planning::with_policy(system, &policy, model.as_deref(), |policy| {
                    rollout::record(rollout::RecordRequest {
                        system,
                        policy,
                        episodes,
                        steps,
                        seed,
                        out: &out,
                    })
                })?;
            println!("wrote {} and {}", mcap.display(), parquet.display());
        }
        Command::Dataset {
            what:
                DatasetCommand::Linear {
                    system,
                    seed,
                    out,
                    random_steps,
                    train_episodes,
                    test_episodes,
                    steps,
                    planner,
                },
        } => {
            let system = system::by_name(&system)?;
            let d = planning::recipes::linear_dataset(
                system,
                seed,
                &out,
                random_steps,
                train_episodes,
                test_episodes,
                steps,
                &planner,
            )?;
            println!(
                "wrote {}, {}, {} (.mcap/.parquet) and the ARLin model {}",
                d.random.display(),
                d.train.display(),
                d.test.display(),
                d.model.display()
            );
        }
        Command::Optimum {
            system,
            planner,
            episodes,
            steps,
            seed,
            out,
        } => {
            let system = system::by_name(&system)?;
            let o = planning::recipes::optimum(
                system,
                &planner,
                episodes,
                steps,
                seed,
                out.as_deref(),
            )?;
            println!(
                "{}",
                serde_json::json!({
                    "system": system.name(),
                    "planner": o.planner,
                    "episodes": o.episodes,
                    "steps": steps,
                    "mean_reward": o.mean_reward,
                    "ci90": o.ci90,
                    "mean_steps": o.mean_steps,
                })
            );
        }
        Command::Loop {
            system,
            model,
            planner,
            epochs,
            steps,
            seeds,
            out,
            resume,
            jobs,
            log_plans,
            overrides,
            only_seed,
        } => {
            let (run, config) = match resume {
                Some(run) => (run.clone(), crate::mbrl_loop::read_config(&run)?),
                None => {
                    let out = out.context("give --out runs/NAME (or --resume runs/NAME)")?;
                    let config = crate::mbrl_loop::LoopConfig {
                        system: system.context("--system is required for a new run")?,
                        model: model.context("--model is required for a new run")?,
                        overrides,
                        planner,
                        epochs,
                        steps,
                        seeds: crate::mbrl_loop::parse_seeds(&seeds)?,
                        log_plans,
                    };
                    crate::mbrl_loop::prepare(&out, &config)?;
                    (out, config)
                }
            };
            config
                .validate()
                .with_context(|| run.display().to_string())?;
            if let Some(seed) = only_seed {
                crate::mbrl_loop::run_seed(&run, &config, seed, &mut |_| {})?;
                return Ok(());
            }
            let rows = crate::mbrl_loop::run_all(&run, &config, jobs)?;
            let reference = crate::report::loop_report::reference_of(&config.system, None, None)?;
            let summary =
                crate::report::loop_report::summarize_rows(&rows, config.steps, reference)?;
            for s in summary {
                println!(
                    "seed {}: MAR {:.4}  RMAR {:.4}  MRCP(70) {}",
                    s.seed,
                    s.mar,
                    s.rmar,
                    s.mrcp.map_or("never".to_string(), |v| v.to_string())
                );
            }
            println!("wrote {}", run.join("epochs.parquet").display());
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
            let system = t.system()?.simulator().with_context(|| {
                format!(
                    "{}: {} has no simulator of ours to replay on",
                    path.display(),
                    t.meta.system
                )
            })?;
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
        Command::Eval {
            models,
            train,
            test,
            out,
            folds,
            horizon,
            starts,
            futures_per_start,
            overrides,
            seed,
        } => {
            let req = crate::metrics::eval::EvalRequest {
                models,
                overrides,
                train,
                test,
                out,
                folds,
                horizon,
                starts,
                futures_per_start,
                seed,
            };
            let bar = rollout::progress_bar(0, "epochs");
            let outcome = crate::metrics::eval::run(&req, &mut |event| {
                use crate::metrics::eval::EvalEvent;
                match event {
                    EvalEvent::ModelStarted { model, folds } => {
                        bar.set_position(0);
                        bar.set_message(format!("{model}: training {folds} folds"));
                    }
                    EvalEvent::Epoch { epoch, epochs, .. } => {
                        bar.set_length(epochs as u64);
                        bar.set_position(epoch as u64);
                    }
                    EvalEvent::FoldScored { model, fold } => {
                        bar.set_message(format!("{model}: scored fold {fold}"));
                    }
                }
            })?;
            bar.finish_and_clear();
            println!(
                "wrote {} ({} rows) and {}",
                outcome.metrics.display(),
                outcome.rows.len(),
                outcome.futures.display()
            );
        }
        Command::Render { what } => match what {
            RenderCommand::Trace {
                trace: path,
                out,
                episodes,
            } => {
                let rows = crate::render::render_trace(&path, &out, episodes)?;
                println!(
                    "wrote {} ({rows} steps); open it with: rerun {}",
                    out.display(),
                    out.display()
                );
            }
            RenderCommand::Futures {
                trace: path,
                futures,
                model_files,
                horizon,
                models,
                episode,
                start,
                count,
                split,
                out,
            } => {
                if futures.is_none() && model_files.is_empty() {
                    bail!("give --futures (logged by mbrl eval) and/or --model-files to simulate");
                }
                let n = crate::render::render_futures(&crate::render::FuturesRequest {
                    trace: &path,
                    futures: futures.as_deref(),
                    model_files: &model_files,
                    horizon,
                    models: &models,
                    at: episode.zip(start),
                    count,
                    split: split.as_deref(),
                    out: &out,
                })?;
                println!(
                    "wrote {} ({n} futures); open it with: rerun {}",
                    out.display(),
                    out.display()
                );
            }
            RenderCommand::Calibration { report, split, out } => {
                let n = crate::render::render_calibration(&report, &split, &out)?;
                println!(
                    "wrote {} ({n} plots); open it with: rerun {}",
                    out.display(),
                    out.display()
                );
            }
            RenderCommand::Loop { runs, out } => {
                let n = crate::render::render_loop(&runs, &out)?;
                println!(
                    "wrote {} ({n} runs); open it with: rerun {}",
                    out.display(),
                    out.display()
                );
            }
        },
        Command::Report { what } => {
            match what {
                ReportCommand::Loop {
                    runs,
                    out,
                    mar_random,
                    mar_optimum,
                } => {
                    let summary =
                        crate::report::loop_report::summarize(&runs, mar_random, mar_optimum)?;
                    let mut text = crate::report::loop_report::render(&summary);
                    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                        std::fs::create_dir_all(dir)?;
                    }
                    let svg = out.with_extension("curves.svg");
                    std::fs::write(&svg, crate::report::loop_report::curves_svg(&summary))
                        .with_context(|| format!("{}: cannot write", svg.display()))?;
                    let name = svg
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    text.push_str(&format!("\n![learning curves]({name})\n"));
                    std::fs::write(&out, &text)
                        .with_context(|| format!("{}: cannot write", out.display()))?;
                    let curves = out.with_extension("curves.parquet");
                    crate::report::loop_report::write_curves(&summary, &curves)?;
                    print!("{text}");
                    println!(
                        "
saved {} and {}",
                        out.display(),
                        curves.display()
                    );
                }
                ReportCommand::Static { dirs, split, out } => {
                    if !["train", "valid", "test"].contains(&split.as_str()) {
                        bail!("--split must be train, valid or test, got '{split}'");
                    }
                    let tables = crate::report::static_report::aggregate(&dirs, &split)?;
                    let mut text = crate::report::static_report::render(&tables, &split);
                    let figures = crate::report::static_report::figures(&dirs[0], &split)?;
                    text.push_str("\n## Figures\n\n");
                    if figures.is_empty() {
                        text.push_str("(no calibration.parquet or futures.mcap with its trace in this folder)\n");
                    }
                    for f in figures {
                        text.push_str(&format!("{f}\n\n"));
                    }
                    let out = out.unwrap_or_else(|| dirs[0].join("table.md"));
                    std::fs::write(&out, &text)
                        .with_context(|| format!("{}: cannot write", out.display()))?;
                    print!("{text}");
                    println!(
                        "
saved {}",
                        out.display()
                    );
                }
            }
        }
        Command::Bench { what } => match what {
            BenchCommand::Plan { repeats, peer } => {
                let python = peer.python.unwrap_or_else(crate::bench::default_python);
                let result = crate::bench::bench_plan(
                    &peer.csv,
                    repeats,
                    cli.threads,
                    &python,
                    &peer.peer_dir,
                )?;
                println!("{result}");
            }
            BenchCommand::Train { epochs, peer } => {
                let python = peer.python.unwrap_or_else(crate::bench::default_python);
                let result = crate::bench::bench_train(
                    &peer.csv,
                    epochs,
                    cli.threads,
                    &python,
                    &peer.peer_dir,
                )?;
                println!("{result}");
            }
        },
        Command::Systems { json } => {
            for system in system::BUILT_IN {
                if json {
                    println!("{}", system.spec().to_json());
                } else {
                    println!("{}\n", system.spec().describe());
                }
            }
        }
        Command::Schemas { out } => {
            std::fs::create_dir_all(&out)
                .with_context(|| format!("{}: cannot create", out.display()))?;
            let specs: Vec<_> = system::BUILT_IN.iter().map(|s| s.spec()).collect();
            for (name, text) in trace::schema::files(&specs) {
                let path = out.join(name);
                std::fs::write(&path, text)
                    .with_context(|| format!("{}: cannot write", path.display()))?;
                println!("wrote {}", path.display());
            }
        }
        Command::Info {
            trace: path,
            recover,
        } => {
            let t = trace::read_trace(&path, read_mode(recover))?;
            let system = t.system()?;
            println!("{}", path.display());
            print!(
                "{}",
                trace::summary::render(&t, &system.spec().observation_names())
            );
            println!(
                "spec          {}",
                system.spec().describe().replace('\n', "\n              ")
            );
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
    let unit = if spec.config.family == model::Family::Gp {
        "iterations"
    } else {
        "epochs"
    };
    let bar = rollout::progress_bar(spec.config.epochs as u64, unit);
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
    let mut models = model::fit_many(spec, std::slice::from_ref(data), &[seed], &mut report)?;
    bar.finish_and_clear();
    Ok(models.remove(0))
}
