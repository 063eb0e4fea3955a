//! Long-horizon metrics R2(L) and KS(L) from futures simulated by a model along recorded
//! actions, all starts and futures advanced together in one batched call per horizon step.

use anyhow::{bail, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{ks_statistic, r2};
use crate::model::SystemModel;
use crate::trace::futures_io::LoggedFuture;
use crate::trace::Episode;

/// A start position: (index into the episode slice, step).
pub type Start = (usize, usize);

/// `count` start positions drawn (seeded, without replacement) among the steps that have at
/// least `horizon` steps left in their episode.
pub fn pick_starts(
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

/// Futures of every start, `per_start` each (1 for deterministic models): returns
/// `[start][future][h]` observations, h = 0..=horizon.
pub fn simulate(
    model: &dyn SystemModel,
    episodes: &[&Episode],
    starts: &[Start],
    per_start: usize,
    horizon: usize,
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
        obs = if model.is_deterministic() {
            model.predict_mean(&obs, &actions)?
        } else {
            model.sample(&obs, &actions)?
        };
        record(&mut paths, &obs);
    }
    Ok(paths)
}

/// R2(L) and KS(L) per dimension from futures; KS(L) is None for a single future per start.
pub struct HorizonScores {
    pub r2: Vec<f64>,
    pub ks: Option<Vec<f64>>,
}

pub fn score(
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
pub fn to_logged(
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
