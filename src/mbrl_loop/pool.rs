//! The seed process pool: child `mbrl loop --resume DIR --only-seed S` processes, at most
//! `jobs` at once, each given the parent's global flags. `mbrl loop --jobs` and the local
//! sweep backend both run their seeds here, so that what a child is told (memory budget,
//! device, workers) cannot drift between them.

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

use anyhow::{Context, Result};

/// One seed to run: the run (or sweep cell) folder and the seed; the child's stderr goes to
/// `log` when given, else it is kept in memory for the failure's message.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SeedTask {
    pub dir: PathBuf,
    pub seed: u64,
    pub log: Option<PathBuf>,
}

/// What a failed seed does to the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum OnFailure {
    /// Stop every running seed (at its next safe point) and start no more: `mbrl loop`.
    StopAll,
    /// Let the others run on: a sweep reports every failed task at the end.
    Continue,
}

/// The flags every child gets from its parent: the same memory budget (GiB), device and
/// intra-op workers.
pub(crate) fn global_args(max_memory_gib: f64) -> Vec<String> {
    vec![
        format!("--max-memory={max_memory_gib}"),
        format!("--device={}", crate::model::device::requested()),
        format!("--workers={}", crate::model::workers::workers()),
    ]
}

struct Running {
    task: usize,
    child: Child,
    /// The child's stderr, read to the end by a thread of its own (tasks without a log).
    errors: Option<std::thread::JoinHandle<String>>,
}

/// The last line a failed child wrote, without its `error: ` prefix.
fn last_line(text: &str) -> String {
    let line = text.lines().last().unwrap_or("no message");
    line.strip_prefix("error: ").unwrap_or(line).to_string()
}

/// The binary the seeds run: this process's own executable. On Linux that is
/// `/proc/self/exe`, which names the running file even after a rebuild replaced or deleted
/// it on disk (`current_exe` would then name `mbrl (deleted)`, and a long run's later
/// seeds could not start); elsewhere the path it was started from.
fn own_binary() -> Result<std::path::PathBuf> {
    let proc_exe = std::path::Path::new("/proc/self/exe");
    if proc_exe.exists() {
        return Ok(proc_exe.to_path_buf());
    }
    std::env::current_exe().context("cannot find the mbrl binary to spawn seeds")
}

/// Runs `tasks` in order, `jobs` at a time, each child given `args` after its own. `done(i,
/// outcome)` hears task i end: Ok, or the last line of its stderr. A signal to this process
/// stops every child at its next safe point and returns the stop; with
/// [`OnFailure::StopAll`] the first failure does too, after `done` has heard it.
pub(crate) fn run(
    tasks: &[SeedTask],
    jobs: usize,
    args: &[String],
    on_failure: OnFailure,
    done: &mut dyn FnMut(usize, std::result::Result<(), String>),
) -> Result<()> {
    let exe = own_binary()?;
    let mut next = 0;
    let mut running: Vec<Running> = vec![];
    while next < tasks.len() || !running.is_empty() {
        while running.len() < jobs.max(1) && next < tasks.len() {
            let task = &tasks[next];
            let stderr =
                match &task.log {
                    Some(path) => Stdio::from(std::fs::File::create(path).with_context(|| {
                        format!("{}: cannot write the task's log", path.display())
                    })?),
                    None => Stdio::piped(),
                };
            let mut child = Command::new(&exe)
                // A group of its own: a terminal's Ctrl-C reaches this process only, which
                // forwards one SIGTERM per child (a second signal would end a seed at once).
                .process_group(0)
                .args(["loop", "--resume"])
                .arg(&task.dir)
                .args(["--only-seed", &task.seed.to_string()])
                .args(args)
                .stdout(Stdio::null())
                .stderr(stderr)
                .spawn()
                .context("cannot spawn a seed process")?;
            let errors = child.stderr.take().map(|mut pipe| {
                std::thread::spawn(move || {
                    let mut text = String::new();
                    let _ = std::io::Read::read_to_string(&mut pipe, &mut text);
                    text
                })
            });
            running.push(Running {
                task: next,
                child,
                errors,
            });
            next += 1;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
        let mut still = vec![];
        let mut failed = false;
        for mut r in running {
            match r.child.try_wait()? {
                None => still.push(r),
                Some(status) if status.success() => done(r.task, Ok(())),
                Some(_) => {
                    let text = match (r.errors.take(), &tasks[r.task].log) {
                        (Some(reader), _) => reader.join().unwrap_or_default(),
                        (None, Some(log)) => std::fs::read_to_string(log).unwrap_or_default(),
                        (None, None) => String::new(),
                    };
                    done(r.task, Err(last_line(&text)));
                    failed = true;
                }
            }
        }
        running = still;
        let stop = crate::interrupt::check().err();
        if stop.is_some() || (failed && on_failure == OnFailure::StopAll) {
            // Each child stops at its own safe point and keeps its complete epochs.
            stop_processes(&mut running.iter_mut().map(|r| &mut r.child).collect::<Vec<_>>());
            if let Some(stop) = stop {
                return Err(stop.into());
            }
            return Ok(());
        }
    }
    Ok(())
}

/// Sends SIGTERM to each child (a loop process stops at its next safe point, keeping every
/// complete epoch) and waits for all of them.
pub(crate) fn stop_processes(children: &mut [&mut Child]) {
    for child in children.iter() {
        if let Ok(pid) = i32::try_from(child.id()) {
            // SAFETY: kill(2) with a pid of our own child; no memory is involved.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
        }
    }
    for child in children.iter_mut() {
        let _ = child.wait();
    }
}
