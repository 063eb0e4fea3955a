//! `inspect-mcap` and `import-mcap`: a user's own MCAP logs.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};

use crate::trace::{self, logs};

#[derive(clap::Args, Debug)]
pub(crate) struct InspectArgs {
    /// The MCAP log.
    pub log: PathBuf,
    /// A log spec: also report the range of every field it declares an `angle`, and whether
    /// the log leaves [−π, π) there (a continuous joint counting turns).
    #[arg(long)]
    pub spec: Option<PathBuf>,
}

pub(crate) fn inspect(a: InspectArgs) -> Result<ExitCode> {
    let checked = a
        .spec
        .as_ref()
        .map(|p| logs::spec::Checked::read(p).with_context(|| p.display().to_string()))
        .transpose()?;
    let text =
        logs::inspect(&a.log, checked.as_ref()).with_context(|| a.log.display().to_string())?;
    print!("{text}");
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args, Debug)]
pub(crate) struct ImportArgs {
    /// The MCAP log.
    pub log: PathBuf,
    /// The log spec (TOML) mapping topics and fields to observables, actions, reward and
    /// episodes.
    #[arg(long)]
    pub spec: PathBuf,
    /// Output base path: writes OUT.mcap and OUT.parquet.
    #[arg(long)]
    pub out: PathBuf,
}

pub(crate) fn import(a: ImportArgs) -> Result<ExitCode> {
    // The trace must not replace the log it is made from.
    if let Ok(log) = a.log.canonicalize() {
        for ext in ["mcap", "parquet"] {
            let out = a.out.with_extension(ext);
            if out.canonicalize().is_ok_and(|o| o == log) {
                anyhow::bail!(
                    "{}: --out {} would overwrite the log itself; choose another output",
                    a.log.display(),
                    a.out.display()
                );
            }
        }
    }
    let checked =
        logs::spec::Checked::read(&a.spec).with_context(|| a.spec.display().to_string())?;
    let (t, report) =
        logs::import(&a.log, &checked).with_context(|| a.log.display().to_string())?;
    let (mcap, parquet) = trace::write_trace(&t, &a.out)?;
    println!(
        "imported {} episode(s) ({} steps of {} s) of {} from {} into {} and {}",
        t.episodes.len(),
        t.total_steps(),
        checked.spec.dt,
        t.meta.system.name(),
        a.log.display(),
        mcap.display(),
        parquet.display()
    );
    if !report.cuts.is_empty() || report.dropped > 0 {
        eprintln!(
            "{} gap(s) cut episodes, {} fragment(s) without a complete step dropped; first: {}",
            report.cuts.len(),
            report.dropped,
            report.cuts.first().map_or("–", String::as_str)
        );
    }
    if let Some(wrapped) = t.meta.extra.get("wrapped_angles") {
        eprintln!("{wrapped}");
    }
    Ok(ExitCode::SUCCESS)
}
