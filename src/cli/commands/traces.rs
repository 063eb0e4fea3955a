//! Trace commands: record, import, export, replay, info, and the system catalogue.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context, Result};

use crate::cli::values::{bounded, read_mode, resolve_system, system_name};
use crate::planning::{PlannerSettings, PolicyChoice};
use crate::trace::replay::ReplayMode;
use crate::trace::{self, csv_io};
use crate::{planning, rollout, system};

#[derive(clap::Args, Debug)]
pub(crate) struct RecordArgs {
    /// System to run (`mbrl systems` lists them).
    #[arg(long, value_parser = system_name)]
    pub system: String,
    /// Policy: random, rs:N / cem:N / icem:N / mppi:N (planning with --model), or
    /// true-rs:N / true-cem:N / true-icem:N / true-mppi:N (planning on the true dynamics).
    #[arg(long, default_value = "random")]
    pub policy: PolicyChoice,
    #[command(flatten)]
    pub planner_settings: PlannerSettings,
    /// Model file a planner policy plans with (models/NAME).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Number of episodes.
    #[arg(long, default_value_t = 10, value_parser = bounded::<u32>(1, 100000))]
    pub episodes: u32,
    /// Steps (actions) per episode; each episode stores steps + 1 rows.
    #[arg(long, default_value_t = 200, value_parser = bounded::<usize>(1, 1000000))]
    pub steps: usize,
    /// Run seed: the same seed gives the same trace, bit for bit.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output base path: writes OUT.mcap and OUT.parquet.
    #[arg(long)]
    pub out: PathBuf,
}

pub(crate) fn record(a: RecordArgs) -> Result<ExitCode> {
    if a.episodes == 0 || a.steps == 0 {
        bail!("--episodes and --steps must be at least 1");
    }
    let system = resolve_system(&a.system)?;
    let policy = a.policy.with_settings(&a.planner_settings)?;
    let (mcap, parquet) = planning::with_policy(system, &policy, a.model.as_deref(), |policy| {
        rollout::record(rollout::RecordRequest {
            system,
            policy,
            episodes: a.episodes,
            steps: a.steps,
            seed: a.seed,
            out: &a.out,
        })
    })?;
    println!("wrote {} and {}", mcap.display(), parquet.display());
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args, Debug)]
pub(crate) struct ImportArgs {
    /// The CSV file.
    pub file: PathBuf,
    /// System whose observation columns the file holds.
    #[arg(long, value_parser = system_name)]
    pub system: String,
    /// Policy name to store with the episodes (the CSV does not say).
    #[arg(long, default_value = "imported")]
    pub policy: String,
    /// Output base path: writes OUT.mcap and OUT.parquet.
    #[arg(long)]
    pub out: PathBuf,
}

pub(crate) fn import(a: ImportArgs) -> Result<ExitCode> {
    let mut t = csv_io::import(&a.file, resolve_system(&a.system)?, &a.policy)?;
    t.meta
        .extra
        .insert("imported_from".into(), a.file.display().to_string());
    let (mcap, parquet) = trace::write_trace(&t, &a.out)?;
    println!(
        "imported {} episodes ({} steps) from {} into {} and {}",
        t.episodes.len(),
        t.total_steps(),
        a.file.display(),
        mcap.display(),
        parquet.display()
    );
    if let Some(wrapped) = t.meta.extra.get("wrapped_angles") {
        eprintln!("{wrapped}");
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args, Debug)]
pub(crate) struct ExportArgs {
    /// Trace file (.mcap or .parquet).
    pub trace: PathBuf,
    /// Output CSV path (`-`: standard output; a symlink is written through).
    #[arg(long)]
    pub csv: PathBuf,
    /// Read the complete episodes of a truncated MCAP instead of failing.
    #[arg(long)]
    pub recover: bool,
}

pub(crate) fn export(a: ExportArgs) -> Result<ExitCode> {
    let t = trace::read_trace(&a.trace, read_mode(a.recover))?;
    csv_io::export(&t, &a.csv)?;
    // When the CSV goes to standard output (`-`, /dev/stdout) or another stream, that
    // stream carries the CSV itself and nothing else.
    if a.csv.as_os_str() != "-" && std::fs::metadata(&a.csv).is_ok_and(|m| m.is_file()) {
        println!("wrote {} ({} rows)", a.csv.display(), t.total_rows());
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args, Debug)]
pub(crate) struct ReplayArgs {
    /// Trace file (.mcap or .parquet).
    pub trace: PathBuf,
    /// Largest allowed |simulated − recorded| of any observable; exits 1 above it.
    #[arg(long, default_value_t = 1e-9)]
    pub tolerance: f64,
    /// Step once from every recorded state instead of running each episode open loop
    /// from its initial state (for data stored with rounded values, where chaos amplifies
    /// the rounding over an episode).
    #[arg(long)]
    pub each_step: bool,
    /// Read the complete episodes of a truncated MCAP instead of failing.
    #[arg(long)]
    pub recover: bool,
}

pub(crate) fn replay(a: ReplayArgs) -> Result<ExitCode> {
    let path = &a.trace;
    let t = trace::read_trace(path, read_mode(a.recover))?;
    let system = t.system().simulator().with_context(|| {
        format!(
            "{}: {} has no simulator of ours to replay on",
            path.display(),
            t.meta.system.name()
        )
    })?;
    let mode = if a.each_step {
        ReplayMode::EachStep
    } else {
        ReplayMode::Episode
    };
    let report = trace::replay::replay(&t, system, mode);
    println!(
        "{}: replayed {} transitions ({})",
        path.display(),
        report.transitions,
        if a.each_step {
            "each step"
        } else {
            "open loop per episode"
        }
    );
    for (name, dev) in report.observation_names.iter().zip(&report.max_deviation) {
        println!("  max |deviation| {name:<12} {dev:.3e}");
    }
    println!(
        "  max |deviation| {:<12} {:.3e}",
        "reward", report.max_reward_deviation
    );
    let worst = report.max_observation_deviation();
    let tolerance = a.tolerance;
    if worst > tolerance {
        bail!(
            "{}: replay deviates by {worst:.3e} > tolerance {tolerance:.1e} (worst at episode {} step {})",
            path.display(),
            report.worst.0,
            report.worst.1
        );
    }
    println!("  ok: within tolerance {tolerance:.1e}");
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args, Debug)]
pub(crate) struct InfoArgs {
    /// Trace file (.mcap or .parquet).
    pub trace: PathBuf,
    /// Read the complete episodes of a truncated MCAP instead of failing.
    #[arg(long)]
    pub recover: bool,
}

pub(crate) fn info(a: InfoArgs) -> Result<ExitCode> {
    let t = trace::read_trace(&a.trace, read_mode(a.recover))?;
    let system = t.system();
    println!("{}", a.trace.display());
    print!(
        "{}",
        trace::summary::render(&t, &system.spec().observation_names())
    );
    println!(
        "spec          {}",
        system.spec().describe().replace('\n', "\n              ")
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args, Debug)]
pub(crate) struct SystemsArgs {
    /// Print each spec as one JSON line instead.
    #[arg(long)]
    pub json: bool,
}

pub(crate) fn systems(a: SystemsArgs) -> Result<ExitCode> {
    for system in system::BUILT_IN {
        if a.json {
            println!("{}", system.spec().to_json());
        } else {
            println!("{}\n", system.spec().describe());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args, Debug)]
pub(crate) struct SchemasArgs {
    #[arg(long, default_value = "schemas")]
    pub out: PathBuf,
}

pub(crate) fn schemas(a: SchemasArgs) -> Result<ExitCode> {
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create", a.out.display()))?;
    let specs: Vec<_> = system::BUILT_IN.iter().map(|s| s.spec()).collect();
    for (name, text) in trace::schema::files(&specs) {
        let path = a.out.join(name);
        crate::output::write_bytes(&path, text.as_bytes())?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}
