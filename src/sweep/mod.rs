//! Sweeps: systems × models × planners × seeds of the MBRL loop, defined in one TOML file.
//!
//! Every (system, model, planner) combination is a *cell*, an ordinary loop run folder
//! `OUT/<cell>/` with its `run.json`; every (cell, seed) is a *task*, one
//! `mbrl loop --resume OUT/<cell> --only-seed S`. The loop already makes a task idempotent
//! (a finished seed does nothing, an unfinished one resumes from its last complete epoch),
//! so a sweep is safe to run again at any time: this module only enumerates tasks, reads
//! their state from the run folders, estimates their cost and runs them in a local process
//! pool. The sweep file is copied into `OUT/sweep.toml`, so a sweep folder describes itself.

pub(crate) mod slurm;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use crate::mbrl_loop::{self, LoopConfig, LoopRun};
use crate::model::{ClipObservations, WrapAngles};

/// The sweep file as written (`sweeps/NAME.toml`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// System names, as `mbrl loop --system` takes them; at least one.
    pub systems: Vec<String>,
    /// Model names, as `mbrl loop --model` takes them (`darmdn:10`); at least one.
    pub models: Vec<String>,
    /// Planner names, as `mbrl loop --planner` takes them (`rs:100`); at least one.
    pub planners: Vec<String>,
    /// The seeds every cell runs, each a task of its own; at least one, none twice.
    pub seeds: Vec<u64>,
    /// Loop epochs per seed (`mbrl loop --epochs`); epoch 1 runs the random policy.
    pub epochs: usize,
    /// Steps per epoch's episode (`mbrl loop --steps`).
    pub steps: usize,
    /// `mbrl loop --warm-start EPOCHS` for every cell.
    #[serde(default)]
    pub warm_start: Option<usize>,
    /// `mbrl loop --warm-start-lr LR` for every cell.
    #[serde(default)]
    pub warm_start_lr: Option<f64>,
    /// `mbrl loop --warm-start-from EPOCH` for every cell.
    #[serde(default)]
    pub warm_start_from: Option<usize>,
    /// `mbrl loop --clip-observations on|off` for every cell.
    #[serde(default)]
    pub clip_observations: ClipObservations,
    /// `mbrl loop --fit-attempts N` for every cell.
    #[serde(default = "crate::metrics::health::default_attempts")]
    pub fit_attempts: usize,
    /// `mbrl loop --keep-unhealthy` for every cell.
    #[serde(default)]
    pub keep_unhealthy: bool,
    /// `--set` overrides per model, keyed by the model's name as listed in `models`.
    #[serde(default)]
    pub set: BTreeMap<String, toml::Table>,
    /// Published values to show beside the sweep's, `[paper.SYSTEM."MODEL"]`.
    #[serde(default)]
    pub paper: BTreeMap<String, BTreeMap<String, PaperValues>>,
}

/// A publication's RMAR and MRCP(70) for one (system, model), shown by `report sweep` beside
/// the sweep's; each value is optional, since papers do not always give every one.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PaperValues {
    /// The paper's RMAR, as a fraction (0.963, not 963 × 1e-3).
    pub rmar: Option<f64>,
    /// Half-width of the paper's 90 % CI of RMAR.
    pub rmar_ci: Option<f64>,
    /// In system steps.
    pub mrcp: Option<f64>,
    /// Half-width of the paper's 90 % CI of MRCP(70), in system steps.
    pub mrcp_ci: Option<f64>,
    /// Where the values come from (paper, table, version).
    pub source: String,
}

impl SweepFile {
    /// The published values for a cell's (system, model), if the file gives any.
    pub fn paper_values(&self, system: &str, model: &str) -> Option<&PaperValues> {
        self.paper.get(system)?.get(model)
    }
}

/// One (system, model, planner) combination: a loop run folder of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// The folder name under the sweep's output folder.
    pub name: String,
    /// The cell's loop run, its names resolved.
    pub run: LoopRun,
}

/// One (cell, seed): one `mbrl loop --only-seed`.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Index of the task's cell in [`Sweep::cells`].
    pub cell: usize,
    /// The loop seed the task runs.
    pub seed: u64,
}

/// A checked sweep: its cells and tasks.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// The parsed sweep file.
    pub file: SweepFile,
    /// The file's text, kept as `OUT/sweep.toml`.
    pub text: String,
    /// Every (system, model, planner) combination, systems outermost, planners innermost.
    pub cells: Vec<Cell>,
}

/// The file name a sweep's output folder keeps its definition under.
pub const SWEEP_FILE: &str = "sweep.toml";

/// A name usable as a folder: `acrobot_sincos__darmdn_det-1__rs-100`.
fn cell_name(system: &str, model: &str, planner: &str) -> String {
    let clean = |s: &str| {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '.' {
                    c
                } else {
                    '-'
                }
            })
            .collect::<String>()
    };
    format!("{}__{}__{}", clean(system), clean(model), clean(planner))
}

/// A TOML value as a `--set KEY=VALUE` value.
fn override_value(key: &str, v: &toml::Value) -> Result<String> {
    Ok(match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => f.to_string(),
        toml::Value::Boolean(b) => b.to_string(),
        other => bail!(
            "set.{key}: a value must be a string, number or boolean, not {}",
            other.type_str()
        ),
    })
}

impl Sweep {
    /// Reads and checks a sweep file; every error names the file.
    pub fn read(path: &Path, max_memory_bytes: u64) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read the sweep file", path.display()))?;
        Self::parse(&text, max_memory_bytes).with_context(|| path.display().to_string())
    }

    /// Checks a sweep's text completely: every cell is a loop run that `mbrl loop` would
    /// accept, so nothing fails at submission that could have failed here.
    pub fn parse(text: &str, max_memory_bytes: u64) -> Result<Self> {
        let file: SweepFile = toml::from_str(text).context("not a valid sweep file")?;
        for (what, empty) in [
            ("systems", file.systems.is_empty()),
            ("models", file.models.is_empty()),
            ("planners", file.planners.is_empty()),
            ("seeds", file.seeds.is_empty()),
        ] {
            if empty {
                bail!("'{what}' is empty: a sweep needs at least one of each");
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(s) = file.seeds.iter().find(|s| !seen.insert(**s)) {
            bail!("seed {s} is listed twice");
        }
        if let Some(model) = file.set.keys().find(|m| !file.models.contains(m)) {
            bail!(
                "[set.\"{model}\"] names a model that 'models' does not list ({})",
                file.models.join(", ")
            );
        }
        for (system, models) in &file.paper {
            if !file.systems.contains(system) {
                bail!("[paper.{system}] names a system that 'systems' does not list");
            }
            for (model, v) in models {
                if !file.models.contains(model) {
                    bail!("[paper.{system}.\"{model}\"] names a model that 'models' does not list");
                }
                let values = [v.rmar, v.rmar_ci, v.mrcp, v.mrcp_ci];
                if values.iter().all(Option::is_none) {
                    bail!("[paper.{system}.\"{model}\"] gives no value (rmar, rmar_ci, mrcp, mrcp_ci)");
                }
                if values.iter().flatten().any(|x| !x.is_finite()) {
                    bail!("[paper.{system}.\"{model}\"]: values must be finite numbers");
                }
            }
        }
        let mut cells = Vec::new();
        for system in &file.systems {
            for model in &file.models {
                let overrides = match file.set.get(model) {
                    Some(table) => table
                        .iter()
                        .map(|(k, v)| Ok(format!("{k}={}", override_value(k, v)?)))
                        .collect::<Result<Vec<_>>>()?,
                    None => vec![],
                };
                for planner in &file.planners {
                    let config = LoopConfig {
                        system: system.clone(),
                        model: model.clone(),
                        overrides: overrides.clone(),
                        planner: planner.clone(),
                        epochs: file.epochs,
                        steps: file.steps,
                        seeds: file.seeds.clone(),
                        log_plans: false,
                        wrap_angles: WrapAngles::Auto,
                        clip_observations: file.clip_observations,
                        warm_start: file.warm_start,
                        warm_start_lr: file.warm_start_lr,
                        warm_start_from: file.warm_start_from,
                        fit_attempts: file.fit_attempts,
                        keep_unhealthy: file.keep_unhealthy,
                    };
                    // Each cell's names are resolved here, once; the tasks run the result.
                    let mut run = config
                        .resolve()
                        .with_context(|| format!("{system} / {model} / {planner}"))?;
                    // run.json holds the planner's canonical text (`rs:100,horizon=10`).
                    run.config.planner = run.planner.to_string();
                    let system_spec = run.system.spec();
                    crate::model::check_system_support(run.model.config.family(), run.system)?;
                    crate::model::check_fit_memory(
                        &run.model,
                        (file.epochs.max(2) - 1) * file.steps,
                        system_spec.observation_dim() + system_spec.action_dim(),
                        system_spec.observation_dim(),
                        1,
                        max_memory_bytes,
                    )?;
                    cells.push(Cell {
                        name: cell_name(system, model, planner),
                        run,
                    });
                }
            }
        }
        let mut names = std::collections::BTreeSet::new();
        if let Some(c) = cells.iter().find(|c| !names.insert(c.name.clone())) {
            bail!("two cells share the folder name '{}'", c.name);
        }
        Ok(Sweep {
            file,
            text: text.to_string(),
            cells,
        })
    }

    /// Every task, cell by cell, seed by seed (the order of array indices).
    pub fn tasks(&self) -> Vec<Task> {
        (0..self.cells.len())
            .flat_map(|cell| self.file.seeds.iter().map(move |&seed| Task { cell, seed }))
            .collect()
    }

    /// The run folder of `task`'s cell under the sweep's output folder `out`.
    pub fn cell_dir(&self, out: &Path, task: &Task) -> PathBuf {
        out.join(&self.cells[task.cell].name)
    }

    /// Creates the output folder with a copy of the sweep file and every cell's run folder,
    /// or checks that an existing one holds this very sweep.
    pub fn prepare(&self, out: &Path) -> Result<()> {
        let kept = out.join(SWEEP_FILE);
        if kept.exists() {
            let existing: SweepFile = toml::from_str(
                &std::fs::read_to_string(&kept)
                    .with_context(|| format!("{}: cannot read", kept.display()))?,
            )
            .with_context(|| format!("{}: not a valid sweep file", kept.display()))?;
            if existing != self.file {
                bail!(
                    "{}: holds another sweep; give another --out (or run that sweep with `mbrl sweep {}`)",
                    out.display(),
                    kept.display()
                );
            }
        } else {
            std::fs::create_dir_all(out)
                .with_context(|| format!("{}: cannot create", out.display()))?;
            crate::output::write_bytes(&kept, self.text.as_bytes())?;
        }
        for cell in &self.cells {
            mbrl_loop::prepare(&out.join(&cell.name), &cell.run)?;
        }
        Ok(())
    }

    /// Reads the sweep a prepared output folder holds.
    pub fn of_folder(out: &Path, max_memory_bytes: u64) -> Result<Self> {
        let kept = out.join(SWEEP_FILE);
        if !kept.exists() {
            bail!("{}: not a sweep folder (no {SWEEP_FILE})", out.display());
        }
        Sweep::read(&kept, max_memory_bytes)
    }
}

/// Where a task stands, read from its seed folder alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskState {
    /// No epoch done and no process holds the seed.
    NotStarted,
    /// Some epochs done; no process holds the seed.
    Stopped,
    /// A live process holds the seed's lock.
    Running {
        /// The process id of the lock's holder.
        pid: u32,
    },
    /// Every planned epoch is done.
    Done,
}

impl TaskState {
    /// The state in words for the status table (`running (pid 123)`).
    pub fn label(self) -> String {
        match self {
            TaskState::NotStarted => "not started".into(),
            TaskState::Stopped => "stopped".into(),
            TaskState::Running { pid } => format!("running (pid {pid})"),
            TaskState::Done => "done".into(),
        }
    }
}

/// A task's progress: complete epochs and state.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskProgress {
    /// Epochs complete in the seed's `epochs.parquet`.
    pub epochs_done: usize,
    /// Where the task stands.
    pub state: TaskState,
    /// Per complete epoch (≥ 2): (transitions trained on, training seconds, planning seconds
    /// estimated as p50 × steps). Where the epoch logged its CPU time, the two are that CPU
    /// time split in the wall-clock ratio, so that other jobs and pauses do not inflate them.
    pub timings: Vec<(usize, f64, f64)>,
    /// Whether every timing above is CPU time.
    pub cpu_timed: bool,
}

/// Reads a task's progress from its seed folder.
pub fn progress(sweep: &Sweep, out: &Path, task: &Task) -> Result<TaskProgress> {
    let cell = &sweep.cells[task.cell];
    let dir = mbrl_loop::seed_dir(&out.join(&cell.name), task.seed);
    let rows = mbrl_loop::read_epoch_rows(&dir.join("epochs.parquet"))?;
    let epochs_done = rows.len();
    let state = match mbrl_loop::running_pid(&dir) {
        Some(pid) => TaskState::Running { pid },
        None if epochs_done >= cell.run.config.epochs => TaskState::Done,
        None if epochs_done == 0 => TaskState::NotStarted,
        None => TaskState::Stopped,
    };
    let steps = cell.run.config.steps as f64;
    let mut cpu_timed = true;
    let timings: Vec<(usize, f64, f64)> = rows
        .iter()
        .filter_map(|r| {
            let (train, plan) = (r.train_s?, r.plan_p50_s? * steps);
            let trained_on = r.steps_so_far.saturating_sub(cell.run.config.steps);
            match r.cpu_s {
                Some(cpu) if train + plan > 0.0 => {
                    let share = train / (train + plan);
                    Some((trained_on, cpu * share, cpu * (1.0 - share)))
                }
                _ => {
                    cpu_timed = false;
                    Some((trained_on, train, plan))
                }
            }
        })
        .collect();
    Ok(TaskProgress {
        epochs_done,
        state,
        cpu_timed: cpu_timed && !timings.is_empty(),
        timings,
    })
}

/// A cost estimate of a task's remaining epochs and what it rests on.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Estimated seconds of the remaining epochs (0 when done); None before any epoch of
    /// the cell has been measured.
    pub seconds: Option<f64>,
    /// What the estimate rests on, in words (whose measured epochs, CPU or wall-clock time).
    pub source: String,
}

/// Training time is taken as proportional to the transitions trained on (a least-squares
/// slope through the origin over the measured epochs) and planning time per epoch as the
/// measured mean; both from the task's own epochs, else from the other seeds of its cell.
pub fn estimate(sweep: &Sweep, out: &Path, task: &Task) -> Result<Estimate> {
    let cell = &sweep.cells[task.cell];
    let own = progress(sweep, out, task)?;
    let remaining: Vec<usize> = (own.epochs_done + 1..=cell.run.config.epochs).collect();
    if remaining.is_empty() {
        return Ok(Estimate {
            seconds: Some(0.0),
            source: "done".into(),
        });
    }
    let clock = |cpu: bool| if cpu { "CPU time" } else { "wall-clock time" };
    let (timings, source) = if !own.timings.is_empty() {
        (
            own.timings,
            format!(
                "this task's {} measured epochs ({})",
                own.epochs_done,
                clock(own.cpu_timed)
            ),
        )
    } else {
        let (mut others, mut cpu) = (vec![], true);
        for seed in &sweep.file.seeds {
            let t = Task {
                cell: task.cell,
                seed: *seed,
            };
            let p = progress(sweep, out, &t)?;
            cpu &= p.cpu_timed || p.timings.is_empty();
            others.extend(p.timings);
        }
        let n = others.len();
        (
            others,
            format!(
                "{n} measured epochs of this cell's other seeds ({})",
                clock(cpu)
            ),
        )
    };
    if timings.is_empty() {
        return Ok(Estimate {
            seconds: None,
            source: "no measured epoch of this cell yet (run one task first)".into(),
        });
    }
    let (sxy, sxx) = timings.iter().fold((0.0, 0.0), |(sxy, sxx), &(n, t, _)| {
        (sxy + n as f64 * t, sxx + (n as f64).powi(2))
    });
    let per_transition = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let plan = timings.iter().map(|t| t.2).sum::<f64>() / timings.len() as f64;
    let steps = cell.run.config.steps;
    let seconds = remaining
        .iter()
        .map(|&e| {
            if e == 1 {
                // The random epoch: a few seconds of simulation at most.
                0.0
            } else {
                per_transition * ((e - 1) * steps) as f64 + plan
            }
        })
        .sum();
    Ok(Estimate {
        seconds: Some(seconds),
        source,
    })
}

/// What one local run of a sweep did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct LocalOutcome {
    /// Tasks already done before the run, not started again.
    pub skipped_done: usize,
    /// Tasks run to completion by this run.
    pub completed: usize,
    /// (cell, seed, last error line) of every task that failed.
    pub failed: Vec<(String, u64, String)>,
}

/// Runs every unfinished task in the seed pool (`mbrl_loop::pool`), `jobs` child processes
/// (`mbrl loop --resume CELL --only-seed S`) at a time, each given `child_args` (the sweep's
/// own memory budget, device and workers: `pool::global_args`) and its stderr kept in
/// `CELL/seed_S.log`. A failed task does not stop the others; a signal stops every child at
/// its next safe point.
pub fn run_local(
    sweep: &Sweep,
    out: &Path,
    jobs: usize,
    child_args: &[String],
) -> Result<LocalOutcome> {
    sweep.prepare(out)?;
    let mut outcome = LocalOutcome::default();
    let mut pending = vec![];
    for task in sweep.tasks() {
        if progress(sweep, out, &task)?.state == TaskState::Done {
            outcome.skipped_done += 1;
        } else {
            pending.push(task);
        }
    }
    let seeds: Vec<mbrl_loop::pool::SeedTask> = pending
        .iter()
        .map(|task| {
            let dir = sweep.cell_dir(out, task);
            mbrl_loop::pool::SeedTask {
                log: Some(dir.join(format!("seed_{}.log", task.seed))),
                dir,
                seed: task.seed,
            }
        })
        .collect();
    let mut bar = crate::progress::Progress::new(
        pending.len() as u64,
        "tasks",
        &format!("mbrl sweep {}", out.display()),
        crate::progress::Pace::Even,
    );
    mbrl_loop::pool::run(
        &seeds,
        jobs,
        child_args,
        mbrl_loop::pool::OnFailure::Continue,
        &mut |i, result| {
            let task = format!(
                "{} seed {}",
                sweep.cells[pending[i].cell].name, pending[i].seed
            );
            match result {
                Ok(()) => {
                    outcome.completed += 1;
                    bar.set_message(format!("{task} done"));
                }
                Err(why) => {
                    bar.set_message(format!("{task} failed"));
                    outcome.failed.push((
                        sweep.cells[pending[i].cell].name.clone(),
                        pending[i].seed,
                        why,
                    ))
                }
            }
            bar.inc();
        },
    )?;
    bar.finish();
    Ok(outcome)
}

/// One row per task: its array index, cell, seed, epochs done of planned, state in its
/// folder, and, for a sweep submitted to Slurm, the array task and Slurm's state of it.
pub fn status_table(sweep: &Sweep, out: &Path) -> Result<String> {
    use std::fmt::Write;
    let slurm = slurm::task_slurm_states(out)?;
    let mut s = String::new();
    if slurm.is_empty() {
        let _ = writeln!(s, "| task | cell | seed | epochs | state |");
        let _ = writeln!(s, "|---|---|---|---|---|");
    } else {
        let _ = writeln!(
            s,
            "| task | cell | seed | epochs | state | slurm job | slurm state |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    }
    for (i, task) in sweep.tasks().iter().enumerate() {
        let p = progress(sweep, out, task)?;
        let cell = &sweep.cells[task.cell];
        let _ = write!(
            s,
            "| {i} | {} | {} | {} of {} | {} |",
            cell.name,
            task.seed,
            p.epochs_done,
            cell.run.config.epochs,
            p.state.label()
        );
        if !slurm.is_empty() {
            match slurm.get(&i) {
                Some((job, state)) => {
                    let _ = write!(s, " {job} | {state} |");
                }
                None => {
                    let _ = write!(s, " – | never submitted |");
                }
            }
        }
        s.push('\n');
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GIB: u64 = 1 << 30;

    const FILE: &str = r#"
systems = ["acrobot_sincos", "acrobot"]
models = ["darmdn_det:1", "pets_det"]
planners = ["rs:100"]
seeds = [0, 1, 2]
epochs = 100
steps = 200
[set."darmdn_det:1"]
epochs = 300
lr = 1e-3
"#;

    #[test]
    fn cells_are_the_product_and_tasks_the_cells_times_the_seeds() {
        let sweep = Sweep::parse(FILE, GIB).unwrap();
        let names: Vec<&str> = sweep.cells.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "acrobot_sincos__darmdn_det-1__rs-100",
                "acrobot_sincos__pets_det__rs-100",
                "acrobot__darmdn_det-1__rs-100",
                "acrobot__pets_det__rs-100"
            ]
        );
        assert_eq!(
            sweep.cells[0].run.config.overrides,
            ["epochs=300", "lr=0.001"]
        );
        assert!(sweep.cells[1].run.config.overrides.is_empty());
        let tasks = sweep.tasks();
        assert_eq!(tasks.len(), 12);
        assert_eq!(tasks[4], Task { cell: 1, seed: 1 });
        // The Slurm script maps array index i to the same task.
        let script = slurm::batch_script(
            &sweep,
            Path::new("/runs/s"),
            Path::new("/bin/mbrl"),
            &slurm::SlurmOptions {
                cpus_per_task: 1,
                ..Default::default()
            },
        );
        let listed: Vec<&str> = script
            .lines()
            .skip_while(|l| *l != "TASKS=(")
            .skip(1)
            .take_while(|l| *l != ")")
            .collect();
        assert_eq!(listed.len(), 12);
        assert_eq!(listed[4].trim(), "\"acrobot_sincos__pets_det__rs-100 1\"");
        // The sweep's memory budget reaches every task, as the local pool forwards it.
        let budgeted = slurm::batch_script(
            &sweep,
            Path::new("/runs/s"),
            Path::new("/bin/mbrl"),
            &slurm::SlurmOptions {
                cpus_per_task: 1,
                max_memory_gib: Some(12.5),
                ..Default::default()
            },
        );
        let srun = |script: &str| {
            script
                .lines()
                .find(|l| l.starts_with("srun "))
                .unwrap()
                .to_string()
        };
        assert!(srun(&budgeted).ends_with("--only-seed \"$SEED\" --max-memory 12.5"));
        assert!(srun(&script).ends_with("--only-seed \"$SEED\""));
        assert!(
            crate::mbrl_loop::pool::global_args(12.5).contains(&"--max-memory=12.5".to_string())
        );
    }

    #[test]
    fn a_bad_sweep_is_refused_with_the_reason() {
        let bad = |from: &str, to: &str, why: &str| {
            let text = FILE.replace(from, to);
            let e = format!("{:#}", Sweep::parse(&text, GIB).unwrap_err());
            assert!(e.contains(why), "{to}: {e}");
        };
        bad(
            "\"pets_det\"]",
            "\"pets_det\", \"warp\"]",
            "unknown model 'warp'",
        );
        bad("seeds = [0, 1, 2]", "seeds = []", "'seeds' is empty");
        bad(
            "seeds = [0, 1, 2]",
            "seeds = [0, 0]",
            "seed 0 is listed twice",
        );
        bad(
            "[set.\"darmdn_det:1\"]",
            "[set.\"darmdn:1\"]",
            "names a model that 'models' does not list",
        );
        bad("epochs = 300", "epochs = 0", "epochs");
        bad("rs:100", "true-rs:100", "plans with its learned model");
        bad(
            "steps = 200",
            "steps = 200\ncolour = 1",
            "unknown field `colour`",
        );
        bad(
            "steps = 200",
            "steps = 200\nclip_observations = \"maybe\"",
            "unknown variant `maybe`",
        );
        // The key reaches every cell's loop configuration (and so its run.json).
        let clipped = Sweep::parse(
            &FILE.replace("steps = 200", "steps = 200\nclip_observations = \"on\""),
            GIB,
        )
        .unwrap();
        assert!(clipped
            .cells
            .iter()
            .all(|c| c.run.config.clip_observations == ClipObservations::On));
        let plain = Sweep::parse(FILE, GIB).unwrap();
        assert!(plain
            .cells
            .iter()
            .all(|c| c.run.config.clip_observations.is_off()));
        let paper = |table: &str| format!("{FILE}{table}");
        let refused = |text: String, why: &str| {
            let e = format!("{:#}", Sweep::parse(&text, GIB).unwrap_err());
            assert!(e.contains(why), "{text}: {e}");
        };
        refused(
            paper("[paper.acrobot.\"darmdn:10\"]\nrmar = 0.9\nsource = \"x\"\n"),
            "names a model that 'models' does not list",
        );
        refused(
            paper("[paper.pendulum.pets_det]\nrmar = 0.9\nsource = \"x\"\n"),
            "names a system that 'systems' does not list",
        );
        refused(
            paper("[paper.acrobot.pets_det]\nsource = \"x\"\n"),
            "gives no value",
        );
        refused(
            paper("[paper.acrobot.pets_det]\nrmar = 0.9\n"),
            "missing field `source`",
        );
        let ok = Sweep::parse(
            &paper("[paper.acrobot.pets_det]\nmrcp = 1500\nsource = \"x\"\n"),
            GIB,
        )
        .unwrap();
        let v = ok.file.paper_values("acrobot", "pets_det").unwrap();
        assert_eq!((v.rmar, v.mrcp), (None, Some(1500.0)));
        assert!(ok.file.paper_values("acrobot_sincos", "pets_det").is_none());
    }
}
