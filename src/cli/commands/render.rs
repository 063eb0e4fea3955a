//! `mbrl render …`: Rerun recordings of traces, futures, calibration and loop runs.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Result};

use crate::cli::values::{bounded, SPLITS};
use crate::render;

#[derive(clap::Subcommand, Debug)]
pub(crate) enum RenderCommand {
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
        #[arg(long, default_value_t = 10, value_parser = bounded::<usize>(1, 1000))]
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
        #[arg(long, default_value_t = 100, value_parser = bounded::<usize>(1, 10000))]
        count: usize,
        /// Only futures scored on this split (valid, test, train).
        #[arg(long, value_parser = SPLITS)]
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
        #[arg(long, default_value = "valid", value_parser = SPLITS)]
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

fn wrote(out: &std::path::Path, what: String) -> ExitCode {
    println!(
        "wrote {} ({what}); open it with: rerun {}",
        out.display(),
        out.display()
    );
    ExitCode::SUCCESS
}

pub(crate) fn run(what: RenderCommand) -> Result<ExitCode> {
    Ok(match what {
        RenderCommand::Trace {
            trace,
            out,
            episodes,
        } => {
            let rows = render::render_trace(&trace, &out, episodes)?;
            wrote(&out, format!("{rows} steps"))
        }
        RenderCommand::Futures {
            trace,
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
            let n = render::render_futures(&render::FuturesRequest {
                trace: &trace,
                futures: futures.as_deref(),
                model_files: &model_files,
                horizon,
                models: &models,
                at: episode.zip(start),
                count,
                split: split.as_deref(),
                out: &out,
            })?;
            wrote(&out, format!("{n} futures"))
        }
        RenderCommand::Calibration { report, split, out } => {
            let n = render::render_calibration(&report, &split, &out)?;
            wrote(&out, format!("{n} plots"))
        }
        RenderCommand::Loop { runs, out } => {
            let n = render::render_loop(&runs, &out)?;
            wrote(&out, format!("{n} runs"))
        }
    })
}
