//! Stopping cleanly on SIGINT and SIGTERM.
//!
//! [`install`] replaces the default "die at once" action of both signals with a flag; the
//! long-running stages call [`check`] at their safe points (between training epochs,
//! environment steps, folds, frames), which turns a raised flag into an [`Interrupted`]
//! error. That error unwinds like any other: temporary outputs are removed by their
//! `output::Pending` guards (a trace MCAP's `.partial` is kept for `--recover`), completed
//! outputs are untouched, and the process exits with the shell's convention `128 + signal`.
//! A second signal while the first is being handled ends the process at once, so a stuck
//! safe point never traps the user.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

pub use signal_hook::consts::signal::{SIGINT, SIGTERM};

/// The signal received (0 while none), shared with the handlers.
fn received() -> &'static Arc<AtomicUsize> {
    static RECEIVED: OnceLock<Arc<AtomicUsize>> = OnceLock::new();
    RECEIVED.get_or_init(|| Arc::new(AtomicUsize::new(0)))
}

/// Routes SIGINT and SIGTERM to the flag that [`check`] reads. Called once by the binary;
/// library users that do not call it keep the default signal behaviour.
pub fn install() -> std::io::Result<()> {
    let raised = Arc::new(AtomicBool::new(false));
    for signal in [SIGINT, SIGTERM] {
        // Registered first so that it sees the flag as it was before this delivery: only a
        // repeated signal exits here.
        signal_hook::flag::register_conditional_shutdown(signal, 128 + signal, raised.clone())?;
        signal_hook::flag::register(signal, raised.clone())?;
        signal_hook::flag::register_usize(signal, received().clone(), signal as usize)?;
    }
    Ok(())
}

/// Raises the flag as a delivered `signal` would: for a host that catches signals itself
/// (the Python package polls Python's own handlers and stops mbrl's work through this).
pub fn request(signal: i32) {
    received().store(signal.max(1) as usize, Ordering::Relaxed);
}

/// Lowers the flag once the host has handled the stop, so that the next call runs.
pub fn clear() {
    received().store(0, Ordering::Relaxed);
}

/// A stop requested by a signal; carries which one for the exit status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Interrupted {
    /// The signal's number (`SIGINT`, `SIGTERM`, or at least 1 from [`request`]).
    pub signal: i32,
}

impl Interrupted {
    /// The signal's name for messages: `SIGINT`, `SIGTERM`, or "a signal" for any other.
    pub fn name(&self) -> &'static str {
        match self.signal {
            SIGINT => "SIGINT",
            SIGTERM => "SIGTERM",
            _ => "a signal",
        }
    }
    /// `128 + signal`, what shells report for a process ended by that signal.
    pub fn exit_status(&self) -> u8 {
        (128 + self.signal).clamp(0, 255) as u8
    }
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted by {}", self.name())
    }
}

impl std::error::Error for Interrupted {}

/// A safe point: `Err(Interrupted)` once a signal has arrived.
pub fn check() -> Result<(), Interrupted> {
    match received().load(Ordering::Relaxed) {
        0 => Ok(()),
        signal => Err(Interrupted {
            signal: signal as i32,
        }),
    }
}

/// Whether `error` (or one of its causes) is a signal's stop.
pub fn of(error: &anyhow::Error) -> Option<Interrupted> {
    error
        .chain()
        .find_map(|c| c.downcast_ref::<Interrupted>().copied())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_raised_signal_turns_the_next_safe_point_into_an_error() {
        assert!(check().is_ok());
        received().store(SIGTERM as usize, Ordering::Relaxed);
        let err = anyhow::Error::from(check().unwrap_err()).context("epoch 3");
        let stop = of(&err).expect("found in the chain");
        assert_eq!(stop.exit_status(), 143);
        assert_eq!(format!("{err:#}"), "epoch 3: interrupted by SIGTERM");
        received().store(0, Ordering::Relaxed);
    }
}
