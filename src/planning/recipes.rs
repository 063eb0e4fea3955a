//! Recipes built from planners: the optimum on the true dynamics (the paper's Table 5) and
//! the paper's "linear" static data sets.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::{with_policy, Planner, PlannerSpec, PolicyChoice, TrueDynamics};
use crate::model::{self, ModelSpec, Transitions};
use crate::rollout::{self, RecordRequest};
use crate::stats::{ci90, sample_mean_std};
use crate::system::System;
use crate::trace::{self, ReadMode};

pub struct Optimum {
    pub planner: String,
    pub episodes: usize,
    pub mean_reward: f64,
    pub ci90: f64,
    pub per_episode: Vec<f64>,
    /// Mean steps per episode: shorter than asked where the system terminated episodes (for
    /// CartPole, whose every step pays 1, the length is the score that tells planners apart).
    pub mean_steps: f64,
    /// Sequences the planner evaluated per planning step, on average (iCEM's population
    /// shrinks over its iterations and keeps elites; MPPI adds its executed plan).
    pub sequences_per_step: f64,
    /// Seconds per planning step: median and mean.
    pub plan_s_p50: f64,
    pub plan_s_mean: f64,
}

/// Mean reward ± 90 % CI of a planner on the true dynamics over `episodes` seeded episodes.
pub fn optimum(
    system: &'static dyn System,
    spec: &PlannerSpec,
    episodes: u32,
    steps: usize,
    seed: u64,
    out: Option<&Path>,
) -> Result<Optimum> {
    let simulator = system.simulator().with_context(|| {
        format!(
            "{}: optimum plans on the true dynamics, which only the built-in systems have",
            system.name()
        )
    })?;
    let truth = TrueDynamics::new(simulator);
    let mut p = Planner::new(
        PlannerSpec {
            on_true_dynamics: true,
            ..spec.clone()
        },
        &truth,
        system,
    );
    let mut bar = crate::progress::Progress::new(
        u64::from(episodes),
        "episodes",
        &format!("{} on the true dynamics of {}", spec.name(), system.name()),
        crate::progress::Pace::Even,
    );
    let mut per_episode = vec![];
    let mut eps = vec![];
    for i in 0..episodes {
        let e = rollout::run_episode(system, &mut p, seed, i, i64::from(i), steps)?;
        per_episode.push(e.mean_reward());
        bar.inc();
        eps.push(e);
    }
    bar.finish();
    let mean_steps = eps.iter().map(|e| e.steps() as f64).sum::<f64>() / eps.len().max(1) as f64;
    if let Some(out) = out {
        let meta = trace::RunMeta::new(system, &p.spec.name(), Some(seed), steps);
        trace::write_trace(
            &trace::Trace {
                meta,
                episodes: eps,
            },
            out,
        )?;
    }
    let (mean, std) = sample_mean_std(&per_episode);
    let planning_steps = p.latencies.len().max(1) as f64;
    let (plan_s_p50, _) = super::latency_percentiles(&p.latencies);
    Ok(Optimum {
        mean_steps,
        sequences_per_step: p.evaluated as f64 / planning_steps,
        plan_s_p50,
        plan_s_mean: p.latencies.iter().sum::<f64>() / planning_steps,
        planner: p.spec.name(),
        episodes: per_episode.len(),
        mean_reward: mean,
        ci90: ci90(std, per_episode.len()),
        per_episode,
    })
}

/// The paper's "random" data: episodes of the uniform random policy, `train_episodes` and
/// `test_episodes` of `steps` each, seeded apart as the linear recipe's are. Returns the
/// (train, test) base paths.
pub(crate) fn random_dataset(
    system: &'static dyn System,
    seed: u64,
    out: &Path,
    train_episodes: u32,
    test_episodes: u32,
    steps: usize,
) -> Result<(PathBuf, PathBuf)> {
    let name = |suffix: &str| {
        let mut s = out.as_os_str().to_owned();
        s.push(suffix);
        PathBuf::from(s)
    };
    let (train, test) = (name("_train"), name("_test"));
    for (path, episodes, sub) in [(&train, train_episodes, 1u64), (&test, test_episodes, 2u64)] {
        let mut policy = crate::policy::RandomPolicy::new(&system.spec().action);
        rollout::record(RecordRequest {
            system,
            policy: &mut policy,
            episodes,
            steps,
            seed: crate::seeds::derive_seed(seed, sub),
            out: path,
        })?;
    }
    Ok((train, test))
}

pub(crate) struct LinearDataset {
    pub random: PathBuf,
    pub model: PathBuf,
    pub train: PathBuf,
    pub test: PathBuf,
    /// The (train, test) episodes as the planning system observed them, when it is not the
    /// recorded one (`OUT_<plan_on>_train`, `OUT_<plan_on>_test`).
    pub planned: Option<(PathBuf, PathBuf)>,
}

/// The paper's "linear" data: one random episode, ARLin_σ trained on it, then episodes of
/// random shooting with that model (`train_episodes` + `test_episodes`, `steps` each).
///
/// The random episode, the model and the planning run on `plan_on`; when it is another
/// observation of `system`'s simulator (the paper planned on raw angles for its cos/sin
/// data), the episodes are recorded on `plan_on` and observed again as `system` sees them.
#[allow(clippy::too_many_arguments)]
pub(crate) fn linear_dataset(
    system: &'static dyn System,
    plan_on: &'static dyn System,
    seed: u64,
    out: &Path,
    random_steps: usize,
    train_episodes: u32,
    test_episodes: u32,
    steps: usize,
    planner: &PlannerSpec,
) -> Result<LinearDataset> {
    let name = |suffix: &str| {
        let mut s = out.as_os_str().to_owned();
        s.push(suffix);
        PathBuf::from(s)
    };
    let twin = plan_on.name() != system.name();
    if twin {
        rollout::same_state(plan_on, system)
            .with_context(|| format!("--plan-on {}", plan_on.name()))?;
    }
    let random = name("_random");
    let mut policy = crate::policy::RandomPolicy::new(&plan_on.spec().action);
    rollout::record(RecordRequest {
        system: plan_on,
        policy: &mut policy,
        episodes: 1,
        steps: random_steps,
        seed,
        out: &random,
    })?;
    let t = trace::read_trace(&random.with_extension("parquet"), ReadMode::Strict)?;
    let arlin = model::fit(
        &ModelSpec::parse("arlin", &[])?,
        &Transitions::from_trace(&t)?,
        seed,
    )?;
    let model_path = name("_arlin");
    arlin.save(&model_path)?;
    let (train, test) = (name("_train"), name("_test"));
    let planned = twin.then(|| {
        (
            name(&format!("_{}_train", plan_on.name())),
            name(&format!("_{}_test", plan_on.name())),
        )
    });
    // Where the planning system's episodes go: beside the final files when they are observed
    // again, the final files themselves otherwise.
    let recorded = match &planned {
        Some((planned_train, planned_test)) => [planned_train, planned_test],
        None => [&train, &test],
    };
    let targets = [(&train, train_episodes, 1u64), (&test, test_episodes, 2u64)];
    for ((path, episodes, sub), recorded) in targets.into_iter().zip(recorded) {
        with_policy(
            plan_on,
            &PolicyChoice::Planner(planner.clone()),
            Some(&model_path),
            |p| {
                rollout::record(RecordRequest {
                    system: plan_on,
                    policy: p,
                    episodes,
                    steps,
                    seed: crate::seeds::derive_seed(seed, sub),
                    out: recorded,
                })
            },
        )?;
        if twin {
            let t = trace::read_trace(&recorded.with_extension("parquet"), ReadMode::Strict)?;
            trace::write_trace(&rollout::reobserve(&t, system)?, path)?;
        }
    }
    Ok(LinearDataset {
        random,
        model: model_path,
        train,
        test,
        planned,
    })
}
