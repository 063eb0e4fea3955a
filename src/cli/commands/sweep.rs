//! `mbrl sweep`: run a sweep file's tasks (or print them with a cost estimate), and
//! `mbrl sweep status`: where every task of a sweep folder stands.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};

use crate::sweep::{self, Sweep};

#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub(crate) struct SweepArgs {
    #[command(subcommand)]
    pub command: Option<SweepCommand>,
    /// The sweep file (`sweeps/NAME.toml`): systems × models × planners × seeds.
    #[arg(required = true)]
    pub file: Option<PathBuf>,
    /// The sweep folder (runs/NAME): one loop run folder per cell, and a copy of the file.
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Print the tasks and the estimated cost of what is left; run nothing, write nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Where the tasks run: `local`, a pool of processes on this machine.
    #[arg(long, value_enum, default_value_t = Backend::Local)]
    pub backend: Backend,
    /// Tasks run at once (local backend); each is one single-threaded `mbrl loop` process.
    #[arg(long, default_value_t = 1, value_parser = crate::cli::values::bounded::<usize>(1, 256))]
    pub jobs: usize,
    #[command(flatten)]
    pub slurm: SlurmArgs,
    #[command(flatten)]
    pub memory: crate::cli::values::MemoryBudget,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Backend {
    /// A pool of `--jobs` processes on this machine.
    Local,
    /// One Slurm job array (`sbatch --array`), one array task per (cell, seed).
    Slurm,
}

/// What `sbatch` gets (Slurm backend, and `sweep resubmit`).
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct SlurmArgs {
    /// sbatch --time (e.g. 04:00:00).
    #[arg(long)]
    pub time: Option<String>,
    /// sbatch --mem (e.g. 4G).
    #[arg(long)]
    pub mem: Option<String>,
    #[arg(long)]
    pub partition: Option<String>,
    #[arg(long)]
    pub account: Option<String>,
    /// sbatch --cpus-per-task; the task trains with that many `--workers` (threads of our own;
    /// libtorch keeps one intra-op thread, which measured faster on these small nets).
    #[arg(long, default_value_t = 1, value_parser = crate::cli::values::bounded::<usize>(1, 256))]
    pub cpus_per_task: usize,
    /// At most this many array tasks at once (`--array=…%P`).
    #[arg(long, value_parser = crate::cli::values::bounded::<usize>(1, 100000))]
    pub max_parallel: Option<usize>,
    /// Requeue a task that Slurm's warning signal stopped before its time limit (it resumes
    /// from its last complete epoch).
    #[arg(long)]
    pub requeue: bool,
    /// Seconds before the time limit that the warning signal (SIGTERM) comes.
    #[arg(long, default_value_t = 300)]
    pub signal_grace: u32,
    /// Any other sbatch argument, passed through (repeatable), e.g. --sbatch-arg=--qos=long.
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
}

impl SlurmArgs {
    fn options(&self, max_memory_gib: f64) -> sweep::slurm::SlurmOptions {
        sweep::slurm::SlurmOptions {
            time: self.time.clone(),
            mem: self.mem.clone(),
            partition: self.partition.clone(),
            account: self.account.clone(),
            cpus_per_task: self.cpus_per_task,
            max_parallel: self.max_parallel,
            requeue: self.requeue,
            signal_grace_s: self.signal_grace,
            extra: self.sbatch_args.clone(),
            device: crate::model::device::requested(),
            max_memory_gib: Some(max_memory_gib),
        }
    }
}

#[derive(clap::Subcommand, Debug)]
pub(crate) enum SweepCommand {
    /// One row per task: epochs done of planned, and whether it is done, running, stopped or
    /// not started.
    Status {
        /// A sweep folder made by `mbrl sweep`.
        out: PathBuf,
    },
    /// Submit again, as one Slurm array, exactly the tasks Slurm says failed, timed out or
    /// were cancelled and that are not done in their folders.
    Resubmit {
        /// A sweep folder submitted with `--backend slurm`.
        out: PathBuf,
        #[command(flatten)]
        slurm: SlurmArgs,
    },
}

pub(crate) fn run(a: SweepArgs) -> Result<ExitCode> {
    let budget = a.memory.bytes();
    match a.command {
        Some(SweepCommand::Status { out }) => {
            let sweep = Sweep::of_folder(&out, budget)?;
            print!("{}", sweep::status_table(&sweep, &out)?);
            return Ok(ExitCode::SUCCESS);
        }
        Some(SweepCommand::Resubmit { out, slurm }) => {
            let sweep = Sweep::of_folder(&out, budget)?;
            let again = sweep::slurm::to_resubmit(&sweep, &out)?;
            if again.is_empty() {
                println!("nothing to resubmit: no task failed, timed out or was cancelled");
                return Ok(ExitCode::SUCCESS);
            }
            let n = again.len();
            let s = sweep::slurm::submit(
                &sweep,
                &out,
                &slurm.options(a.memory.max_memory_gib),
                Some(again),
            )?
            .context("tasks to resubmit")?;
            println!(
                "resubmitted {n} tasks as job {} (array {:?})",
                s.job_id, s.indices
            );
            return Ok(ExitCode::SUCCESS);
        }
        None => {}
    }
    let file = a.file.context("give the sweep file")?;
    let out = a.out.context("give --out runs/NAME")?;
    let sweep = Sweep::read(&file, budget)?;
    if a.dry_run {
        print!("{}", dry_run(&sweep, &out)?);
        return Ok(ExitCode::SUCCESS);
    }
    match a.backend {
        Backend::Slurm => match sweep::slurm::submit(
            &sweep,
            &out,
            &a.slurm.options(a.memory.max_memory_gib),
            None,
        )? {
            Some(s) => println!(
                "submitted {} tasks as job array {} ({}); `mbrl sweep status {}` follows them",
                s.indices.len(),
                s.job_id,
                out.join("slurm/sweep.sbatch").display(),
                out.display()
            ),
            None => println!("every task is done"),
        },
        Backend::Local => {
            let outcome = sweep::run_local(
                &sweep,
                &out,
                a.jobs,
                &crate::mbrl_loop::pool::global_args(a.memory.max_memory_gib),
            )?;
            println!(
                "{} tasks completed, {} already done, {} failed",
                outcome.completed,
                outcome.skipped_done,
                outcome.failed.len()
            );
            for (cell, seed, why) in &outcome.failed {
                eprintln!("{cell} seed {seed}: {why}");
            }
            if !outcome.failed.is_empty() {
                bail!(
                    "{}: {} tasks failed (their logs are CELL/seed_S.log); run the sweep again to retry them",
                    out.display(),
                    outcome.failed.len()
                );
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn dry_run(sweep: &Sweep, out: &std::path::Path) -> Result<String> {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "| task | cell | seed | epochs done | estimated s | estimate from |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    let (mut total, mut unknown) = (0.0, 0);
    for (i, task) in sweep.tasks().iter().enumerate() {
        let p = sweep::progress(sweep, out, task)?;
        let e = sweep::estimate(sweep, out, task)?;
        match e.seconds {
            Some(x) => total += x,
            None => unknown += 1,
        }
        let _ = writeln!(
            s,
            "| {i} | {} | {} | {} of {} | {} | {} |",
            sweep.cells[task.cell].name,
            task.seed,
            p.epochs_done,
            sweep.cells[task.cell].run.config.epochs,
            e.seconds.map_or("?".into(), |x| format!("{x:.0}")),
            e.source
        );
    }
    let _ = writeln!(
        s,
        "\n{} tasks; estimated {:.2} core-hours for the tasks with a measurement{}",
        sweep.tasks().len(),
        total / 3600.0,
        if unknown > 0 {
            format!(", {unknown} tasks without one")
        } else {
            String::new()
        }
    );
    Ok(s)
}
