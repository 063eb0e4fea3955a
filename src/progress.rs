//! Progress on stderr for the long commands: a bar when stderr is a terminal, and otherwise
//! plain lines, one per finished unit of work (an epoch, a fold, a loop epoch, a task) and at
//! most one every few seconds, each with the elapsed time and an estimate of what is left. A
//! run says nothing before its first interval has passed, so that a short command's stderr
//! stays as it was (an error is its one line); once it has spoken, its last unit is always
//! said. That is what cargo and pip print when nobody watches: a run
//! under `nohup`, in a CI log or a Slurm task's log shows where it is, so a slow run can be
//! told from a hung one.
//!
//! `MBRL_PROGRESS_INTERVAL` (seconds, default 5) sets the least time before the first plain
//! line and between two; 0 prints every unit.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How the cost of the units grows, for the estimate of what is left.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    /// Every unit costs about the same (training epochs, folds, episodes).
    Even,
    /// Unit i costs about i times the first (loop epochs: each fit trains on all the data
    /// so far), so what is left is estimated from the sum of 1..=n, not from n.
    Growing,
}

/// A progress display: a bar on a terminal, plain lines elsewhere.
pub struct Progress {
    bar: ProgressBar,
    plain: Option<Plain>,
}

struct Plain {
    label: String,
    unit: String,
    pace: Pace,
    len: u64,
    pos: u64,
    message: String,
    started: Instant,
    last_line: Option<Instant>,
    /// The count the last line said.
    printed: u64,
    /// Units done before this process started on them (a resumed run): the estimate counts
    /// only the work since.
    base: u64,
    interval: Duration,
}

/// The least time between two plain lines (`MBRL_PROGRESS_INTERVAL`, seconds).
fn interval() -> Duration {
    std::env::var("MBRL_PROGRESS_INTERVAL")
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .map_or(Duration::from_secs(5), Duration::from_secs_f64)
}

/// `1h02m03s`, `4m05s`, `6s`.
pub fn duration_text(d: Duration) -> String {
    let s = d.as_secs();
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, s) => format!("{s}s"),
        (0, m, s) => format!("{m}m{s:02}s"),
        (h, m, s) => format!("{h}h{m:02}m{s:02}s"),
    }
}

impl Progress {
    /// `len` units (0: not known yet, see [`Progress::set_length`]) named `unit`; `label`
    /// starts every plain line (`mbrl loop runs/x seed 0`).
    pub fn new(len: u64, unit: &str, label: &str, pace: Pace) -> Self {
        Self::to(std::io::stderr().is_terminal(), len, unit, label, pace)
    }

    /// As [`Progress::new`], with the terminal test made by the caller.
    fn to(terminal: bool, len: u64, unit: &str, label: &str, pace: Pace) -> Self {
        let bar = ProgressBar::with_draw_target(
            Some(len),
            if terminal {
                ProgressDrawTarget::stderr()
            } else {
                ProgressDrawTarget::hidden()
            },
        );
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{msg}}"
            ))
            .expect("valid template"),
        );
        let plain = (!terminal).then(|| Plain {
            label: label.to_string(),
            unit: unit.to_string(),
            pace,
            len,
            pos: 0,
            message: String::new(),
            started: Instant::now(),
            last_line: None,
            printed: 0,
            base: 0,
            interval: interval(),
        });
        Progress { bar, plain }
    }

    /// Continues a count that earlier processes brought to `done` (a resumed run); no line.
    pub fn resume_from(&mut self, done: u64) {
        self.bar.set_position(done);
        if let Some(p) = &mut self.plain {
            (p.pos, p.base, p.printed) = (done, done, done);
        }
    }

    /// The number of units, once known.
    pub fn set_length(&mut self, len: u64) {
        self.bar.set_length(len);
        if let Some(p) = &mut self.plain {
            p.len = len;
        }
    }

    /// What the next line says after the count (the last loss, the last reward).
    pub fn set_message(&mut self, message: impl Into<String>) {
        let message = message.into();
        if let Some(p) = &mut self.plain {
            p.message.clone_from(&message);
        }
        self.bar.set_message(message);
    }

    /// One more unit done.
    pub fn inc(&mut self) {
        let pos = self.bar.position() + 1;
        self.set_position(pos);
    }

    /// `pos` units done; a plain line when enough time has passed since the last one, or
    /// when it is the last unit.
    pub fn set_position(&mut self, pos: u64) {
        self.bar.set_position(pos);
        let Some(p) = &mut self.plain else { return };
        if pos == p.pos {
            return;
        }
        // A restarted count (the next fold's epochs) restarts the clock of the estimate.
        if pos < p.pos {
            p.started = Instant::now();
        }
        p.pos = pos;
        let now = Instant::now();
        let due = now - p.last_line.unwrap_or(p.started) >= p.interval;
        let last = p.len > 0 && pos >= p.len && p.last_line.is_some();
        if due || last {
            p.last_line = Some(now);
            p.printed = pos;
            eprintln!("{}", p.line(now));
        }
    }

    /// Clears the bar (a terminal's); in plain mode prints the last count if no line said it
    /// yet (a fit that stopped before its budget).
    pub fn finish(&self) {
        self.bar.finish_and_clear();
        if let Some(p) = &self.plain {
            if p.last_line.is_some() && p.printed != p.pos {
                eprintln!("{}", p.line(Instant::now()));
            }
        }
    }
}

impl Plain {
    fn line(&self, now: Instant) -> String {
        let elapsed = now - self.started;
        let count = if self.len > 0 {
            format!("{} {}/{}", self.unit, self.pos, self.len)
        } else {
            format!("{} {}", self.unit, self.pos)
        };
        let left = match self.left(elapsed) {
            Some(d) if self.pos < self.len => format!(", ~{} left", duration_text(d)),
            _ => String::new(),
        };
        let message = if self.message.is_empty() {
            String::new()
        } else {
            format!(" ({})", self.message)
        };
        format!(
            "{}: {count}{message}, {} elapsed{left}",
            self.label,
            duration_text(elapsed)
        )
    }

    /// What is left, from the pace so far.
    fn left(&self, elapsed: Duration) -> Option<Duration> {
        if self.len == 0 || self.pos <= self.base {
            return None;
        }
        let work = |n: u64| match self.pace {
            Pace::Even => n as f64,
            Pace::Growing => (n * (n + 1)) as f64 / 2.0,
        };
        let start = work(self.base);
        let (done, all) = (work(self.pos) - start, work(self.len.max(self.pos)) - start);
        Some(elapsed.mul_f64((all - done) / done))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_lines_say_the_count_the_message_and_the_estimate() {
        let mut p = Progress::to(false, 4, "epochs", "mbrl loop x seed 0", Pace::Even);
        p.set_message("MR 0.5");
        let plain = p.plain.as_mut().unwrap();
        plain.pos = 1;
        plain.message = "MR 0.5".into();
        let now = plain.started + Duration::from_secs(90);
        assert_eq!(
            plain.line(now),
            "mbrl loop x seed 0: epochs 1/4 (MR 0.5), 1m30s elapsed, ~4m30s left"
        );
        // Growing units: after 1 of 4, 1 of 10 shares of the work is done.
        plain.pace = Pace::Growing;
        assert_eq!(
            plain.left(Duration::from_secs(10)),
            Some(Duration::from_secs(90))
        );
        // Resumed at 2 of 4: 3 + 4 of the work is left to do, 3 of it done in 10 s.
        plain.base = 2;
        plain.pos = 3;
        assert_eq!(
            plain.left(Duration::from_secs(30)),
            Some(Duration::from_secs(40))
        );
        plain.pos = 4;
        assert_eq!(
            plain.line(now),
            "mbrl loop x seed 0: epochs 4/4 (MR 0.5), 1m30s elapsed"
        );
        assert_eq!(duration_text(Duration::from_secs(3723)), "1h02m03s");
        assert_eq!(duration_text(Duration::from_secs(6)), "6s");
    }
}
