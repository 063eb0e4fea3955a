//! `mbrl bench loop-ab`: the offline A/B that isolates the model from the MBRL loop.
//!
//! Table 3 scores what a planner earns with each epoch's model, so a model setting is judged
//! here the same way, on data the loop really collected: at each chosen epoch E of one seed
//! of a finished (or running) loop run, every candidate is fitted on exactly the transitions
//! that epoch's fit saw (episodes 1..E−1) and then plans N episodes on the true system with
//! the run's planner. Every candidate plans from the same resets with the same planner and
//! model-draw seeds, so the differences between candidates are paired, episode by episode.
//!
//! The first fit of a candidate uses the loop's own fit seed, so the candidate that is the
//! run's model gives the model the loop planned with; each (candidate, epoch) also replans
//! the loop's own episode E (its reset and planner seeds), which for that candidate must
//! reproduce the reward the run recorded, bit for bit: the check that the A/B measures the
//! loop and nothing else.
//!
//! A fit is a draw too: the same data and model with another seed (or only another
//! validation split) plans measurably differently, so each candidate is fitted `fits` times
//! (fit k has its own seed, the same for every candidate) and every fit plans the same
//! episodes. The paired difference of two candidates is then a mean over fits of their
//! per-fit mean differences, and its CI is over those (Student t, fits − 1 degrees of
//! freedom): a CI over episodes alone would hold the fits fixed and be too narrow. With one
//! fit the table says that its CIs are over episodes.
//!
//! Everything measured goes to `OUT/episodes.parquet` after each fit, and a killed A/B
//! continues where it stopped; `OUT/summary.md` is the table with paired 90 % CIs.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use crate::mbrl_loop::{self, epoch_model_name, read_config, seed_dir, WarmStart};
use crate::model::{self, Constrained, ModelSpec, Transitions};
use crate::planning::Planner;
use crate::rollout::run_episode;
use crate::seeds::derive_seed;
use crate::trace::{ReadMode, Trace};

/// The loop options a candidate may carry beside its model's `KEY=VALUE` overrides.
const WARM_KEYS: [&str; 3] = ["warm_start", "warm_start_lr", "warm_start_from"];

/// One model setting under test: a label, a model name with overrides, and optionally the
/// loop's warm start (whose chain of fits the A/B builds on the run's own data).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Candidate {
    pub label: String,
    /// As the user wrote it (kept in the table, so a resumed A/B can tell a changed one).
    pub text: String,
    pub model: String,
    pub overrides: Vec<String>,
    pub warm: Option<WarmStart>,
}

impl Candidate {
    /// `LABEL=MODEL [KEY=VALUE …]`, e.g. `raw=darmdn:10 standardize=false` or
    /// `warm=darmdn:10 warm_start=50 warm_start_lr=1e-4 warm_start_from=26`.
    pub(crate) fn parse(text: &str) -> Result<Self> {
        let bad = |why: &str| anyhow::anyhow!("--candidate '{text}': {why}");
        let (label, rest) = text
            .split_once('=')
            .ok_or_else(|| bad("expected LABEL=MODEL [KEY=VALUE …]"))?;
        let label = label.trim();
        if label.is_empty()
            || !label
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        {
            return Err(bad("the label must be letters, digits, '_', '-' or '.'"));
        }
        let mut words = rest.split_whitespace();
        let model = words
            .next()
            .ok_or_else(|| bad("no model name"))?
            .to_string();
        let (mut overrides, mut warm) = (vec![], BTreeMap::new());
        for word in words {
            let (key, value) = word
                .split_once('=')
                .ok_or_else(|| bad(&format!("'{word}' is not KEY=VALUE")))?;
            if WARM_KEYS.contains(&key) {
                warm.insert(key, value.to_string());
            } else {
                overrides.push(word.to_string());
            }
        }
        ModelSpec::parse(&model, &overrides).map_err(|e| bad(&format!("{e:#}")))?;
        let number = |key: &str| -> Result<Option<String>> { Ok(warm.get(key).cloned()) };
        let warm = match number("warm_start")? {
            None if warm.is_empty() => None,
            None => return Err(bad("warm_start_lr and warm_start_from need warm_start")),
            Some(epochs) => {
                let epochs: usize = epochs
                    .parse()
                    .ok()
                    .filter(|&e| e > 0)
                    .ok_or_else(|| bad("warm_start must be a whole number of epochs ≥ 1"))?;
                let lr = match number("warm_start_lr")? {
                    None => None,
                    Some(v) => Some(
                        v.parse::<f64>()
                            .ok()
                            .filter(|lr| *lr > 0.0 && lr.is_finite())
                            .ok_or_else(|| bad("warm_start_lr must be a positive number"))?,
                    ),
                };
                let from = match number("warm_start_from")? {
                    None => mbrl_loop::FIRST_WARM_EPOCH,
                    Some(v) => v
                        .parse::<usize>()
                        .ok()
                        .filter(|&f| f >= mbrl_loop::FIRST_WARM_EPOCH)
                        .ok_or_else(|| {
                            bad(&format!(
                                "warm_start_from must be a whole number ≥ {}",
                                mbrl_loop::FIRST_WARM_EPOCH
                            ))
                        })?,
                };
                Some(WarmStart { epochs, lr, from })
            }
        };
        Ok(Candidate {
            label: label.to_string(),
            text: text.trim().to_string(),
            model,
            overrides,
            warm,
        })
    }

    fn spec(&self) -> Result<ModelSpec> {
        ModelSpec::parse(&self.model, &self.overrides)
    }
}

/// The candidates of issue #50 around a run's model (its name and overrides): the model as
/// the run trained it, the authors' code's settings, and one knob at a time (raw values,
/// width 50, twice the epochs, the authors' dropped last minibatch), and the warm start
/// measured in `reports/warm_start.md`.
pub(crate) fn default_candidates(model: &str, overrides: &[String]) -> Result<Vec<Candidate>> {
    let base = std::iter::once(model.to_string())
        .chain(overrides.iter().cloned())
        .collect::<Vec<_>>()
        .join(" ");
    let reference = if model.contains('@') {
        None
    } else {
        Some(format!(
            "reference={model}@reference {}",
            overrides.join(" ")
        ))
    };
    let mut texts = vec![format!("run={base}")];
    texts.extend(reference);
    texts.extend(
        [
            "raw_values=standardize=false",
            "width50=width=50",
            "epochs600=epochs=600",
            "drop_last=drop_last=true",
            "warm=warm_start=50 warm_start_lr=1e-4 warm_start_from=26",
        ]
        .iter()
        .map(|t| {
            let (label, knob) = t.split_once('=').expect("label=knob");
            format!("{label}={base} {knob}")
        }),
    );
    texts.iter().map(|t| Candidate::parse(t)).collect()
}

/// What one A/B measures.
pub(crate) struct LoopAbRequest<'a> {
    pub run: &'a Path,
    pub seed: u64,
    pub epochs: &'a [usize],
    pub candidates: &'a [Candidate],
    /// Episodes each fit of a candidate plans at each epoch (the same resets for every fit
    /// and candidate).
    pub episodes: usize,
    /// Fits per (candidate, epoch): the first with the loop's fit seed, the others with
    /// seeds derived from it.
    pub fits: usize,
    pub out: &'a Path,
}

/// One measured episode (a row of `episodes.parquet`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct AbRow {
    pub candidate: String,
    pub text: String,
    pub epoch: usize,
    pub transitions: usize,
    pub fit: usize,
    /// The A/B episode's index, or −1 for the replanned loop episode.
    pub episode: i64,
    pub mean_reward: f64,
    /// What the run recorded for this epoch's episode (on the replanned loop episode only).
    pub recorded_reward: Option<f64>,
    pub train_s: f64,
    pub best_val_loss: Option<f64>,
    pub epochs_run: Option<i64>,
}

/// The run seed of the A/B's own episodes: episode i resets and plans from
/// `(ab_run_seed(seed), i)`, the same for every candidate and epoch, and apart from the
/// loop's episodes (run seed `seed`).
fn ab_run_seed(seed: u64) -> u64 {
    derive_seed(seed, 0xab_ab00)
}

/// The loop seed a candidate's fit `k` is made as: the run's own for k = 0, so that its fit
/// seed (and a warm start's stable split) is the loop's.
fn fit_loop_seed(seed: u64, k: usize) -> u64 {
    if k == 0 {
        seed
    } else {
        derive_seed(seed, 0xf170_0000 + k as u64)
    }
}

/// Runs the A/B (continuing one that `out` already holds), then writes the summary. `on_line`
/// hears one JSON line per fit as it is measured.
pub(crate) fn run(req: &LoopAbRequest<'_>, on_line: &mut dyn FnMut(&Value)) -> Result<()> {
    let resolved = read_config(req.run)?
        .resolve()
        .with_context(|| req.run.display().to_string())?;
    let config = &resolved.config;
    if !config.seeds.contains(&req.seed) {
        bail!(
            "{}: the run has no seed {} (its seeds: {:?})",
            req.run.display(),
            req.seed,
            config.seeds
        );
    }
    if req.candidates.is_empty() || req.episodes == 0 || req.fits == 0 {
        bail!("loop-ab needs at least one candidate, one episode and one fit");
    }
    let mut labels: Vec<&str> = req.candidates.iter().map(|c| c.label.as_str()).collect();
    labels.sort_unstable();
    if let Some(w) = labels.windows(2).find(|w| w[0] == w[1]) {
        bail!("--candidate: the label '{}' is given twice", w[0]);
    }
    let system = resolved.system;
    let dir = seed_dir(req.run, req.seed);
    let mcap = dir.join("trace.mcap");
    let trace = crate::trace::mcap_io::read(&mcap, ReadMode::Strict)
        .with_context(|| mcap.display().to_string())?;
    let mut epochs = req.epochs.to_vec();
    epochs.sort_unstable();
    epochs.dedup();
    for &e in &epochs {
        if e < 2 || e > trace.episodes.len() {
            bail!(
                "{}: epoch {e} is not a trained epoch of this seed (2..={}, the epochs it has run)",
                dir.display(),
                trace.episodes.len()
            );
        }
    }
    std::fs::create_dir_all(req.out)
        .with_context(|| format!("{}: cannot create", req.out.display()))?;
    let _lock = crate::output::Lock::acquire(&req.out.join(".loop-ab.lock"))?;
    let table = req.out.join("episodes.parquet");
    let mut rows = read_rows(&table)?;
    for r in &rows {
        if let Some(c) = req.candidates.iter().find(|c| c.label == r.candidate) {
            if c.text != r.text {
                bail!(
                    "{}: candidate '{}' was measured as '{}', not '{}': use another --out",
                    table.display(),
                    c.label,
                    r.text,
                    c.text
                );
            }
        }
    }
    let data_of = |epoch: usize| -> Result<Transitions> {
        Transitions::from_trace(&Trace {
            meta: trace.meta.clone(),
            episodes: trace.episodes[..epoch - 1].to_vec(),
        })
    };
    let planner_spec = &resolved.planner;
    let mut bar = crate::progress::Progress::new(
        (epochs.len() * req.candidates.len() * req.fits) as u64,
        "fits",
        &format!("mbrl bench loop-ab {} seed {}", req.run.display(), req.seed),
        crate::progress::Pace::Even,
    );
    let (mut done_fits, mut measured_any) = (0u64, false);
    for &epoch in &epochs {
        let data = data_of(epoch)?;
        for c in req.candidates {
            let spec = c.spec()?;
            for k in 0..req.fits {
                let done = |r: &AbRow| r.candidate == c.label && r.epoch == epoch && r.fit == k;
                done_fits += 1;
                if rows.iter().any(done) {
                    // Fits an earlier A/B measured: the estimate counts from the first new one.
                    if !measured_any {
                        bar.resume_from(done_fits);
                    }
                    continue;
                }
                measured_any = true;
                let loop_seed = fit_loop_seed(req.seed, k);
                let started = Instant::now();
                let m = match c.warm {
                    None => mbrl_loop::fit_epoch_model(
                        &spec,
                        &data,
                        loop_seed,
                        epoch,
                        Path::new(""),
                        None,
                        config.health(),
                    )?,
                    Some(warm) => {
                        let chain = req.out.join("chains").join(format!("{}_fit{k}", c.label));
                        warm_chain(&spec, &data_of, loop_seed, epoch, warm, &chain, config)?
                    }
                };
                let train_s = started.elapsed().as_secs_f64();
                let wrapped = Constrained::new(m.as_ref(), system, config.wrap_angles)
                    .clipped(system, config.clip_observations);
                let info = m.training();
                let row = |episode: i64, mean_reward: f64, recorded: Option<f64>| AbRow {
                    candidate: c.label.clone(),
                    text: c.text.clone(),
                    epoch,
                    transitions: data.len(),
                    fit: k,
                    episode,
                    mean_reward,
                    recorded_reward: recorded,
                    train_s,
                    best_val_loss: info.map(model::TrainingInfo::total_best_val_loss),
                    epochs_run: info.map(|t| t.history.len() as i64),
                };
                let mut measured = vec![];
                let mut planner = Planner::new(planner_spec.clone(), &wrapped, system);
                if k == 0 {
                    // The loop's own episode E: its reset and planner seeds.
                    let e = run_episode(
                        system,
                        &mut planner,
                        req.seed,
                        (epoch - 1) as u32,
                        epoch as i64,
                        config.steps,
                    )?;
                    let recorded = trace.episodes[epoch - 1].mean_reward();
                    measured.push(row(-1, e.mean_reward(), Some(recorded)));
                }
                for i in 0..req.episodes {
                    let e = run_episode(
                        system,
                        &mut planner,
                        ab_run_seed(req.seed),
                        i as u32,
                        epoch as i64,
                        config.steps,
                    )?;
                    measured.push(row(i as i64, e.mean_reward(), None));
                }
                let rewards: Vec<f64> = measured
                    .iter()
                    .filter(|r| r.episode >= 0)
                    .map(|r| r.mean_reward)
                    .collect();
                let own = measured.iter().find(|r| r.episode < 0);
                on_line(&json!({
                    "bench": "loop_ab",
                    "candidate": c.label,
                    "epoch": epoch,
                    "transitions": data.len(),
                    "fit": k,
                    "train_s": train_s,
                    "best_val_loss": measured[0].best_val_loss,
                    "epochs_run": measured[0].epochs_run,
                    "mean_reward": rewards.iter().sum::<f64>() / rewards.len().max(1) as f64,
                    "episodes": rewards.len(),
                    "loop_episode_reward": own.map(|r| r.mean_reward),
                    "recorded_reward": own.and_then(|r| r.recorded_reward),
                    "elapsed_s": started.elapsed().as_secs_f64(),
                }));
                bar.set_message(format!(
                    "{} at epoch {epoch}: {:.3}",
                    c.label,
                    rewards.iter().sum::<f64>() / rewards.len().max(1) as f64
                ));
                bar.set_position(done_fits);
                rows.extend(measured);
                write_rows(&rows, &table)?;
            }
        }
    }
    bar.finish();
    let loop_rows = mbrl_loop::read_epoch_rows(&dir.join("epochs.parquet"))?;
    let summary = summary_markdown(req, &rows, &loop_rows);
    crate::output::write_bytes(&req.out.join("summary.md"), summary.as_bytes())?;
    print!("{summary}");
    Ok(())
}

/// The model a warm-started loop would have planned with at `epoch` on this seed's data:
/// the chain of fits from the last from-scratch epoch (`warm.from − 1`) on, each saved in
/// `chain` (kept, so that the next epoch of the A/B and a resumed A/B reuse it).
fn warm_chain(
    spec: &ModelSpec,
    data_of: &dyn Fn(usize) -> Result<Transitions>,
    loop_seed: u64,
    epoch: usize,
    warm: WarmStart,
    chain: &Path,
    config: &mbrl_loop::LoopConfig,
) -> Result<Box<dyn model::SystemModel>> {
    std::fs::create_dir_all(chain)
        .with_context(|| format!("{}: cannot create", chain.display()))?;
    let first = (warm.from - 1).max(2).min(epoch);
    for e in first..epoch {
        let path = chain.join(epoch_model_name(e));
        if model::model_paths(&path).1.exists() {
            continue;
        }
        let m = mbrl_loop::fit_epoch_model(
            spec,
            &data_of(e)?,
            loop_seed,
            e,
            chain,
            Some(warm),
            config.health(),
        )?;
        m.save(&path)?;
    }
    let m = mbrl_loop::fit_epoch_model(
        spec,
        &data_of(epoch)?,
        loop_seed,
        epoch,
        chain,
        Some(warm),
        config.health(),
    )?;
    m.save(&chain.join(epoch_model_name(epoch)))?;
    Ok(m)
}

/// Mean, and the 90 % two-sided Student-t half-width of the mean, of `v`; None below 2 values.
pub(crate) fn mean_ci90(v: &[f64]) -> (f64, Option<f64>) {
    let (mean, std) = crate::stats::sample_mean_std(v);
    (mean, crate::stats::t_ci90(std, v.len()))
}

/// Per-cluster means of a candidate's A/B episodes: clusters are fits (at one epoch) or
/// (epoch, fit) pairs (pooled), each the mean over its episodes.
type Clusters = BTreeMap<(usize, usize), f64>;

/// The summary: per epoch and candidate, the mean episode reward with its 90 % CI and the
/// paired difference to the first candidate (same fit seeds, same episodes), CIs over the
/// fits (over episodes when there is one fit), with the loop's own reward around that epoch
/// beside it; then the same pooled over the epochs, with (epoch, fit) as the clusters.
fn summary_markdown(
    req: &LoopAbRequest<'_>,
    rows: &[AbRow],
    loop_rows: &[mbrl_loop::EpochRow],
) -> String {
    let mut s = String::new();
    let base = &req.candidates[0].label;
    let _ = writeln!(
        s,
        "# Offline A/B: {} seed {}, {} fit(s) × {} episodes per (candidate, epoch)\n",
        req.run.display(),
        req.seed,
        req.fits,
        req.episodes
    );
    let _ = writeln!(
        s,
        "Mean reward per step of the A/B episodes, and the paired difference to `{base}` (the same fit seeds and episodes), each with its 90 % CI (Student t) over the fits' means, or over the episodes where there is one fit (marked *ep.*). \"loop ep.\": fit 0 replanning the loop's own episode of that epoch, beside what the run recorded (equal for the run's own model). The paper's level: MAR ≈ 2.03 (RMAR 0.963 with its MAR_ran 0.12, MAR_opt 2.104).\n"
    );
    let _ = writeln!(
        s,
        "| epoch | transitions | candidate | mean reward | − {base} (paired) | per fit | loop ep. / recorded | best val loss | fit s |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    // The A/B episodes (not the replanned loop episode) of one candidate, by (epoch, fit, episode).
    let episodes_of = |label: &str, epoch: Option<usize>| -> BTreeMap<(usize, usize, i64), f64> {
        rows.iter()
            .filter(|r| {
                r.candidate == label && r.episode >= 0 && epoch.is_none_or(|e| r.epoch == e)
            })
            .map(|r| ((r.epoch, r.fit, r.episode), r.mean_reward))
            .collect()
    };
    // Means per (epoch, fit) over the episodes both sides have (all, for one side alone).
    let clusters = |values: &BTreeMap<(usize, usize, i64), f64>| -> Clusters {
        let mut sums: BTreeMap<(usize, usize), (f64, usize)> = BTreeMap::new();
        for (&(e, f, _), &v) in values {
            let c = sums.entry((e, f)).or_default();
            c.0 += v;
            c.1 += 1;
        }
        sums.into_iter()
            .map(|(k, (sum, n))| (k, sum / n as f64))
            .collect()
    };
    // Mean and CI: over the clusters when there are two or more, else over the values.
    let estimate = |values: &BTreeMap<(usize, usize, i64), f64>| -> (f64, Option<f64>, bool) {
        let c = clusters(values);
        if c.len() >= 2 {
            let (m, ci) = mean_ci90(&c.values().copied().collect::<Vec<_>>());
            (m, ci, false)
        } else {
            let (m, ci) = mean_ci90(&values.values().copied().collect::<Vec<_>>());
            (m, ci, true)
        }
    };
    let paired = |label: &str, epoch: Option<usize>| -> BTreeMap<(usize, usize, i64), f64> {
        let (a, b) = (episodes_of(label, epoch), episodes_of(base, epoch));
        a.iter()
            .filter_map(|(k, x)| b.get(k).map(|y| (*k, x - y)))
            .collect()
    };
    let fmt = |(m, ci, over_episodes): (f64, Option<f64>, bool)| match ci {
        Some(c) if over_episodes => format!("{m:.3} ± {c:.3} *ep.*"),
        Some(c) => format!("{m:.3} ± {c:.3}"),
        None => format!("{m:.3}"),
    };
    let mut epochs: Vec<usize> = rows.iter().map(|r| r.epoch).collect();
    epochs.sort_unstable();
    epochs.dedup();
    for &epoch in &epochs {
        for c in req.candidates {
            let mine: Vec<&AbRow> = rows
                .iter()
                .filter(|r| r.candidate == c.label && r.epoch == epoch)
                .collect();
            if mine.is_empty() {
                continue;
            }
            let values = episodes_of(&c.label, Some(epoch));
            let diff = if c.label == *base {
                "–".to_string()
            } else {
                let d = paired(&c.label, Some(epoch));
                if d.is_empty() {
                    "–".into()
                } else {
                    fmt(estimate(&d))
                }
            };
            let per_fit = clusters(&values)
                .values()
                .map(|m| format!("{m:.3}"))
                .collect::<Vec<_>>()
                .join(", ");
            let own = mine.iter().find(|r| r.episode < 0).map_or("–".into(), |r| {
                format!(
                    "{:.3} / {:.3}",
                    r.mean_reward,
                    r.recorded_reward.unwrap_or(f64::NAN)
                )
            });
            let mut fits: Vec<&AbRow> = mine.clone();
            fits.sort_by_key(|r| r.fit);
            fits.dedup_by_key(|r| r.fit);
            let val = fits
                .iter()
                .map(|r| r.best_val_loss.map_or("–".into(), |v| format!("{v:.2}")))
                .collect::<Vec<_>>()
                .join(", ");
            let secs = fits
                .iter()
                .map(|r| format!("{:.0}", r.train_s))
                .collect::<Vec<_>>()
                .join(", ");
            let _ = writeln!(
                s,
                "| {epoch} | {} | {} | {} | {diff} | {per_fit} | {own} | {val} | {secs} |",
                mine[0].transitions,
                c.label,
                fmt(estimate(&values))
            );
        }
        // The loop's own curve around the epoch: its reward there and the centred 5-epoch mean.
        let curve: Vec<f64> = {
            let mut r: Vec<&mbrl_loop::EpochRow> = loop_rows.iter().collect();
            r.sort_by_key(|r| r.epoch);
            r.iter().map(|r| r.mean_reward).collect()
        };
        if epoch <= curve.len() {
            let smooth = crate::stats::five_epoch_mean(&curve);
            let _ = writeln!(
                s,
                "| {epoch} | | *the loop (seed {})* | {:.3} at epoch {epoch}, {:.3} over epochs {}–{} | | | | | |",
                req.seed,
                curve[epoch - 1],
                smooth[epoch - 1],
                epoch.saturating_sub(2).max(1),
                (epoch + 2).min(curve.len())
            );
        }
    }
    let _ = writeln!(
        s,
        "\nPooled over the epochs above (clusters: every (epoch, fit); the paired differences over the same clusters):\n"
    );
    let _ = writeln!(
        s,
        "| candidate | spec | mean reward | − {base} (paired) | fits | episodes |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for c in req.candidates {
        let values = episodes_of(&c.label, None);
        if values.is_empty() {
            continue;
        }
        let diff = if c.label == *base {
            "–".to_string()
        } else {
            let d = paired(&c.label, None);
            if d.is_empty() {
                "–".into()
            } else {
                fmt(estimate(&d))
            }
        };
        let _ = writeln!(
            s,
            "| {} | `{}` | {} | {diff} | {} | {} |",
            c.label,
            c.text,
            fmt(estimate(&values)),
            clusters(&values).len(),
            values.len()
        );
    }
    s
}

fn ab_schema() -> arrow::datatypes::SchemaRef {
    use arrow::datatypes::{DataType, Field, Schema};
    std::sync::Arc::new(Schema::new(vec![
        Field::new("candidate", DataType::Utf8, false),
        Field::new("spec", DataType::Utf8, false),
        Field::new("epoch", DataType::Int64, false),
        Field::new("transitions", DataType::Int64, false),
        Field::new("fit", DataType::Int64, false),
        Field::new("episode", DataType::Int64, false),
        Field::new("mean_reward", DataType::Float64, false),
        Field::new("recorded_reward", DataType::Float64, true),
        Field::new("train_s", DataType::Float64, false),
        Field::new("best_val_loss", DataType::Float64, true),
        Field::new("epochs_run", DataType::Int64, true),
    ]))
}

fn write_rows(rows: &[AbRow], path: &Path) -> Result<()> {
    use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
    use std::sync::Arc;
    let ints = |f: fn(&AbRow) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(f)))
    };
    let strings = |f: fn(&AbRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    let batch = RecordBatch::try_new(
        ab_schema(),
        vec![
            strings(|r| &r.candidate),
            strings(|r| &r.text),
            ints(|r| r.epoch as i64),
            ints(|r| r.transitions as i64),
            ints(|r| r.fit as i64),
            ints(|r| r.episode),
            Arc::new(Float64Array::from_iter_values(
                rows.iter().map(|r| r.mean_reward),
            )),
            Arc::new(Float64Array::from_iter(
                rows.iter().map(|r| r.recorded_reward),
            )),
            Arc::new(Float64Array::from_iter_values(
                rows.iter().map(|r| r.train_s),
            )),
            Arc::new(Float64Array::from_iter(
                rows.iter().map(|r| r.best_val_loss),
            )),
            Arc::new(Int64Array::from_iter(rows.iter().map(|r| r.epochs_run))),
        ],
    )?;
    crate::output::write_verified(
        path,
        |file| {
            let mut w = parquet::arrow::ArrowWriter::try_new(file, ab_schema(), None)?;
            w.write(&batch)?;
            w.close()?;
            Ok(())
        },
        crate::output::verify_parquet,
    )
}

fn read_rows(path: &Path) -> Result<Vec<AbRow>> {
    crate::guard::decoding("Parquet file", || read_rows_unguarded(path))
        .with_context(|| path.display().to_string())
}

fn read_rows_unguarded(path: &Path) -> Result<Vec<AbRow>> {
    use arrow::array::{Array, Float64Array, Int64Array, StringArray};
    if !path.exists() {
        return Ok(vec![]);
    }
    let file = std::fs::File::open(path).context("cannot open")?;
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .context("not a readable Parquet file")?
        .build()?;
    let mut rows = vec![];
    for batch in reader {
        let batch = batch?;
        let column = |name: &str| {
            batch
                .column_by_name(name)
                .with_context(|| format!("no column '{name}'"))
        };
        let strings = |name: &str| -> Result<StringArray> {
            column(name)?
                .as_any()
                .downcast_ref::<StringArray>()
                .cloned()
                .with_context(|| format!("column '{name}' is not text"))
        };
        let ints = |name: &str| -> Result<Int64Array> {
            column(name)?
                .as_any()
                .downcast_ref::<Int64Array>()
                .cloned()
                .with_context(|| format!("column '{name}' is not Int64"))
        };
        let reals = |name: &str| -> Result<Float64Array> {
            column(name)?
                .as_any()
                .downcast_ref::<Float64Array>()
                .cloned()
                .with_context(|| format!("column '{name}' is not Float64"))
        };
        let (candidate, spec) = (strings("candidate")?, strings("spec")?);
        let (epoch, transitions, fit, episode) = (
            ints("epoch")?,
            ints("transitions")?,
            ints("fit")?,
            ints("episode")?,
        );
        let (reward, recorded, train_s, val) = (
            reals("mean_reward")?,
            reals("recorded_reward")?,
            reals("train_s")?,
            reals("best_val_loss")?,
        );
        let epochs_run = ints("epochs_run")?;
        let opt_real = |a: &Float64Array, i: usize| (!a.is_null(i)).then(|| a.value(i));
        for i in 0..batch.num_rows() {
            rows.push(AbRow {
                candidate: candidate.value(i).to_string(),
                text: spec.value(i).to_string(),
                epoch: epoch.value(i) as usize,
                transitions: transitions.value(i) as usize,
                fit: fit.value(i) as usize,
                episode: episode.value(i),
                mean_reward: reward.value(i),
                recorded_reward: opt_real(&recorded, i),
                train_s: train_s.value(i),
                best_val_loss: opt_real(&val, i),
                epochs_run: (!epochs_run.is_null(i)).then(|| epochs_run.value(i)),
            });
        }
    }
    Ok(rows)
}

/// Where `run`'s A/B goes when `--out` is not given.
pub(crate) fn default_out(run: &Path, seed: u64) -> PathBuf {
    run.join(format!("loop_ab_seed_{seed}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_parse_their_model_and_loop_options_and_refuse_what_is_not_one() {
        let c = Candidate::parse(
            "warm=darmdn:10 width=50 warm_start=50 warm_start_lr=1e-4 warm_start_from=26",
        )
        .unwrap();
        assert_eq!(c.label, "warm");
        assert_eq!(c.model, "darmdn:10");
        assert_eq!(c.overrides, vec!["width=50".to_string()]);
        assert_eq!(
            c.warm,
            Some(WarmStart {
                epochs: 50,
                lr: Some(1e-4),
                from: 26
            })
        );
        assert_eq!(Candidate::parse("p=darmdn:10").unwrap().warm, None);
        for (text, why) in [
            ("darmdn:10", "expected LABEL=MODEL"),
            ("a b=darmdn:10", "the label must be"),
            ("x=darmdn:10 width", "'width' is not KEY=VALUE"),
            ("x=darmdn:10 dropout_rate=0.1", "no key 'dropout_rate'"),
            ("x=darmdn:10 warm_start_lr=1e-4", "need warm_start"),
            (
                "x=darmdn:10 warm_start=50 warm_start_from=2",
                "warm_start_from must be",
            ),
            ("x=nonsense:3", "--candidate 'x=nonsense:3'"),
        ] {
            let e = format!("{:#}", Candidate::parse(text).unwrap_err());
            assert!(e.contains(why), "{text}: {e}");
        }
        let defaults = default_candidates("darmdn:10", &[]).unwrap();
        let labels: Vec<&str> = defaults.iter().map(|c| c.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "run",
                "reference",
                "raw_values",
                "width50",
                "epochs600",
                "drop_last",
                "warm"
            ]
        );
        assert_eq!(defaults[1].model, "darmdn:10@reference");
        assert_eq!(defaults[4].overrides, vec!["epochs=600".to_string()]);
    }
}
