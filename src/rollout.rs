//! Running a policy on a real system and logging every episode as it finishes, and
//! re-expressing logged episodes in another observation of the same simulator.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::policy::Policy;
use crate::progress::{Pace, Progress};
use crate::seeds;
use crate::system::System;
use crate::trace::{Episode, RunMeta, Trace, TraceWriter, SOURCE_REAL};

/// One episode from a seeded reset: `steps` steps, or fewer when the system terminates the
/// episode or its spec's episode limit truncates it.
pub fn run_episode(
    system: &'static dyn System,
    policy: &mut dyn Policy,
    run_seed: u64,
    index: u32,
    epoch: i64,
    steps: usize,
) -> Result<Episode> {
    let mut env = system.environment()?;
    run_episode_in(env.as_mut(), system, policy, run_seed, index, epoch, steps)
}

#[allow(clippy::too_many_arguments)]
/// [`run_episode`] on an environment that is already running (a bridged environment is
/// started once per recording, not once per episode).
pub fn run_episode_in(
    env: &mut dyn crate::system::Environment,
    system: &'static dyn System,
    policy: &mut dyn Policy,
    run_seed: u64,
    index: u32,
    epoch: i64,
    steps: usize,
) -> Result<Episode> {
    let reset_seed = seeds::reset_seed(run_seed, index);
    let mut obs = env.reset(reset_seed)?;
    policy.begin_episode(seeds::policy_seed(run_seed, index));
    let mut e = Episode {
        index,
        epoch,
        policy: policy.name(),
        source: SOURCE_REAL.to_string(),
        observations: Vec::with_capacity(steps + 1),
        states: Vec::with_capacity(steps + 1),
        actions: Vec::with_capacity(steps),
        rewards: Vec::with_capacity(steps),
        terminated: false,
        reset_seed: Some(reset_seed),
    };
    for _ in 0..steps {
        crate::interrupt::check()?;
        let state = env.state();
        let action = policy.act(&obs, &state)?;
        system.spec().action.check(&action).with_context(|| {
            format!(
                "{}: policy {} chose a bad action",
                system.name(),
                policy.name()
            )
        })?;
        e.observations.push(obs);
        e.states.push(state);
        let step = env.step(&action)?;
        e.actions.push(action);
        e.rewards.push(step.reward);
        obs = step.observation;
        if step.terminated {
            e.terminated = true;
            break;
        }
        if step.truncated {
            break;
        }
    }
    e.observations.push(obs);
    e.states.push(env.state());
    Ok(e)
}

/// What [`record`] runs and where it writes the trace.
pub struct RecordRequest<'a> {
    /// The real system the episodes run on.
    pub system: &'static dyn System,
    /// The policy that chooses every action.
    pub policy: &'a mut dyn Policy,
    /// Episodes to record, indexed from 0.
    pub episodes: u32,
    /// Steps per episode at most (fewer when the system terminates or truncates it).
    pub steps: usize,
    /// The run's seed, from which every episode's reset and policy seeds derive.
    pub seed: u64,
    /// Output path of the trace; `.mcap` and `.parquet` are written beside it.
    pub out: &'a Path,
}

/// Records `episodes` episodes into `out` (.mcap + .parquet), each written as soon as it ends.
pub fn record(req: RecordRequest<'_>) -> Result<(PathBuf, PathBuf)> {
    let meta = RunMeta::new(req.system, &req.policy.name(), Some(req.seed), req.steps);
    let mut writer = TraceWriter::create(req.out, meta)?;
    let mut env = req.system.environment()?;
    let mut bar = Progress::new(
        u64::from(req.episodes),
        "episodes",
        &format!("mbrl record {}", req.out.display()),
        Pace::Even,
    );
    for index in 0..req.episodes {
        let episode = run_episode_in(
            env.as_mut(),
            req.system,
            req.policy,
            req.seed,
            index,
            i64::from(index),
            req.steps,
        );
        // A stop or a failure (a full disk) keeps what is complete readable.
        let partial = writer.partial_mcap().to_path_buf();
        let kept = |e: anyhow::Error| {
            e.context(format!(
                "{}: stopped after {index} complete episode(s), kept in {} (`mbrl info --recover` reads them)",
                req.out.display(),
                partial.display()
            ))
        };
        let episode = episode.map_err(kept)?;
        writer.write_episode(&episode).map_err(kept)?;
        bar.inc();
    }
    bar.finish();
    writer.finish()
}

/// Fails unless `a` and `b` have the same full state (components and order), so that one's
/// logged states can be observed as the other.
pub fn same_state(a: &dyn System, b: &dyn System) -> Result<()> {
    if a.spec().state != b.spec().state {
        bail!(
            "{} and {} have different states ({:?} and {:?}): one cannot observe the other's episodes",
            a.name(),
            b.name(),
            a.spec().state,
            b.spec().state
        );
    }
    Ok(())
}

/// The same episodes as `to` observes them: every logged full state observed again by `to`'s
/// simulator, and every reward recomputed by `to`'s rule, as recording on `to` would have.
/// `to` must share the trace's system's state (same components, same order); the states,
/// actions and seeds are kept, and the metadata names where the episodes came from.
pub fn reobserve(trace: &Trace, to: &'static dyn System) -> Result<Trace> {
    let from = trace.meta.system;
    let Some(simulator) = to.simulator() else {
        bail!(
            "{}: only a built-in system can observe logged states again",
            to.name()
        );
    };
    same_state(from, to)?;
    let episodes = trace
        .episodes
        .iter()
        .map(|e| {
            let observations: Vec<Vec<f64>> = e
                .states
                .iter()
                .map(|s| simulator.observation_of(s))
                .collect();
            let rewards = e
                .actions
                .iter()
                .enumerate()
                .map(|(t, a)| to.reward(&observations[t], a, &observations[t + 1]))
                .collect();
            Episode {
                observations,
                rewards,
                ..e.clone()
            }
        })
        .collect();
    let mut meta = trace.meta.clone();
    meta.system = to;
    meta.extra
        .insert("observed_from".into(), from.name().to_string());
    Ok(Trace { meta, episodes })
}
