//! `mbrl report …`: the paper's tables as Markdown, printed and saved.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use crate::cli::values::SPLITS;
use crate::report::{loop_report, static_report};

#[derive(clap::Subcommand, Debug)]
pub(crate) enum ReportCommand {
    /// The paper's Table 3 from loop runs (prints it, saves OUT and the learning curves).
    Loop {
        /// Run folders (runs/NAME).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Where to save the Markdown [default: reports/loop.md]; curves go beside it.
        /// `-` prints the table only and saves nothing.
        #[arg(long, default_value = "reports/loop.md")]
        out: PathBuf,
        /// MAR of the random policy [default: the system's reference score].
        #[arg(long, allow_negative_numbers = true)]
        mar_random: Option<f64>,
        /// MAR of the optimum (e.g. measured with `mbrl optimum`) [default: the system's
        /// reference score].
        #[arg(long, allow_negative_numbers = true)]
        mar_optimum: Option<f64>,
    },
    /// Table 3 of a sweep folder: `report loop` over every cell that has epochs, the cells
    /// not started listed below it; works while the sweep runs.
    Sweep {
        /// A sweep folder made by `mbrl sweep` (runs/NAME).
        sweep: PathBuf,
        /// Where to save the Markdown [default: SWEEP/table3.md]; curves go beside it.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The paper's Table 4 from `mbrl eval` folders (prints it and saves FIRST/table.md).
    Static {
        /// Report folders (each holding metrics.parquet).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Which scored split to tabulate: valid (cross-validation), test or train
        /// [default: test where the tables hold a test split, else valid].
        #[arg(long, value_parser = SPLITS)]
        split: Option<String>,
        /// Where to save the Markdown [default: FIRST/table.md]. `-` prints the tables only
        /// and saves nothing (no figures either).
        #[arg(long)]
        out: Option<PathBuf>,
        /// A published-values file (`reports/paper_table4.toml`): its rows for our data sets
        /// and models are shown beside ours, with the metrics where ours falls short.
        #[arg(long)]
        paper: Option<PathBuf>,
    },
}

pub(crate) fn run(what: ReportCommand) -> Result<ExitCode> {
    match what {
        ReportCommand::Loop {
            runs,
            out,
            mar_random,
            mar_optimum,
        } => {
            let summary = loop_report::summarize(&runs, mar_random, mar_optimum)?;
            if out.as_os_str() == "-" {
                print!("{}", loop_report::render(&summary));
                return Ok(ExitCode::SUCCESS);
            }
            let (text, curves) = loop_report::write_report(&summary, &out)?;
            print!("{text}");
            println!("\nsaved {} and {}", out.display(), curves.display());
        }
        ReportCommand::Sweep { sweep, out } => {
            let out = out.unwrap_or_else(|| sweep.join("table3.md"));
            let report = crate::report::sweep_report::write(&sweep, &out)?;
            if let Some(curves) = report.curves {
                println!("saved {}", curves.display());
            }
            print!("{}", report.text);
            println!("\nsaved {}", out.display());
        }
        ReportCommand::Static {
            dirs,
            split,
            out,
            paper,
        } => {
            let published = paper
                .as_deref()
                .map(crate::report::published::read)
                .transpose()?;
            let split = match split {
                Some(s) => s,
                None => static_report::default_split(&dirs)?.to_string(),
            };
            if out.as_ref().is_some_and(|o| o.as_os_str() == "-") {
                let tables = static_report::aggregate(&dirs, &split)?;
                print!("{}", static_report::render(&tables, &split));
                if let Some(p) = &published {
                    print!("{}", crate::report::published::beside(&tables, p));
                }
                return Ok(ExitCode::SUCCESS);
            }
            let (text, out) = static_report::write_report(
                &dirs,
                &split,
                &|tables| {
                    published
                        .as_ref()
                        .map_or_else(String::new, |p| crate::report::published::beside(tables, p))
                },
                out.as_deref(),
            )?;
            print!("{text}");
            println!("\nsaved {}", out.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
