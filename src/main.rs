//! Entry point: parse the command line, run it, and turn any error into one line on stderr.

use clap::Parser;

fn main() {
    // MKL's default code paths depend on buffer alignment, so identical inputs can give
    // results that differ in the last bits from run to run; conditional numerical
    // reproducibility keeps "same seed, same trace" true for the learned models too.
    if std::env::var_os("MKL_CBWR").is_none() {
        std::env::set_var("MKL_CBWR", "AUTO,STRICT");
    }
    // A bug must still read as one line, not a backtrace, so users can report it.
    std::panic::set_hook(Box::new(|info| {
        eprintln!("mbrl: internal error: {info}");
    }));
    let cli = mbrl::cli::Cli::parse();
    if let Err(e) = mbrl::cli::run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
