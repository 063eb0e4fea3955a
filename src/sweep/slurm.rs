//! The Slurm backend: a sweep's tasks as one job array. The array index is the task's index
//! in [`Sweep::tasks`], the batch script maps it to a cell and seed and runs that task's
//! `mbrl loop --resume CELL --only-seed S`. Every submission is recorded in
//! `OUT/slurm/submissions.json`, which is how `sweep status` finds the jobs to ask Slurm
//! about (`squeue`, `scontrol show job`, and `sacct` where the cluster keeps accounting)
//! and how `sweep resubmit` knows which array tasks failed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::{progress, Sweep, TaskState};

/// What `sbatch` is given beyond the array.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct SlurmOptions {
    pub time: Option<String>,
    pub mem: Option<String>,
    pub partition: Option<String>,
    pub account: Option<String>,
    pub cpus_per_task: usize,
    /// `%P`: at most this many array tasks at once.
    pub max_parallel: Option<usize>,
    /// Requeue a task stopped by Slurm's warning signal (time limit, preemption).
    pub requeue: bool,
    /// Seconds before the time limit that Slurm sends SIGTERM (with `requeue`).
    pub signal_grace_s: u32,
    pub extra: Vec<String>,
    /// The tasks' `--device` (a GPU partition also needs `--sbatch-arg=--gres=gpu:1`).
    pub device: crate::model::device::DeviceChoice,
    /// The tasks' `--max-memory` in GiB, the sweep's own (None: the loop's default).
    pub max_memory_gib: Option<f64>,
}

/// One `sbatch` of the sweep's script.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Submission {
    pub job_id: String,
    pub indices: Vec<usize>,
}

fn slurm_dir(out: &Path) -> PathBuf {
    out.join("slurm")
}

fn submissions_path(out: &Path) -> PathBuf {
    slurm_dir(out).join("submissions.json")
}

pub(crate) fn read_submissions(out: &Path) -> Result<Vec<Submission>> {
    let p = submissions_path(out);
    if !p.exists() {
        return Ok(vec![]);
    }
    let text =
        std::fs::read_to_string(&p).with_context(|| format!("{}: cannot read", p.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a submissions record", p.display()))
}

fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The batch script: index → (cell, seed), a writability check of the run folder from the
/// node, and the task itself as a job step. With `requeue`, Slurm's warning signal before
/// the time limit reaches the task, which abandons its epoch at a safe point; the script
/// then asks Slurm to requeue this array task, which resumes it.
pub(crate) fn batch_script(sweep: &Sweep, out: &Path, exe: &Path, o: &SlurmOptions) -> String {
    let mut s = String::from("#!/bin/bash\n");
    s += "# Written by `mbrl sweep --backend slurm`: one array task per (cell, seed).\n";
    s += &format!(
        "#SBATCH --job-name=mbrl-sweep\n#SBATCH --cpus-per-task={}\n",
        o.cpus_per_task
    );
    // Appended to, so that a requeued task's log keeps what its earlier runs said.
    s += &format!(
        "#SBATCH --output={}/%A_%a.out\n#SBATCH --open-mode=append\n",
        slurm_dir(out).display()
    );
    for (flag, v) in [
        ("time", &o.time),
        ("mem", &o.mem),
        ("partition", &o.partition),
        ("account", &o.account),
    ] {
        if let Some(v) = v {
            s += &format!("#SBATCH --{flag}={v}\n");
        }
    }
    if o.requeue {
        // The warning goes to the job step (the task), not to this shell: that is how the
        // script tells a time limit or preemption (requeue) from `scancel` (which signals
        // the shell too, and must not come back).
        s += &format!(
            "#SBATCH --requeue\n#SBATCH --signal=TERM@{}\n",
            o.signal_grace_s
        );
    }
    s += "set -uo pipefail\n";
    s += &format!("OUT={}\n", shell_quote(&out.display().to_string()));
    s += &format!("MBRL={}\n", shell_quote(&exe.display().to_string()));
    s += &format!("DEVICE={}\n", o.device);
    // The sweep's memory budget, as the local backend's seed pool forwards it.
    let memory = o
        .max_memory_gib
        .map_or(String::new(), |gib| format!(" --max-memory {gib}"));
    s += "TASKS=(\n";
    for t in sweep.tasks() {
        s += &format!("  \"{} {}\"\n", sweep.cells[t.cell].name, t.seed);
    }
    s += ")\n";
    s += r#"read -r CELL SEED <<< "${TASKS[$SLURM_ARRAY_TASK_ID]}"
PROBE="$OUT/$CELL/.writable-from-$(hostname)"
if ! touch "$PROBE" 2>/dev/null; then
  echo "mbrl sweep: $OUT/$CELL is not writable from node $(hostname): the sweep folder must be on a file system that every node sees" >&2
  exit 2
fi
rm -f "$PROBE"
CANCELLED=0
trap 'CANCELLED=1' TERM
# A job step of its own, so that Slurm's signals reach the task once: it stops at its next
# safe point with every complete epoch on disk and exits 143. One training worker per CPU.
srun --kill-on-bad-exit=0 "$MBRL" --workers "${SLURM_CPUS_PER_TASK:-1}" --device "$DEVICE" loop --resume "$OUT/$CELL" --only-seed "$SEED""#;
    s += &memory;
    s += r#"
STATUS=$?
"#;
    if o.requeue {
        s += r#"if [[ $STATUS == 143 && $CANCELLED == 0 ]]; then
  echo "mbrl sweep: stopped by Slurm's warning signal; requeueing ${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}" >&2
  scontrol requeue "${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
fi
"#;
    }
    s += "exit $STATUS\n";
    s
}

/// Array ranges as sbatch wants them: `0-3,7,9-10`.
fn array_spec(indices: &[usize]) -> String {
    let mut parts = vec![];
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            i += 1;
            end = indices[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

fn run_tool(cmd: &mut Command, what: &str) -> Result<String> {
    let out = cmd
        .output()
        .with_context(|| format!("cannot run {what}: is Slurm installed and SLURM_CONF set?"))?;
    if !out.status.success() {
        bail!(
            "{what} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Submits the tasks at `indices` (all unfinished ones when None) as one array and records
/// the submission. Returns the job id, or None when every task is done.
pub(crate) fn submit(
    sweep: &Sweep,
    out: &Path,
    o: &SlurmOptions,
    indices: Option<Vec<usize>>,
) -> Result<Option<Submission>> {
    sweep.prepare(out)?;
    let dir = slurm_dir(out);
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let tasks = sweep.tasks();
    let indices = match indices {
        Some(i) => i,
        None => {
            let mut v = vec![];
            for (i, t) in tasks.iter().enumerate() {
                if progress(sweep, out, t)?.state != TaskState::Done {
                    v.push(i);
                }
            }
            v
        }
    };
    if indices.is_empty() {
        return Ok(None);
    }
    // The script names the run folder and the binary by absolute path: the nodes run it
    // from wherever Slurm starts them.
    let out_abs =
        std::fs::canonicalize(out).with_context(|| format!("{}: cannot resolve", out.display()))?;
    let exe = std::env::current_exe().context("cannot find the mbrl binary")?;
    let script = dir.join("sweep.sbatch");
    crate::output::write_bytes(&script, batch_script(sweep, &out_abs, &exe, o).as_bytes())?;
    let mut array = array_spec(&indices);
    if let Some(p) = o.max_parallel {
        array += &format!("%{p}");
    }
    let stdout = run_tool(
        Command::new("sbatch")
            .arg("--parsable")
            .arg(format!("--array={array}"))
            .args(&o.extra)
            .arg(&script),
        "sbatch",
    )?;
    let job_id = stdout
        .trim()
        .split(';')
        .next()
        .filter(|s| !s.is_empty())
        .with_context(|| format!("sbatch printed no job id: {stdout:?}"))?
        .to_string();
    let submission = Submission { job_id, indices };
    let mut all = read_submissions(out)?;
    all.push(submission.clone());
    crate::output::write_bytes(
        &submissions_path(out),
        serde_json::to_string_pretty(&all)?.as_bytes(),
    )?;
    Ok(Some(submission))
}

/// Slurm's state of array tasks, by (job id, array index): from `squeue` for live tasks,
/// `scontrol show job` for recently finished ones, and `sacct` where accounting is kept.
/// A later source does not override an earlier one's live state.
pub(crate) fn slurm_states(submissions: &[Submission]) -> BTreeMap<(String, usize), String> {
    let mut states = BTreeMap::new();
    if submissions.is_empty() {
        return states;
    }
    let ids: Vec<&str> = submissions.iter().map(|s| s.job_id.as_str()).collect();
    // sacct first (complete history where kept), then scontrol, then squeue (most current).
    if let Ok(text) = run_tool(
        Command::new("sacct")
            .args(["-n", "-P", "-X", "-o", "JobID,State", "-j"])
            .arg(ids.join(",")),
        "sacct",
    ) {
        for line in text.lines() {
            if let Some((id, state)) = line.split_once('|') {
                if let Some(key) = array_key(id) {
                    states.insert(key, first_word(state));
                }
            }
        }
    }
    for id in &ids {
        if let Ok(text) = run_tool(
            Command::new("scontrol").args(["show", "job", "-o", id]),
            "scontrol",
        ) {
            for line in text.lines() {
                let field = |name: &str| {
                    line.split_whitespace()
                        .find_map(|w| w.strip_prefix(&format!("{name}=")))
                        .map(str::to_string)
                };
                let (Some(job), Some(state)) = (field("ArrayJobId"), field("JobState")) else {
                    continue;
                };
                for index in field("ArrayTaskId")
                    .map(|t| expand_indices(&t))
                    .unwrap_or_default()
                {
                    states.insert((job.clone(), index), state.clone());
                }
            }
        }
    }
    if let Ok(text) = run_tool(
        Command::new("squeue")
            .args(["-h", "-r", "-o", "%i %T", "-j"])
            .arg(ids.join(",")),
        "squeue",
    ) {
        for line in text.lines() {
            if let Some((id, state)) = line.split_once(' ') {
                if let Some(key) = array_key(id) {
                    states.insert(key, state.trim().to_string());
                }
            }
        }
    }
    states
}

fn first_word(s: &str) -> String {
    s.split_whitespace().next().unwrap_or("").to_string()
}

/// `123_4` → ("123", 4).
fn array_key(id: &str) -> Option<(String, usize)> {
    let (job, index) = id.split_once('_')?;
    Some((job.to_string(), index.parse().ok()?))
}

/// `3`, `0-5`, `0-5%2` or `1,3-4` → the indices (scontrol's form of pending ranges).
fn expand_indices(s: &str) -> Vec<usize> {
    let s = s.split('%').next().unwrap_or("");
    let mut v = vec![];
    for part in s.split(',') {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.parse::<usize>(), b.parse::<usize>()) {
                    v.extend(a..=b);
                }
            }
            None => v.extend(part.parse::<usize>().ok()),
        }
    }
    v
}

/// The Slurm states that `sweep resubmit` submits again.
pub(crate) const RESUBMITTED: &[&str] = &[
    "FAILED",
    "CANCELLED",
    "TIMEOUT",
    "NODE_FAIL",
    "PREEMPTED",
    "OUT_OF_MEMORY",
    "BOOT_FAIL",
    "DEADLINE",
];

/// Per task index: the state Slurm gives its latest submission, if Slurm still knows it.
pub(crate) fn task_slurm_states(out: &Path) -> Result<BTreeMap<usize, (String, String)>> {
    let submissions = read_submissions(out)?;
    let states = slurm_states(&submissions);
    let mut by_task = BTreeMap::new();
    for s in &submissions {
        for &i in &s.indices {
            let state = states
                .get(&(s.job_id.clone(), i))
                .cloned()
                .unwrap_or_else(|| "unknown to Slurm".into());
            // Later submissions replace earlier ones.
            by_task.insert(i, (format!("{}_{i}", s.job_id), state));
        }
    }
    Ok(by_task)
}

/// The tasks to submit again: not done in their folders, and failed, timed out or cancelled
/// in Slurm.
pub(crate) fn to_resubmit(sweep: &Sweep, out: &Path) -> Result<Vec<usize>> {
    let slurm = task_slurm_states(out)?;
    let mut v = vec![];
    for (i, t) in sweep.tasks().iter().enumerate() {
        let done = progress(sweep, out, t)?.state == TaskState::Done;
        let failed = slurm
            .get(&i)
            .is_some_and(|(_, state)| RESUBMITTED.iter().any(|s| state.starts_with(s)));
        if failed && !done {
            v.push(i);
        }
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_indices_round_trip_through_sbatch_ranges() {
        assert_eq!(array_spec(&[0, 1, 2, 3, 7, 9, 10]), "0-3,7,9-10");
        assert_eq!(expand_indices("0-3,7,9-10%2"), vec![0, 1, 2, 3, 7, 9, 10]);
        assert_eq!(array_key("12_3"), Some(("12".into(), 3)));
        assert_eq!(array_key("12"), None);
        assert_eq!(shell_quote("a'b"), r"'a'\''b'");
    }
}
