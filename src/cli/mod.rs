//! The `mbrl` command line, thin by design: clap turns raw flags into typed arguments
//! (systems, model names and planners are parsed here, at the edge), and each stage's
//! command lives in its own file under [`commands`] as `run(args) -> Result<ExitCode>`.

pub(crate) mod commands;
pub(crate) mod values;

use std::process::ExitCode;

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};

use commands::{bench, eval, logs, mbrl_loop, planning, render, report, sweep, traces, train};

#[derive(Parser, Debug)]
#[command(
    name = "mbrl",
    version,
    about = "Micro-data model-based RL around MCAP trace logs: record or import traces of a system (built-in, gymnasium, or your own log), train and score its models, plan with them, run the MBRL loop, and render it all in rerun"
)]
pub(crate) struct Cli {
    /// Threads for libtorch's intra-op pool. 1 is fastest for the small nets used here.
    #[arg(long, global = true, default_value_t = 1)]
    pub threads: i32,
    /// Threads of mbrl's own for CPU training: a step's nets (DARMDN's per-dimension nets,
    /// folds, members) are split between them. The numbers are the same bit for bit for any
    /// count; use 2 when one run has a 2-core machine to itself.
    #[arg(long, global = true, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub workers: u32,
    /// Where models train: cpu, cuda (falls back to the CPU with a message when libtorch sees
    /// no CUDA device) or auto. Prediction and planning stay on the CPU.
    #[arg(long, global = true, value_enum, default_value_t = crate::model::device::DeviceChoice::Cpu)]
    pub device: crate::model::device::DeviceChoice,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub(crate) enum Command {
    /// Run a policy on a real system and log the episodes to NAME.mcap and NAME.parquet.
    Record(traces::RecordArgs),
    /// Make a static data set with the paper's recipe.
    Dataset {
        #[command(subcommand)]
        what: planning::DatasetCommand,
    },
    /// Run a planner on the true dynamics: mean reward ± 90 % CI (the paper's Table 5).
    Optimum(planning::OptimumArgs),
    /// The MBRL loop: random epoch 1, then train-from-scratch + plan on the real system.
    Loop(mbrl_loop::LoopArgs),
    /// Run systems × models × planners × seeds of the loop from a sweep file (resumable).
    Sweep(sweep::SweepArgs),
    /// Convert a reference CSV (the paper authors' format) into a trace.
    Import(traces::ImportArgs),
    /// Map a user's own MCAP log through a log spec (TOML) into a trace of a logged system.
    ImportMcap(logs::ImportArgs),
    /// List an MCAP log's topics, schemas, encodings, counts, rates and field paths.
    InspectMcap(logs::InspectArgs),
    /// Write a trace back in the reference CSV format, losslessly.
    Export(traces::ExportArgs),
    /// Re-simulate the recorded actions with the real dynamics and report the deviations.
    Replay(traces::ReplayArgs),
    /// Train a system model on a trace and save it (NAME.safetensors + NAME.json sidecar).
    Train(train::TrainArgs),
    /// Cross-validate models on a trace (and score a test trace): metrics.parquet + futures.mcap.
    Eval(eval::EvalArgs),
    /// Rerun recordings (.rrd) of traces, futures and loop runs; open with `rerun FILE.rrd`.
    Render {
        #[command(subcommand)]
        what: render::RenderCommand,
    },
    /// Markdown reports aggregated with polars from the files of earlier stages.
    Report {
        #[command(subcommand)]
        what: report::ReportCommand,
    },
    /// Benchmarks, each timed side by side with a plain PyTorch peer (prints one JSON line).
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
    /// Print episodes, steps, per-observable ranges, rewards and metadata of a trace.
    Info(traces::InfoArgs),
    /// List the built-in systems with their specifications.
    Systems(traces::SystemsArgs),
    /// Write the JSON Schemas of our MCAP messages for every built-in system into a folder.
    Schemas(traces::SchemasArgs),
}

/// Parses `args` (the program name first) and runs them as the binary does: any error becomes
/// one line on stderr. Returns the process's exit status: 0, 1 for an error, 2 for a bad flag
/// value, `128 + signal` for a stop by a signal. Help and version requests print and exit.
pub fn entry<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    use clap::error::ErrorKind;
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        // A bad flag value reads as one line, like every other error: clap's first line
        // already names the flag, the value and why (the hint lines after it add nothing).
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::InvalidValue | ErrorKind::ValueValidation
            ) =>
        {
            let text = e.render().to_string();
            eprintln!(
                "{}",
                text.lines().next().unwrap_or("error: bad command line")
            );
            return 2;
        }
        Err(e) => e.exit(),
    };
    match run(cli) {
        Ok(code) if code == ExitCode::SUCCESS => 0,
        Ok(_) => 1,
        Err(e) if is_broken_pipe(&e) => 0,
        Err(e) => {
            // One line, even where a library's message spans several (toml's do).
            let line = format!("{e:#}").replace('\n', " ");
            eprintln!("error: {line}");
            match crate::interrupt::of(&e) {
                Some(stop) => stop.exit_status(),
                None => 1,
            }
        }
    }
}

/// An error whose cause is a closed standard output (written through a writer rather than
/// `println!`).
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Runs one parsed command line.
pub(crate) fn run(cli: Cli) -> Result<ExitCode> {
    if cli.threads < 1 {
        bail!("--threads must be at least 1");
    }
    tch::set_num_threads(cli.threads);
    crate::model::workers::set_workers(cli.workers as usize);
    if let Some(note) = crate::model::device::select(cli.device) {
        eprintln!("mbrl: {note}");
    }
    match cli.command {
        Command::Record(a) => traces::record(a),
        Command::Dataset { what } => planning::dataset(what),
        Command::Optimum(a) => planning::optimum(a),
        Command::Loop(a) => mbrl_loop::run(a),
        Command::Sweep(a) => sweep::run(a),
        Command::Import(a) => traces::import(a),
        Command::ImportMcap(a) => logs::import(a),
        Command::InspectMcap(a) => logs::inspect(a),
        Command::Export(a) => traces::export(a),
        Command::Replay(a) => traces::replay(a),
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Render { what } => render::run(what),
        Command::Report { what } => report::run(what),
        Command::Bench { what } => bench::run(what, cli.threads),
        Command::Info(a) => traces::info(a),
        Command::Systems(a) => traces::systems(a),
        Command::Schemas(a) => traces::schemas(a),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("mbrl").chain(args.iter().copied()))
    }

    fn err(args: &[&str]) -> String {
        parse(args).unwrap_err().to_string()
    }

    #[test]
    fn every_command_parses_its_flags_into_types() {
        let c = parse(&[
            "record",
            "--system",
            "acrobot",
            "--policy",
            "true-cem:50",
            "--episodes",
            "3",
            "--steps",
            "7",
            "--seed",
            "4",
            "--out",
            "t/x",
        ])
        .unwrap();
        let Command::Record(a) = c.command else {
            panic!()
        };
        assert_eq!((a.episodes, a.steps, a.seed), (3, 7, 4));
        assert_eq!(a.policy.to_string(), "true-cem:50");
        assert_eq!(a.system, "acrobot");

        let c = parse(&[
            "train",
            "--model",
            "darmdn_det:3",
            "--trace",
            "t.mcap",
            "--out",
            "m",
            "--set",
            "epochs=2",
        ])
        .unwrap();
        let Command::Train(a) = c.command else {
            panic!()
        };
        assert_eq!(a.model.to_string(), "darmdn_det:3");
        assert!(a.model.deterministic && a.model.components == Some(3));
        assert_eq!(a.overrides, ["epochs=2"]);

        let c = parse(&[
            "eval",
            "--models",
            "arlin,pets_det",
            "--train",
            "a.parquet",
            "--out",
            "r",
            "--futures",
            "5",
            "--folds",
            "2",
        ])
        .unwrap();
        let Command::Eval(a) = c.command else {
            panic!()
        };
        let names: Vec<String> = a.models.iter().map(ToString::to_string).collect();
        assert_eq!(names, ["arlin", "pets_det"]);
        assert_eq!(
            (a.futures_per_start, a.folds, a.horizon, a.starts),
            (5, Some(2), 10, 100)
        );

        let c = parse(&[
            "loop",
            "--system",
            "pendulum",
            "--model",
            "pets",
            "--planner",
            "cem:500",
            "--seeds",
            "1,4",
            "--out",
            "runs/x",
        ])
        .unwrap();
        let Command::Loop(a) = c.command else {
            panic!()
        };
        assert_eq!(a.planner.map(|p| p.to_string()).as_deref(), Some("cem:500"));
        assert_eq!(a.model.map(|m| m.to_string()).as_deref(), Some("pets"));
        assert_eq!(a.seeds.map(|s| s.0), Some(vec![1, 4]));

        let c = parse(&["optimum", "--planner", "cem:200", "--threads", "2"]).unwrap();
        assert_eq!(c.threads, 2);
        let Command::Optimum(a) = c.command else {
            panic!()
        };
        assert_eq!((a.system.as_str(), a.planner.sequences), ("acrobot", 200));

        for args in [
            &["import", "x.csv", "--system", "acrobot", "--out", "t/x"][..],
            &["export", "t.mcap", "--csv", "-"],
            &["replay", "t.mcap", "--each-step", "--tolerance", "1e-6"],
            &["info", "t.mcap", "--recover"],
            &["systems", "--json"],
            &["schemas"],
            &["dataset", "linear", "--system", "acrobot", "--out", "t/l"],
            &["render", "trace", "t.mcap", "--out", "x.rrd"],
            &[
                "render", "futures", "--trace", "t.mcap", "--models", "arlin", "--out", "x.rrd",
            ],
            &["render", "calibration", "r", "--out", "x.rrd"],
            &["render", "loop", "runs/a", "--out", "x.rrd"],
            &[
                "report",
                "loop",
                "runs/a",
                "--mar-random=-5",
                "--mar-optimum",
                "-0.5",
            ],
            &["report", "static", "r", "--split", "test"],
            &["bench", "plan", "--repeats", "3"],
            &["bench", "train", "--epochs", "1"],
        ] {
            parse(args).unwrap_or_else(|e| panic!("{args:?}: {e}"));
        }
    }

    #[test]
    fn bad_values_are_refused_at_the_edge() {
        assert!(
            err(&["train", "--model", "gpt", "--trace", "t", "--out", "m"])
                .contains("unknown model 'gpt'")
        );
        assert!(err(&["record", "--system", "acrobat", "--out", "x"]).contains("acrobat"));
        assert!(
            err(&["record", "--system", "acrobot", "--policy", "rs:0", "--out", "x"])
                .contains("positive integer")
        );
        assert!(err(&["loop", "--planner", "mpc:3", "--out", "x"]).contains("unknown planner"));
        assert!(err(&["loop", "--seeds", "3..1", "--out", "x"]).contains("--seeds"));
        assert!(
            err(&["eval", "--models", "darmdn:0", "--train", "t", "--out", "r"])
                .contains("positive integer")
        );
        assert!(err(&[
            "render",
            "futures",
            "--trace",
            "t",
            "--models",
            "a",
            "--out",
            "x",
            "--episode",
            "1"
        ])
        .contains("--start"));
        assert!(err(&["report", "static", "r", "--split", "tset"]).contains("tset"));
    }
}
