//! Long-horizon metrics R2(L) and KS(L) from futures simulated by a model along recorded
//! actions, all starts and futures advanced together in one batched call per horizon step;
//! and simulating (and logging) the futures a figure needs that `eval` did not log.

use anyhow::{bail, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{ks_statistic, r2};
use std::path::{Path, PathBuf};

use crate::model::Dynamics;
use crate::system::System;
use crate::trace::futures_io::{FuturesWriter, LoggedFuture};
use crate::trace::{Episode, RunMeta};

/// A start position: (index into the episode slice, step).
pub(crate) type Start = (usize, usize);

/// `count` start positions drawn (seeded, without replacement) among the steps that have at
/// least `horizon` steps left in their episode.
pub(crate) fn pick_starts(
    episodes: &[&Episode],
    horizon: usize,
    count: usize,
    seed: u64,
) -> Result<Vec<Start>> {
    let mut candidates: Vec<Start> = episodes
        .iter()
        .enumerate()
        .flat_map(|(e, ep)| (0..(ep.steps() + 1).saturating_sub(horizon)).map(move |s| (e, s)))
        .collect();
    if candidates.is_empty() {
        bail!("no step has {horizon} steps left in its episode (episodes are too short for the horizon)");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    candidates.shuffle(&mut rng);
    candidates.truncate(count);
    candidates.sort_unstable();
    Ok(candidates)
}

/// Futures of every start, `per_start` each (1 for deterministic models), the model's draws
/// taken from `rng`: returns `[start][future][h]` observations, h = 0..=horizon.
pub(crate) fn simulate(
    model: &dyn Dynamics,
    episodes: &[&Episode],
    starts: &[Start],
    per_start: usize,
    horizon: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Vec<Vec<Vec<f64>>>>> {
    let d = model.observation_dim();
    let rows = starts.len() * per_start;
    let mut obs: Vec<f64> = Vec::with_capacity(rows * d);
    for &(e, s) in starts {
        for _ in 0..per_start {
            obs.extend_from_slice(&episodes[e].observations[s]);
        }
    }
    let mut paths: Vec<Vec<Vec<Vec<f64>>>> =
        vec![vec![Vec::with_capacity(horizon + 1); per_start]; starts.len()];
    let record = |paths: &mut Vec<Vec<Vec<Vec<f64>>>>, obs: &[f64]| {
        for (i, start) in paths.iter_mut().enumerate() {
            for (k, future) in start.iter_mut().enumerate() {
                let r = i * per_start + k;
                future.push(obs[r * d..(r + 1) * d].to_vec());
            }
        }
    };
    record(&mut paths, &obs);
    for h in 0..horizon {
        let actions: Vec<f64> = starts
            .iter()
            .flat_map(|&(e, s)| {
                std::iter::repeat_n(&episodes[e].actions[s + h], per_start)
                    .flatten()
                    .copied()
            })
            .collect();
        obs = model.step(&obs, &actions, rng)?;
        record(&mut paths, &obs);
    }
    Ok(paths)
}

/// R2(L) and KS(L) per dimension from futures; KS(L) is None for a single future per start.
pub(crate) struct HorizonScores {
    pub r2: Vec<f64>,
    pub ks: Option<Vec<f64>>,
}

pub(crate) fn score(
    episodes: &[&Episode],
    starts: &[Start],
    futures: &[Vec<Vec<Vec<f64>>>],
    horizon: usize,
) -> HorizonScores {
    let d = episodes[0].observations[0].len();
    let per_start = futures[0].len();
    let mut r2s = Vec::with_capacity(d);
    let mut kss = Vec::with_capacity(d);
    for j in 0..d {
        let truth: Vec<f64> = starts
            .iter()
            .map(|&(e, s)| episodes[e].observations[s + horizon][j])
            .collect();
        let mean: Vec<f64> = futures
            .iter()
            .map(|fs| fs.iter().map(|f| f[horizon][j]).sum::<f64>() / per_start as f64)
            .collect();
        r2s.push(r2(&mean, &truth));
        let below: Vec<f64> = futures
            .iter()
            .zip(&truth)
            .map(|(fs, t)| {
                fs.iter().filter(|f| f[horizon][j] < *t).count() as f64 / per_start as f64
            })
            .collect();
        kss.push(ks_statistic(below));
    }
    HorizonScores {
        r2: r2s,
        ks: (per_start > 1).then_some(kss),
    }
}

/// The futures of one scoring as loggable records.
pub(crate) fn to_logged(
    model: &str,
    fold: u32,
    split: &str,
    episodes: &[&Episode],
    starts: &[Start],
    futures: &[Vec<Vec<Vec<f64>>>],
    horizon: usize,
) -> Vec<LoggedFuture> {
    let mut out = Vec::with_capacity(futures.len() * futures[0].len());
    for (&(e, s), fs) in starts.iter().zip(futures) {
        for (k, f) in fs.iter().enumerate() {
            out.push(LoggedFuture {
                model: model.to_string(),
                fold,
                split: split.to_string(),
                start_episode: episodes[e].index,
                start_step: s as u32,
                index: k as u32,
                observations: f.clone(),
                actions: episodes[e].actions[s..s + horizon].to_vec(),
            });
        }
    }
    out
}

/// Futures to simulate from one start with saved models, for the models that have none
/// logged there.
pub(crate) struct MissingFutures<'a> {
    /// The trace the episode comes from (named in the log's metadata).
    pub trace: &'a Path,
    pub system: &'static dyn System,
    pub episode: &'a Episode,
    pub start: usize,
    /// Model names (as in the metric tables) whose futures are missing.
    pub models: &'a [&'a str],
    /// Saved models; those whose name is not in `models` are skipped.
    pub model_files: &'a [PathBuf],
    pub horizon: usize,
    /// Futures per start of a stochastic model (1 for a deterministic one).
    pub per_start: usize,
    /// The split the futures are logged under.
    pub split: &'a str,
    /// The futures MCAP written.
    pub log: &'a Path,
}

/// Simulates the missing futures with every matching model file (the model's draws seeded
/// by 0) and logs them to `req.log`; returns them.
pub(crate) fn simulate_missing(req: &MissingFutures<'_>) -> Result<Vec<LoggedFuture>> {
    if req.start + req.horizon > req.episode.steps() {
        bail!(
            "--start {} leaves fewer than --horizon {} steps in episode {}",
            req.start,
            req.horizon,
            req.episode.index
        );
    }
    let mut meta = RunMeta::new(req.system, "futures", None, req.horizon);
    meta.extra
        .insert("train".into(), req.trace.display().to_string());
    let mut log = FuturesWriter::create(req.log, req.system, &meta)?;
    let mut simulated = vec![];
    for path in req.model_files {
        let m = crate::model::load(path)?;
        let name = m.spec().name.to_string();
        if !req.models.contains(&name.as_str()) {
            continue;
        }
        if m.system().name() != req.system.name() {
            bail!(
                "{}: a model of {}, the trace is {}",
                path.display(),
                m.system().name(),
                req.system.name()
            );
        }
        let per_start = if m.is_deterministic() {
            1
        } else {
            req.per_start
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        // As `eval` simulates by default: a logged system's angles wrapped.
        let wrapped =
            crate::model::Constrained::new(m.as_ref(), req.system, crate::model::WrapAngles::Auto);
        let sims = simulate(
            &wrapped,
            &[req.episode],
            &[(0, req.start)],
            per_start,
            req.horizon,
            &mut rng,
        )?;
        for f in to_logged(
            &name,
            0,
            req.split,
            &[req.episode],
            &[(0, req.start)],
            &sims,
            req.horizon,
        ) {
            log.write(&f)?;
            simulated.push(f);
        }
    }
    log.finish()?;
    Ok(simulated)
}
