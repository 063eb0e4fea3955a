//! Entry point: parse the command line, run it, and turn any error into one line on stderr.

use std::process::ExitCode;

fn main() -> ExitCode {
    // The same seed must give the same numbers from run to run and from machine to machine:
    // libtorch's and MKL's CPU code paths are pinned before the first tensor operation.
    if let Err(why) = mbrl::determinism::check_user_kernels() {
        eprintln!("error: {why}");
        return ExitCode::FAILURE;
    }
    mbrl::determinism::pin_cpu_kernels();
    keep_freed_memory();
    if let Err(e) = mbrl::interrupt::install() {
        eprintln!("error: cannot install the SIGINT/SIGTERM handlers: {e}");
        return ExitCode::FAILURE;
    }
    // A bug must still read as one line, not a backtrace, so users can report it.
    std::panic::set_hook(Box::new(|info| {
        // `println!` panics when the reader of stdout went away (`mbrl systems | head -1`):
        // that is the reader's choice, not an error, so end quietly as other Unix tools do.
        if info.to_string().contains("Broken pipe") {
            std::process::exit(0);
        }
        // A guarded decoder's panic is reported as an error about the damaged file.
        if mbrl::guard::active() {
            return;
        }
        eprintln!("mbrl: internal error: {info}");
    }));
    ExitCode::from(mbrl::run_cli(std::env::args_os()))
}

/// Tells glibc's allocator to keep freed memory instead of returning it to the kernel.
/// libtorch allocates and frees tens of megabytes per operation on the larger tensors (GP
/// kernel matrices, big batches); with the default thresholds each of those buffers is mapped
/// and zero-filled afresh, and page faults measured a third of the GP fitting time.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_TOP_PAD: i32 = -2;
    const M_MMAP_THRESHOLD: i32 = -3;
    // SAFETY: mallopt only adjusts allocator parameters; called before any other thread
    // exists.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20);
        mallopt(M_TRIM_THRESHOLD, 1 << 30);
        mallopt(M_TOP_PAD, 256 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}
