//! Planning commands: the optimum on the true dynamics and the paper's data-set recipe.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;

use crate::cli::values::{bounded, resolve_system, system_name};
use crate::planning::{recipes, PlannerSettings, PlannerSpec};

#[derive(clap::Args, Debug)]
pub(crate) struct OptimumArgs {
    #[arg(long, value_parser = system_name, default_value = "acrobot")]
    pub system: String,
    /// Planner: rs:N, cem:N, icem:N or mppi:N (planned on the true dynamics).
    #[arg(long, default_value = "rs:100")]
    pub planner: PlannerSpec,
    #[command(flatten)]
    pub planner_settings: PlannerSettings,
    #[arg(long, default_value_t = 100, value_parser = bounded::<u32>(1, 100000))]
    pub episodes: u32,
    #[arg(long, default_value_t = 200, value_parser = bounded::<usize>(1, 1000000))]
    pub steps: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also write the episodes as a trace (OUT.mcap + OUT.parquet).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub(crate) fn optimum(a: OptimumArgs) -> Result<ExitCode> {
    let system = resolve_system(&a.system)?;
    let planner = a.planner_settings.apply(a.planner)?;
    let o = recipes::optimum(
        system,
        &planner,
        a.episodes,
        a.steps,
        a.seed,
        a.out.as_deref(),
    )?;
    println!(
        "{}",
        serde_json::json!({
            "system": system.name(),
            "planner": o.planner,
            "episodes": o.episodes,
            "steps": a.steps,
            "mean_reward": o.mean_reward,
            "ci90": o.ci90,
            "mean_steps": o.mean_steps,
            "horizon": planner.horizon,
            "sequences_per_step": o.sequences_per_step,
            "plan_ms_p50": o.plan_s_p50 * 1e3,
            "plan_ms_mean": o.plan_s_mean * 1e3,
        })
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Subcommand, Debug)]
pub(crate) enum DatasetCommand {
    /// One random episode, ARLin_σ on it, then random shooting with it: OUT_train / OUT_test.
    Linear {
        #[arg(long, value_parser = system_name)]
        system: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output base path: OUT_random, OUT_arlin, OUT_train, OUT_test (and
        /// OUT_<plan-on>_train, OUT_<plan-on>_test when planning on a twin).
        #[arg(long)]
        out: PathBuf,
        /// Steps of the random episode the linear model is trained on.
        #[arg(long, default_value_t = 200, value_parser = bounded::<usize>(1, 1000000))]
        random_steps: usize,
        #[arg(long, default_value_t = 10, value_parser = bounded::<u32>(1, 100000))]
        train_episodes: u32,
        #[arg(long, default_value_t = 40, value_parser = bounded::<u32>(1, 100000))]
        test_episodes: u32,
        /// Steps per data-set episode.
        #[arg(long, default_value_t = 500, value_parser = bounded::<usize>(1, 1000000))]
        steps: usize,
        /// The planner run with the linear model.
        #[arg(long, default_value = "rs:100")]
        planner: PlannerSpec,
        /// Fit ARLin_σ and plan on this observation of the same simulator, then record the
        /// episodes as --system observes them. Default: the system's twin where the paper
        /// used one (acrobot_sincos plans on acrobot, as the authors' data were made),
        /// otherwise the system itself.
        #[arg(long, value_parser = system_name)]
        plan_on: Option<String>,
    },
    /// Episodes of the uniform random policy: OUT_train / OUT_test.
    Random {
        #[arg(long, value_parser = system_name)]
        system: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output base path: OUT_train, OUT_test.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 10, value_parser = bounded::<u32>(1, 100000))]
        train_episodes: u32,
        #[arg(long, default_value_t = 40, value_parser = bounded::<u32>(1, 100000))]
        test_episodes: u32,
        /// Steps per data-set episode.
        #[arg(long, default_value_t = 500, value_parser = bounded::<usize>(1, 1000000))]
        steps: usize,
    },
}

pub(crate) fn dataset(what: DatasetCommand) -> Result<ExitCode> {
    match what {
        DatasetCommand::Random {
            system,
            seed,
            out,
            train_episodes,
            test_episodes,
            steps,
        } => {
            let system = resolve_system(&system)?;
            let (train, test) =
                recipes::random_dataset(system, seed, &out, train_episodes, test_episodes, steps)?;
            println!(
                "wrote {} and {} (.mcap/.parquet)",
                train.display(),
                test.display()
            );
        }
        DatasetCommand::Linear {
            system,
            seed,
            out,
            random_steps,
            train_episodes,
            test_episodes,
            steps,
            planner,
            plan_on,
        } => {
            let system = resolve_system(&system)?;
            let plan_on = match plan_on.as_deref().or(system.linear_recipe_twin()) {
                Some(name) => resolve_system(name)?,
                None => system,
            };
            let d = recipes::linear_dataset(
                system,
                plan_on,
                seed,
                &out,
                random_steps,
                train_episodes,
                test_episodes,
                steps,
                &planner,
            )?;
            println!(
                "wrote {}, {}, {} (.mcap/.parquet) and the ARLin model {}",
                d.random.display(),
                d.train.display(),
                d.test.display(),
                d.model.display()
            );
            if let Some((train, test)) = &d.planned {
                println!(
                    "planned on {}: its view of the episodes is in {} and {}",
                    plan_on.name(),
                    train.display(),
                    test.display()
                );
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
