//! Entry point: parse the command line, run it, and turn any error into one line on stderr.

use clap::Parser;

fn main() {
    // MKL's default code paths depend on buffer alignment, so identical inputs can give
    // results that differ in the last bits from run to run; conditional numerical
    // reproducibility keeps "same seed, same trace" true for the learned models too.
    if std::env::var_os("MKL_CBWR").is_none() {
        std::env::set_var("MKL_CBWR", "AUTO,STRICT");
    }
    keep_freed_memory();
    // A bug must still read as one line, not a backtrace, so users can report it.
    std::panic::set_hook(Box::new(|info| {
        // `println!` panics when the reader of stdout went away (`mbrl systems | head -1`):
        // that is the reader's choice, not an error, so end quietly as other Unix tools do.
        if info.to_string().contains("Broken pipe") {
            std::process::exit(0);
        }
        eprintln!("mbrl: internal error: {info}");
    }));
    let cli = mbrl::cli::Cli::parse();
    if let Err(e) = mbrl::cli::run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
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
