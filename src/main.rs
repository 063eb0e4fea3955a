//! Entry point: parse the command line, run it, and turn any error into one line on stderr.

use clap::Parser;

fn main() {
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
