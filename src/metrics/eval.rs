//! The static-evaluation protocol: per-episode K-fold cross-validation of each model, every
//! fold scored on its training episodes, its held-out episodes and the test trace, all
//! simulated futures logged, results as a long-format metric table.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::futures::{self, Start};
use super::table::{self, MetricRow};
use super::{circular_mean, circular_r2, density_scores, mixture_circular_mean};
use crate::model::{
    self, ClipObservations, Constrained, ModelSpec, SystemModel, Transitions, WrapAngles,
};
use crate::seeds::derive_seed;
use crate::trace::futures_io::FuturesWriter;
use crate::trace::{self, Episode, ReadMode, RunMeta, Trace};

pub(crate) struct EvalRequest {
    /// The models, resolved (with their `--set` overrides) before anything is trained: a
    /// typo in the last name must not cost the first's training.
    pub models: Vec<ModelSpec>,
    pub train: PathBuf,
    pub test: Option<PathBuf>,
    /// Output folder: metrics.parquet and futures.mcap.
    pub out: PathBuf,
    /// None: one fold per episode of the training trace.
    pub folds: Option<usize>,
    pub horizon: usize,
    pub starts: usize,
    pub futures_per_start: usize,
    pub seed: u64,
    /// Refuse a request whose simulated futures are estimated to need more (bytes).
    pub max_memory: u64,
    /// Whether the simulated futures' angles are wrapped into [−π, π).
    pub wrap_angles: WrapAngles,
    /// Whether the simulated futures' bounded observables are clipped into their bounds.
    pub clip_observations: ClipObservations,
    /// Which splits' simulated futures go into futures.mcap (all are scored).
    pub log_futures: LogFutures,
    /// How a fold's fit that fails its health check is retried or kept.
    pub health: super::health::HealthPolicy,
}

/// Which scored splits keep their simulated futures in `futures.mcap`. Every split's futures
/// are simulated and scored either way; the log is for rendering and debugging, and at ~8 MB
/// per model and fold of 100 × 100 futures it dominated what `eval` wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub(crate) enum LogFutures {
    /// The split that `report static` shows: `test` when a test trace is given, else `valid`.
    #[default]
    Reported,
    /// Every scored split (`valid` and `test`).
    All,
    /// None: futures.mcap holds only its metadata.
    None,
}

impl LogFutures {
    fn logs(self, split: &str, has_test: bool) -> bool {
        match self {
            LogFutures::All => true,
            LogFutures::None => false,
            LogFutures::Reported => split == if has_test { "test" } else { "valid" },
        }
    }
}

/// Bytes the simulated futures of one scored split take while they are scored and logged:
/// every start's futures, each a path of horizon + 1 observations (a `Vec<f64>` each: its
/// values and its 24-byte header), held once as simulated and once as logged.
pub(crate) fn futures_memory(
    starts: usize,
    per_start: usize,
    horizon: usize,
    observation_dim: usize,
) -> u64 {
    let path = (horizon as u64 + 1) * (observation_dim as u64 * 8 + 24);
    2 * starts as u64 * per_start as u64 * path
}

/// What the caller's progress display is told.
pub(crate) enum EvalEvent<'a> {
    ModelStarted { model: &'a str, folds: usize },
    Epoch { epoch: usize, epochs: usize },
    FoldScored { fold: usize },
}

pub(crate) struct EvalOutcome {
    pub metrics: PathBuf,
    pub futures: PathBuf,
    pub rows: Vec<MetricRow>,
}

/// Episode groups of K folds: contiguous, sizes differing by at most one.
pub fn fold_episodes(episodes: &[u32], k: usize) -> Result<Vec<Vec<u32>>> {
    if episodes.is_empty() {
        bail!("the training trace has no episodes");
    }
    if k < 2 {
        bail!("cross-validation needs at least 2 folds, got {k}");
    }
    if k > episodes.len() {
        bail!(
            "{k} folds need at least {k} episodes, the training trace has {}",
            episodes.len()
        );
    }
    let (base, extra) = (episodes.len() / k, episodes.len() % k);
    let mut out = vec![];
    let mut at = 0;
    for f in 0..k {
        let size = base + usize::from(f < extra);
        out.push(episodes[at..at + size].to_vec());
        at += size;
    }
    Ok(out)
}

fn dataset_name(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

struct Scorer<'a> {
    system: &'static dyn crate::system::System,
    dataset: &'a str,
    names: Vec<&'a str>,
    /// Per observable: binary or categorical.
    discrete: Vec<bool>,
    /// The `angle` observables, which also get the circular R2 rows.
    angles: Vec<usize>,
    req: &'a EvalRequest,
    rows: Vec<MetricRow>,
    calibration: Vec<table::CalibrationRow>,
}

impl Scorer<'_> {
    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        model: &str,
        fold: usize,
        split: &str,
        dim: &str,
        metric: &str,
        horizon: Option<usize>,
        value: Option<f64>,
        density: &str,
    ) {
        self.rows.push(MetricRow {
            system: self.system.name().to_string(),
            dataset: self.dataset.to_string(),
            model: model.to_string(),
            fold: fold as i64,
            split: split.to_string(),
            dimension: dim.to_string(),
            metric: metric.to_string(),
            horizon: horizon.map(|h| h as i64),
            value,
            density: density.to_string(),
            note: None,
        });
    }

    /// The fold's `fit_retries` and `fit_unhealthy` rows (split `train`, dimension `all`):
    /// how many times its fit was retried, and whether it was kept though unhealthy, with
    /// what failed in the `note`. A family without a training record (ARLin) has none.
    fn push_health(&mut self, model: &str, fold: usize, health: Option<&model::FitHealth>) {
        let Some(h) = health else {
            return;
        };
        let note = h.failures();
        self.push(
            model,
            fold,
            "train",
            "all",
            "fit_retries",
            None,
            Some(h.retries() as f64),
            "none",
        );
        self.rows.last_mut().expect("a row was just pushed").note = note.clone();
        let unhealthy = if h.kept_unhealthy { 1.0 } else { 0.0 };
        self.push(
            model,
            fold,
            "train",
            "all",
            "fit_unhealthy",
            None,
            Some(unhealthy),
            "none",
        );
        self.rows.last_mut().expect("a row was just pushed").note = note;
    }

    /// Says, on the row just pushed (a KS whose value is already null for a discrete
    /// observable), why it is null. Aggregates over dimensions stay defined when some are
    /// continuous.
    fn note_undefined_ks(&mut self, dimension: usize, has_density: bool) {
        let discrete = self.discrete.get(dimension).copied().unwrap_or_else(|| {
            // `all`: undefined only when every dimension is discrete.
            self.discrete.iter().all(|&d| d)
        });
        if discrete && has_density {
            let row = self.rows.last_mut().expect("a row was just pushed");
            row.note = Some(super::KS_UNDEFINED.to_string());
        }
    }

    /// One-step metrics of `m` on `data` (and, with episodes, R2(L)/KS(L) with logged futures).
    #[allow(clippy::too_many_arguments)]
    fn score(
        &mut self,
        m: &dyn SystemModel,
        fold: usize,
        split: &str,
        data: &Transitions,
        episodes: Option<&[&Episode]>,
        futures_log: &mut FuturesWriter,
    ) -> Result<()> {
        crate::interrupt::check()?;
        let name = m.spec().name.to_string();
        let d = data.observation_dim;
        let truth = super::targets_by_dimension(data);
        let density = m.density().as_str();
        let mean = m.teacher_forced_mean(data)?;
        let r2_dims = super::r2_by_dimension(&mean, &truth);
        let predictive = m.predictive(data)?;
        let scores = predictive
            .columns()
            .map(|cols| density_scores(cols, &truth));
        if let Some(cols) = predictive.columns() {
            // A discrete column's CDF is a step function: no calibration curve to draw.
            for (j, (col, y)) in cols
                .iter()
                .zip(&truth)
                .enumerate()
                .filter(|(_, (c, _))| !c.discrete)
            {
                let mut cdf: Vec<f64> = y.iter().enumerate().map(|(i, &v)| col.cdf(i, v)).collect();
                cdf.sort_by(f64::total_cmp);
                self.calibration.push(table::CalibrationRow {
                    model: name.clone(),
                    fold: fold as i64,
                    split: split.to_string(),
                    dimension: self.names[j].to_string(),
                    sorted_cdf: cdf,
                });
            }
        }
        let dims: Vec<String> = self
            .names
            .iter()
            .map(|s| s.to_string())
            .chain(["all".to_string()])
            .collect();
        for (j, dim) in dims.into_iter().enumerate() {
            let r2v = if j < d {
                r2_dims[j]
            } else {
                r2_dims.iter().sum::<f64>() / d as f64
            };
            self.push(&name, fold, split, &dim, "r2", Some(1), Some(r2v), density);
            let s = scores
                .as_ref()
                .map(|(per, all)| if j < d { per[j] } else { *all });
            self.push(
                &name,
                fold,
                split,
                &dim,
                "lr",
                Some(1),
                s.map(|s| s.lr),
                density,
            );
            self.push(
                &name,
                fold,
                split,
                &dim,
                "or",
                Some(1),
                s.map(|s| s.or),
                density,
            );
            self.push(
                &name,
                fold,
                split,
                &dim,
                "ks",
                Some(1),
                s.and_then(|s| s.ks),
                density,
            );
            self.note_undefined_ks(j, s.is_some());
        }
        // The circular R2 of each angle, from the circular mean of the predictive mixture
        // (closed form) or, for a model without a density, its point prediction.
        for j in self.angles.clone() {
            let pred: Vec<f64> = match predictive.columns() {
                Some(cols) => (0..data.len())
                    .map(|i| mixture_circular_mean(&cols[j], i))
                    .collect(),
                None => (0..data.len()).map(|i| mean[i * d + j]).collect(),
            };
            let dim = self.names[j].to_string();
            let value = circular_r2(&pred, &truth[j]);
            self.push(
                &name,
                fold,
                split,
                &dim,
                "r2_circ",
                Some(1),
                Some(value),
                density,
            );
        }
        let Some(episodes) = episodes else {
            return Ok(());
        };
        let horizon = self.req.horizon;
        let starts: Vec<Start> = futures::pick_starts(
            episodes,
            horizon,
            self.req.starts,
            derive_seed(self.req.seed, fold as u64),
        )?;
        let per_start = if m.is_deterministic() {
            1
        } else {
            self.req.futures_per_start
        };
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(self.req.seed, 1000 + fold as u64));
        let system = self.system;
        let wrapped = Constrained::new(m, system, self.req.wrap_angles)
            .clipped(system, self.req.clip_observations);
        let sims = futures::simulate(&wrapped, episodes, &starts, per_start, horizon, &mut rng)?;
        let h = futures::score(episodes, &starts, &sims, horizon);
        // R2(L) of each angle the short way round, from the circular mean of its futures.
        let circular_l: Vec<(usize, f64)> = self
            .angles
            .iter()
            .map(|&j| {
                let truth: Vec<f64> = starts
                    .iter()
                    .map(|&(e, st)| episodes[e].observations[st + horizon][j])
                    .collect();
                let pred: Vec<f64> = sims
                    .iter()
                    .map(|fs| circular_mean(fs.iter().map(|f| f[horizon][j])))
                    .collect();
                (j, circular_r2(&pred, &truth))
            })
            .collect();
        if self.req.log_futures.logs(split, self.req.test.is_some()) {
            for f in
                futures::to_logged(&name, fold as u32, split, episodes, &starts, &sims, horizon)
            {
                futures_log.write(&f)?;
            }
            futures_log.flush()?;
        }
        let dims: Vec<String> = self
            .names
            .iter()
            .map(|s| s.to_string())
            .chain(["all".to_string()])
            .collect();
        // KS(L) per dimension, then `all` over the continuous dimensions only.
        let ks_l: Option<Vec<Option<f64>>> = h.ks.as_ref().map(|v| {
            let kept: Vec<f64> = (0..d)
                .filter(|&k| !self.discrete[k])
                .map(|k| v[k])
                .collect();
            (0..d)
                .map(|k| (!self.discrete[k]).then_some(v[k]))
                .chain([(!kept.is_empty()).then(|| kept.iter().sum::<f64>() / kept.len() as f64)])
                .collect()
        });
        for (j, dim) in dims.into_iter().enumerate() {
            let pick = |v: &Vec<f64>| {
                if j < d {
                    v[j]
                } else {
                    v.iter().sum::<f64>() / d as f64
                }
            };
            self.push(
                &name,
                fold,
                split,
                &dim,
                "r2_L",
                Some(horizon),
                Some(pick(&h.r2)),
                density,
            );
            self.push(
                &name,
                fold,
                split,
                &dim,
                "ks_L",
                Some(horizon),
                ks_l.as_ref().and_then(|v| v[j]),
                density,
            );
            self.note_undefined_ks(j, h.ks.is_some());
        }
        for (j, value) in circular_l {
            let dim = self.names[j].to_string();
            self.push(
                &name,
                fold,
                split,
                &dim,
                "r2_circ_L",
                Some(horizon),
                Some(value),
                density,
            );
        }
        Ok(())
    }
}

fn subset<'a>(trace: &'a Trace, episodes: &[u32]) -> Vec<&'a Episode> {
    trace
        .episodes
        .iter()
        .filter(|e| episodes.contains(&e.index))
        .collect()
}

pub(crate) fn run(
    req: &EvalRequest,
    progress: &mut dyn FnMut(EvalEvent<'_>),
) -> Result<EvalOutcome> {
    if req.models.is_empty() {
        bail!("--models names no model");
    }
    if req.horizon == 0 || req.starts == 0 || req.futures_per_start == 0 {
        bail!("--horizon, --starts and --futures must be at least 1");
    }
    let specs = &req.models;
    let train_trace = trace::read_trace(&req.train, ReadMode::Strict)?;
    let train_data =
        Transitions::from_trace(&train_trace).with_context(|| req.train.display().to_string())?;
    let test = match &req.test {
        Some(p) => {
            let t = trace::read_trace_of(p, train_trace.meta.system.name(), ReadMode::Strict)?;
            let data = Transitions::from_trace(&t)
                .with_context(|| format!("{}: empty test trace", p.display()))?;
            Some((t, data))
        }
        None => None,
    };
    let need = futures_memory(
        req.starts,
        req.futures_per_start,
        req.horizon,
        train_data.observation_dim,
    );
    if need > req.max_memory {
        bail!(
            "--starts {} × --futures {} × --horizon {} would hold about {} of simulated futures, over --max-memory {}",
            req.starts,
            req.futures_per_start,
            req.horizon,
            crate::stats::size_text(need),
            crate::stats::size_text(req.max_memory)
        );
    }
    let episodes = train_data.episodes();
    let k = req.folds.unwrap_or(episodes.len());
    let folds = fold_episodes(&episodes, k).with_context(|| req.train.display().to_string())?;
    // Every fold trains on all but its held-out episodes: bound the fit by the whole trace.
    for spec in specs {
        model::check_fit_memory(
            spec,
            train_data.len(),
            train_data.observation_dim + train_data.action_dim,
            train_data.observation_dim,
            k,
            req.max_memory,
        )?;
    }
    std::fs::create_dir_all(&req.out)
        .with_context(|| format!("{}: cannot create", req.out.display()))?;
    let metrics_path = req.out.join("metrics.parquet");
    let futures_path = req.out.join("futures.mcap");
    let system = train_trace.system();
    let mut meta = RunMeta::new(system, "futures", Some(req.seed), req.horizon);
    meta.extra
        .insert("train".into(), req.train.display().to_string());
    if let Some(test) = &req.test {
        meta.extra.insert("test".into(), test.display().to_string());
    }
    let names: Vec<String> = specs.iter().map(|s| s.name.to_string()).collect();
    meta.extra.insert("models".into(), names.join(","));
    let mut futures_log = FuturesWriter::create(&futures_path, system, &meta)?;
    let dataset = dataset_name(&req.train);
    let mut scorer = Scorer {
        system,
        dataset: &dataset,
        names: system.spec().observation_names(),
        discrete: system
            .spec()
            .observables
            .iter()
            .map(|o| o.kind.is_discrete())
            .collect(),
        angles: system.spec().angle_dimensions(),
        req,
        rows: vec![],
        calibration: vec![],
    };

    for spec in specs {
        let name = spec.name.to_string();
        progress(EvalEvent::ModelStarted {
            model: &name,
            folds: k,
        });
        let fold_train: Vec<Transitions> = folds
            .iter()
            .map(|held| train_data.select(&train_data.rows_of_episodes(held, false)))
            .collect();
        let seeds: Vec<u64> = (0..k).map(|f| derive_seed(req.seed, f as u64)).collect();
        let started = Instant::now();
        let mut epoch_report = |p: model::engine::EpochProgress<'_>| {
            progress(EvalEvent::Epoch {
                epoch: p.epoch + 1,
                epochs: p.epochs,
            })
        };
        let models = super::health::fit_checked(
            spec,
            &fold_train,
            &seeds,
            &model::TrainOptions::default(),
            req.health,
            &|f| format!("fold {f}"),
            &mut epoch_report,
        )
        .with_context(|| format!("{}: training {name}", req.train.display()))?;
        let train_s = started.elapsed().as_secs_f64() / k as f64;
        for (f, (m, held)) in models.iter().zip(&folds).enumerate() {
            let scoring = Instant::now();
            scorer.score(
                m.as_ref(),
                f,
                "train",
                &fold_train[f],
                None,
                &mut futures_log,
            )?;
            let valid = train_data.select(&train_data.rows_of_episodes(held, true));
            scorer.score(
                m.as_ref(),
                f,
                "valid",
                &valid,
                Some(&subset(&train_trace, held)),
                &mut futures_log,
            )?;
            if let Some((t, data)) = &test {
                let all: Vec<&Episode> = t.episodes.iter().collect();
                scorer.score(m.as_ref(), f, "test", data, Some(&all), &mut futures_log)?;
            }
            let test_s = scoring.elapsed().as_secs_f64();
            scorer.push(
                &name,
                f,
                "train",
                "all",
                "train_s",
                None,
                Some(train_s),
                "none",
            );
            scorer.push(
                &name,
                f,
                "valid",
                "all",
                "test_s",
                None,
                Some(test_s),
                "none",
            );
            scorer.push_health(&name, f, m.training().and_then(|t| t.health.as_ref()));
            progress(EvalEvent::FoldScored { fold: f });
        }
    }
    // Written once every model is scored: a stopped or failed evaluation leaves the previous
    // tables of this folder as they were, never a table of fewer models in their place.
    table::write(&scorer.rows, &metrics_path)?;
    table::write_calibration(&scorer.calibration, &req.out.join("calibration.parquet"))?;
    futures_log.finish()?;
    Ok(EvalOutcome {
        metrics: metrics_path,
        futures: futures_path,
        rows: scorer.rows,
    })
}
