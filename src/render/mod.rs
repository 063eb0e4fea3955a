//! Rerun recordings (`.rrd` files) of what the other stages logged: a trace as the moving
//! system with its signals, and loop learning curves.
//!
//! Entity paths are a documented interface (the tests check them with the `rerun` CLI):
//! - `render trace`: `<system>/links` (the system's sketch as a line strip, e.g. the acrobot's
//!   two links), `observation/<name>`, `action/<input>` (the applied input), `reward`,
//!   `episode` (scalars); timeline `step` (row in the trace).
//! - `render loop`: `curves/<run>/seed_<s>` (MR per epoch), `curves/<run>/mean` (5-epoch
//!   centred running mean over seeds), and, for systems with reference scores,
//!   `curves/reference/mar_opt` and `.../mar_ran`; timeline `epoch`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::mbrl_loop::{read_config, read_run_rows};
use crate::metrics::futures::MissingFutures;
use crate::system::System;
use crate::trace::{self, futures_io, Episode, ReadMode, Trace};

/// The parts of Rerun's SDK the renders use, from the SDK's own crates (Cargo.toml says why
/// not the `rerun` crate); the recordings are the same.
mod rerun {
    pub(super) use re_sdk::log::TimeColumn;
    pub(super) use re_sdk::{RecordingStream, RecordingStreamBuilder};
    pub(super) use re_sdk_types::archetypes::{
        BarChart, LineStrips2D, Points2D, Scalars, SeriesLines,
    };
}

/// A recording being saved: rerun writes the temporary file of a locked
/// `output::Pending`, which replaces `out` only once the recording is flushed.
struct Recording {
    stream: rerun::RecordingStream,
    pending: crate::output::Pending,
    _lock: crate::output::Lock,
}

impl std::ops::Deref for Recording {
    type Target = rerun::RecordingStream;
    fn deref(&self) -> &rerun::RecordingStream {
        &self.stream
    }
}

fn recording(out: &Path) -> Result<Recording> {
    let pending = crate::output::Pending::begin(out)?;
    let lock = crate::output::Lock::acquire(pending.target())?;
    pending.remove_stale(|_| false);
    let stream = rerun::RecordingStreamBuilder::new("mbrl")
        .save(pending.temp())
        .with_context(|| format!("{}: cannot create recording", out.display()))?;
    Ok(Recording {
        stream,
        pending,
        _lock: lock,
    })
}

fn finish(rec: Recording, out: &Path) -> Result<()> {
    rec.stream
        .flush_blocking()
        .with_context(|| format!("{}: cannot flush recording", out.display()))?;
    drop(rec.stream);
    rec.pending.commit()?;
    Ok(())
}

/// Episodes to draw from a trace file, or from a futures file (each future an episode).
fn episodes_of(path: &Path) -> Result<(&'static dyn System, Vec<Episode>)> {
    let as_trace = trace::read_trace(path, ReadMode::Strict);
    let futures = match &as_trace {
        Err(_) if path.extension().is_some_and(|e| e == "mcap") => futures_io::read(path).ok(),
        _ => None,
    };
    if let Some((meta, futures)) = futures {
        let system = meta.system;
        let episodes = futures
            .into_iter()
            .enumerate()
            .map(|(i, f)| {
                let rewards = f
                    .observations
                    .windows(2)
                    .zip(&f.actions)
                    .map(|(o, a)| system.reward(&o[0], a, &o[1]))
                    .collect();
                trace::episode_from_observations(
                    system,
                    i as u32,
                    i64::from(f.fold),
                    &format!("replay ep{} t{}", f.start_episode, f.start_step),
                    &format!("model:{}", f.model),
                    f.observations,
                    f.actions,
                    rewards,
                    false,
                )
            })
            .collect();
        return Ok((system, episodes));
    }
    let t: Trace = as_trace?;
    Ok((t.system(), t.episodes))
}

/// Sends one whole scalar series to `entity`: its values at sequence `times` on `timeline`,
/// as one chunk (rerun's columnar path: no per-row call, and no wall-clock timeline beside
/// the data's own, so the same data give the same recording).
fn send_scalars(
    rec: &rerun::RecordingStream,
    entity: &str,
    timeline: &'static str,
    times: Vec<i64>,
    values: Vec<f64>,
) -> Result<()> {
    // An entity with no rows is left out, as the row-by-row log left it out.
    if times.is_empty() {
        return Ok(());
    }
    rec.send_columns(
        entity,
        [rerun::TimeColumn::new_sequence(timeline, times)],
        rerun::Scalars::new(values).columns_of_unit_batches()?,
    )?;
    Ok(())
}

/// One scalar series being gathered: (time, value) pairs, sent whole by [`send_scalars`].
#[derive(Default)]
struct Series {
    times: Vec<i64>,
    values: Vec<f64>,
}

impl Series {
    fn push(&mut self, time: i64, value: f64) {
        self.times.push(time);
        self.values.push(value);
    }
    fn send(
        self,
        rec: &rerun::RecordingStream,
        entity: &str,
        timeline: &'static str,
    ) -> Result<()> {
        send_scalars(rec, entity, timeline, self.times, self.values)
    }
}

/// Renders a trace (or the futures of a futures file) into `out`; returns the rows drawn.
/// Each episode's signals are sent as one column per entity on the `step` timeline (a
/// row's position in the drawn episodes); a stop comes between two episodes.
pub fn render_trace(path: &Path, out: &Path, max_episodes: Option<usize>) -> Result<usize> {
    let (system, episodes) = episodes_of(path)?;
    let spec = system.spec();
    let names = spec.observation_names();
    let inputs = spec.action.names();
    if episodes.is_empty() {
        bail!("{}: no episodes to draw", path.display());
    }
    let sketch_path = format!("{}/links", system.name());
    let rec = recording(out)?;
    let mut row = 0i64;
    for e in episodes.iter().take(max_episodes.unwrap_or(usize::MAX)) {
        crate::interrupt::check()?;
        let mut observations: Vec<Series> = names.iter().map(|_| Series::default()).collect();
        let mut actions: Vec<Series> = inputs.iter().map(|_| Series::default()).collect();
        let (mut episode, mut reward) = (Series::default(), Series::default());
        let (mut sketch_times, mut sketches) = (vec![], vec![]);
        for (t, obs) in e.observations.iter().enumerate() {
            let sketch = system.sketch(&e.states[t]);
            if !sketch.is_empty() {
                sketch_times.push(row);
                sketches.push(sketch);
            }
            for (series, v) in observations.iter_mut().zip(obs) {
                series.push(row, *v);
            }
            episode.push(row, f64::from(e.index));
            if let (Some(a), Some(r)) = (e.actions.get(t), e.rewards.get(t)) {
                for (series, v) in actions.iter_mut().zip(spec.action.applied(a)) {
                    series.push(row, v);
                }
                reward.push(row, *r);
            }
            row += 1;
        }
        if !sketches.is_empty() {
            rec.send_columns(
                sketch_path.as_str(),
                [rerun::TimeColumn::new_sequence("step", sketch_times)],
                rerun::LineStrips2D::new(sketches).columns_of_unit_batches()?,
            )?;
        }
        for (name, series) in names.iter().zip(observations) {
            series.send(&rec, &format!("observation/{name}"), "step")?;
        }
        episode.send(&rec, "episode", "step")?;
        for (input, series) in inputs.iter().zip(actions) {
            series.send(&rec, &format!("action/{input}"), "step")?;
        }
        reward.send(&rec, "reward", "step")?;
    }
    finish(rec, out)?;
    Ok(row as usize)
}

fn run_label(run: &Path) -> String {
    run.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into())
}

/// Renders the learning curves of loop runs into `out`; returns the number of runs.
pub fn render_loop(runs: &[PathBuf], out: &Path) -> Result<usize> {
    if runs.is_empty() {
        bail!("no run folder given");
    }
    let rec = recording(out)?;
    let mut max_epoch = 0;
    let mut reference = None;
    for run in runs {
        let config = read_config(run)?;
        reference = reference.or(crate::system::reference_scores(&config.system)?);
        let rows = read_run_rows(run, &config.seeds)?;
        if rows.is_empty() {
            bail!("{}: no finished epochs", run.display());
        }
        let label = format!(
            "{}_{}_{}",
            run_label(run),
            crate::model::file_stem(&config.model),
            config.system
        );
        for &seed in &config.seeds {
            let mut curve = Series::default();
            for r in rows.iter().filter(|r| r.seed == seed) {
                curve.push(r.epoch as i64, r.mean_reward);
            }
            curve.send(&rec, &format!("curves/{label}/seed_{seed}"), "epoch")?;
        }
        let epochs = rows.iter().map(|r| r.epoch).max().unwrap_or(0);
        max_epoch = max_epoch.max(epochs);
        let mean: Vec<f64> = (1..=epochs)
            .map(|e| {
                let v: Vec<f64> = rows
                    .iter()
                    .filter(|r| r.epoch == e)
                    .map(|r| r.mean_reward)
                    .collect();
                v.iter().sum::<f64>() / v.len().max(1) as f64
            })
            .collect();
        let smooth = crate::stats::five_epoch_mean(&mean);
        let times = (1..=smooth.len() as i64).collect();
        send_scalars(
            &rec,
            &format!("curves/{label}/mean"),
            "epoch",
            times,
            smooth,
        )?;
    }
    if let Some(r) = reference {
        let epochs: Vec<i64> = (1..=max_epoch as i64).collect();
        let flat = |v: f64| vec![v; epochs.len()];
        let opt = flat(r.mar_optimum);
        send_scalars(
            &rec,
            "curves/reference/mar_opt",
            "epoch",
            epochs.clone(),
            opt,
        )?;
        let ran = flat(r.mar_random);
        send_scalars(&rec, "curves/reference/mar_ran", "epoch", epochs, ran)?;
    }
    finish(rec, out)?;
    Ok(runs.len())
}

/// What `render futures` draws: the logged futures of `models` from one start position.
pub struct FuturesRequest<'a> {
    /// The trace the futures start from (its recorded past and future are drawn too).
    pub trace: &'a Path,
    /// Futures logged by `mbrl eval`, if any.
    pub futures: Option<&'a Path>,
    /// Names of the models whose futures are drawn, as the eval named them.
    pub models: &'a [String],
    /// Saved models (`mbrl train` files) that simulate the futures of any listed model whose
    /// futures are not logged; what they simulate is logged to OUT.futures.mcap.
    pub model_files: &'a [PathBuf],
    /// Horizon of simulated futures.
    pub horizon: usize,
    /// The start position; None: the first start logged for the first model.
    pub at: Option<(u32, usize)>,
    /// At most this many futures drawn per model.
    pub count: usize,
    /// Split the futures were scored on (`valid`, `test`, …); None: any.
    pub split: Option<&'a str>,
    /// The rerun recording written.
    pub out: &'a Path,
}

const PAST: [u8; 4] = [220, 40, 40, 255];
const FUTURE_TRUTH: [u8; 4] = [20, 20, 20, 255];
const SIMULATED: [u8; 4] = [255, 140, 0, 90];

/// The paper's "simulated futures" figure: per model and observable, the recorded past (red)
/// and future (black), the model's futures from the start (orange, translucent) and a
/// histogram of their values at the horizon. Entities: `futures/<model>/<obs>/past`,
/// `.../truth`, `.../future_<k>`, `.../histogram`; timeline `step`. Returns futures drawn.
pub fn render_futures(req: &FuturesRequest<'_>) -> Result<usize> {
    let t = trace::read_trace(req.trace, ReadMode::Strict)?;
    let system = t.system();
    let (mut logged, futures_system) = match req.futures {
        Some(path) => {
            let (meta, logged) = futures_io::read(path)?;
            (logged, Some((path.to_path_buf(), meta.system.name())))
        }
        None => (vec![], None),
    };
    if let Some((path, sys)) = &futures_system {
        if *sys != system.name() {
            bail!(
                "{}: futures of {sys}, the trace is {}",
                path.display(),
                system.name()
            );
        }
    }
    let (episode_index, start) = match req.at {
        Some(at) => at,
        None => logged
            .iter()
            .find(|f| req.models.first() == Some(&f.model) && req.split.is_none_or(|s| f.split == s))
            .map(|f| (f.start_episode, f.start_step as usize))
            .context("give --episode and --start: no logged futures of the first model to take the start from")?,
    };
    let episode = t
        .episodes
        .iter()
        .find(|e| e.index == episode_index)
        .with_context(|| format!("{}: no episode {episode_index}", req.trace.display()))?;
    if start >= episode.rows() {
        bail!(
            "--start {start} is beyond episode {episode_index} ({} rows)",
            episode.rows()
        );
    }
    // Simulate (and log) the futures that were not logged, with the given model files.
    let is_logged = |name: &str, logged: &[futures_io::LoggedFuture]| {
        logged.iter().any(|f| {
            f.model == name
                && f.start_episode == episode_index
                && f.start_step as usize == start
                && req.split.is_none_or(|s| f.split == s)
        })
    };
    let missing: Vec<&str> = req
        .models
        .iter()
        .map(String::as_str)
        .filter(|m| !is_logged(m, &logged))
        .collect();
    if !missing.is_empty() && !req.model_files.is_empty() {
        let simulated = crate::metrics::futures::simulate_missing(&MissingFutures {
            trace: req.trace,
            system,
            episode,
            start,
            models: &missing,
            model_files: req.model_files,
            horizon: req.horizon,
            per_start: req.count,
            split: req.split.unwrap_or("valid"),
            log: &out_futures_path(req.out),
        })?;
        logged.extend(simulated);
    }
    let rec = recording(req.out)?;
    let names = system.spec().observation_names();
    let mut drawn = 0;
    for model in req.models {
        crate::interrupt::check()?;
        let mine: Vec<_> = logged
            .iter()
            .filter(|f| {
                &f.model == model
                    && f.start_episode == episode_index
                    && f.start_step as usize == start
                    && req.split.is_none_or(|s| f.split == s)
            })
            .take(req.count)
            .collect();
        if mine.is_empty() {
            bail!(
                "no futures of {model} from episode {episode_index} step {start}: eval logs futures only from its sampled starts; pick one it logged or give --model-files to simulate them"
            );
        }
        let horizon = mine[0].actions.len();
        let key = crate::model::file_stem(model);
        for (j, name) in names.iter().enumerate() {
            let base = format!("futures/{key}/{name}");
            rec.log_static(
                format!("{base}/past"),
                &rerun::SeriesLines::new().with_colors([PAST]),
            )?;
            rec.log_static(
                format!("{base}/truth"),
                &rerun::SeriesLines::new().with_colors([FUTURE_TRUTH]),
            )?;
            let (mut past, mut truth) = (Series::default(), Series::default());
            for (s, obs) in episode.observations.iter().enumerate() {
                if s <= start {
                    past.push(s as i64, obs[j]);
                }
                // The truth line starts where the past ends.
                if s >= start {
                    truth.push(s as i64, obs[j]);
                }
            }
            past.send(&rec, &format!("{base}/past"), "step")?;
            truth.send(&rec, &format!("{base}/truth"), "step")?;
            for (k, f) in mine.iter().enumerate() {
                let entity = format!("{base}/future_{k}");
                rec.log_static(
                    entity.as_str(),
                    &rerun::SeriesLines::new().with_colors([SIMULATED]),
                )?;
                let times = (start as i64..).take(f.observations.len()).collect();
                let values = f.observations.iter().map(|o| o[j]).collect();
                send_scalars(&rec, &entity, "step", times, values)?;
            }
            let values: Vec<f64> = mine.iter().map(|f| f.observations[horizon][j]).collect();
            let counts = histogram(&values, 20);
            rec.log_static(format!("{base}/histogram"), &rerun::BarChart::new(counts))?;
        }
        drawn += mine.len();
    }
    finish(rec, req.out)?;
    Ok(drawn)
}

/// Counts of `values` in `bins` equal-width bins over their range.
pub fn histogram(values: &[f64], bins: usize) -> Vec<f64> {
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let mut counts = vec![0.0; bins];
    let width = (hi - lo).max(1e-12) / bins as f64;
    for v in values {
        counts[(((v - lo) / width) as usize).min(bins - 1)] += 1.0;
    }
    counts
}

/// The KS debugging plot: per model and dimension, the sorted model CDF values at the truth
/// (pooled over folds of `split`) against the uniform quantiles, with the diagonal and the
/// KS value. Entities `calibration/<model>/<dim>/{points, diagonal}`. Returns plots drawn.
pub fn render_calibration(report: &Path, split: &str, out: &Path) -> Result<usize> {
    let rows = crate::metrics::table::read_calibration(&report.join("calibration.parquet"))?;
    let mut groups: Vec<((String, String), Vec<f64>)> = vec![];
    for r in rows.into_iter().filter(|r| r.split == split) {
        let key = (r.model.clone(), r.dimension.clone());
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.extend(r.sorted_cdf),
            None => groups.push((key, r.sorted_cdf)),
        }
    }
    if groups.is_empty() {
        bail!(
            "{}: no calibration data for split '{split}' (deterministic models have none)",
            report.display()
        );
    }
    let rec = recording(out)?;
    for ((model, dim), mut values) in groups.iter().cloned() {
        values.sort_by(f64::total_cmp);
        let n = values.len() as f64;
        let points: Vec<[f32; 2]> = values
            .iter()
            .enumerate()
            .map(|(i, &f)| [((i + 1) as f64 / n) as f32, f as f32])
            .collect();
        let ks = crate::metrics::ks_statistic(values);
        let base = format!("calibration/{}/{dim}", crate::model::file_stem(&model));
        rec.log_static(
            format!("{base}/points"),
            &rerun::Points2D::new(points)
                .with_radii([0.004])
                .with_colors([SIMULATED]),
        )?;
        rec.log_static(
            format!("{base}/diagonal"),
            &rerun::LineStrips2D::new([[[0.0f32, 0.0], [1.0, 1.0]]])
                .with_colors([FUTURE_TRUTH])
                .with_labels([format!("{model} {dim}: KS = {ks:.4}")]),
        )?;
    }
    finish(rec, out)?;
    Ok(groups.len())
}

/// Where `render futures` logs the futures it simulated itself: OUT.futures.mcap.
pub fn out_futures_path(out: &Path) -> PathBuf {
    out.with_extension("futures.mcap")
}
