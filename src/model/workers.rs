//! Threads of our own for CPU training steps (`--workers N`): a step's nets are split between
//! them, and the numbers stay the same bit for bit.
//!
//! The threads live as long as the process, so that libtorch's and MKL's per-thread set-up is
//! paid once, not on each of a fit's tens of thousands of steps. Each keeps libtorch's
//! intra-op pool at one thread, as the main thread does, so that two workers use two cores,
//! not four.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Mutex, OnceLock};

static WORKERS: AtomicUsize = AtomicUsize::new(1);

/// Sets how many threads (this one included) a CPU training step may use: the command
/// line's global `--workers`. Like the device it changes the speed, never the numbers, so it
/// is not part of a model's configuration.
pub(crate) fn set_workers(n: usize) {
    WORKERS.store(n.max(1), Ordering::Relaxed);
}

/// Threads per CPU training step in this process (1 unless [`set_workers`]).
pub(crate) fn workers() -> usize {
    WORKERS.load(Ordering::Relaxed)
}

type Job = Box<dyn FnOnce() + Send + 'static>;

/// The persistent helper threads, started on first use.
static HELPERS: OnceLock<Mutex<Vec<mpsc::Sender<Job>>>> = OnceLock::new();

fn helper(index: usize) -> mpsc::Sender<Job> {
    let mut helpers = HELPERS
        .get_or_init(|| Mutex::new(vec![]))
        .lock()
        .expect("the helper list is never left poisoned");
    while helpers.len() <= index {
        let (tx, rx) = mpsc::channel::<Job>();
        std::thread::Builder::new()
            .name(format!("mbrl-worker-{}", helpers.len() + 1))
            .spawn(move || {
                // Under OpenMP libtorch's pool size is per thread: keep this one's
                // operations inline.
                tch::set_num_threads(1);
                for job in rx {
                    job();
                }
            })
            .expect("cannot start a training worker thread");
        helpers.push(tx);
    }
    helpers[index].clone()
}

/// Runs every job, the first on this thread and each other one on a helper thread of its
/// own, and returns their results in order.
pub(crate) fn run_all<T: Send + 'static>(mut jobs: Vec<Box<dyn FnOnce() -> T + Send>>) -> Vec<T> {
    if jobs.len() <= 1 {
        return jobs.drain(..).map(|job| job()).collect();
    }
    let first = jobs.remove(0);
    let (tx, rx) = mpsc::channel::<(usize, std::thread::Result<T>)>();
    let count = jobs.len();
    for (i, job) in jobs.into_iter().enumerate() {
        let tx = tx.clone();
        let wrapped: Job = Box::new(move || {
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(job));
            let _ = tx.send((i, result));
        });
        helper(i)
            .send(wrapped)
            .expect("a training worker thread is gone");
    }
    let mut out = vec![first()];
    let mut rest: Vec<Option<T>> = (0..count).map(|_| None).collect();
    for _ in 0..count {
        let (i, result) = rx.recv().expect("a training worker thread is gone");
        match result {
            Ok(v) => rest[i] = Some(v),
            Err(panic) => std::panic::resume_unwind(panic),
        }
    }
    out.extend(rest.into_iter().map(|v| v.expect("every job answered")));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_return_in_order_from_persistent_threads() {
        let names = |n: usize| -> Vec<(usize, Option<String>)> {
            run_all(
                (0..n)
                    .map(|i| {
                        Box::new(move || (i, std::thread::current().name().map(str::to_string)))
                            as Box<dyn FnOnce() -> _ + Send>
                    })
                    .collect(),
            )
        };
        let first = names(3);
        assert_eq!(first.iter().map(|r| r.0).collect::<Vec<_>>(), vec![0, 1, 2]);
        assert_eq!(first[1].1.as_deref(), Some("mbrl-worker-1"));
        assert_eq!(first[2].1.as_deref(), Some("mbrl-worker-2"));
        // The same threads answer the next call.
        assert_eq!(names(3)[1..], first[1..]);
    }
}
