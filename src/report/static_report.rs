//! `mbrl report static`: the paper's Table 4 (models × LR, OR, R2, KS, R2(L), KS(L), training
//! and scoring time, each mean ± 90 % CI over folds) and per-dimension tables, computed with
//! polars from one or more `metrics.parquet` files.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use polars::prelude::{
    col, concat, lit, DataType, LazyFrame, PlRefPath, ScanArgsParquet, SortMultipleOptions,
    UnionArgs,
};

use crate::stats::ci90;

/// Mean, sample std and count per (model, dimension, metric) of the chosen split.
#[derive(Debug, Clone, PartialEq)]
pub struct Aggregate {
    pub mean: Option<f64>,
    pub ci: f64,
    pub folds: usize,
    /// Folds whose value is above zero (for `fit_retries`: the folds that were retried).
    pub positive: usize,
}

pub struct StaticTables {
    pub models: Vec<String>,
    pub dimensions: Vec<String>,
    pub horizon: Option<i64>,
    /// (model, dimension, metric) → aggregate
    pub cells: BTreeMap<(String, String, String), Aggregate>,
    pub density: BTreeMap<String, String>,
    /// model → the data set (training trace's file stem) its rows were scored on.
    pub dataset: BTreeMap<String, String>,
}

fn metrics_file(dir: &Path) -> PathBuf {
    if dir.extension().is_some_and(|e| e == "parquet") {
        dir.to_path_buf()
    } else {
        dir.join("metrics.parquet")
    }
}

/// The split a report shows when none is asked for: `test` where a metric table holds test
/// rows (a separate test trace, as the paper's Table 4), else `valid`.
pub(crate) fn default_split(dirs: &[PathBuf]) -> Result<&'static str> {
    crate::guard::decoding("metrics table", || {
        for dir in dirs {
            let path = metrics_file(dir);
            if !path.exists() {
                continue;
            }
            let tests = LazyFrame::scan_parquet(
                PlRefPath::try_from_path(&path).with_context(|| path.display().to_string())?,
                ScanArgsParquet::default(),
            )
            .with_context(|| path.display().to_string())?
            .filter(col("split").eq(lit("test")))
            .select([col("split").count().alias("n")])
            .collect()
            .with_context(|| path.display().to_string())?;
            let n = tests.column("n")?.u32()?.get(0).unwrap_or(0);
            if n > 0 {
                return Ok("test");
            }
        }
        Ok("valid")
    })
}

/// What each split holds, for the report's heading.
fn split_meaning(split: &str) -> &'static str {
    match split {
        "test" => "a separate test trace, scored by every fold's model",
        "valid" => "each fold's held-out episodes of the training trace (cross-validation)",
        "train" => "each fold's own training episodes",
        _ => "",
    }
}

/// Loads and aggregates the metric tables of `dirs` for `split` (times come from wherever
/// they were recorded).
pub fn aggregate(dirs: &[PathBuf], split: &str) -> Result<StaticTables> {
    crate::guard::decoding("metrics table", || aggregate_unguarded(dirs, split))
}

fn aggregate_unguarded(dirs: &[PathBuf], split: &str) -> Result<StaticTables> {
    if dirs.is_empty() {
        bail!("no report folder given");
    }
    let mut frames = vec![];
    for dir in dirs {
        let path = metrics_file(dir);
        if !path.exists() {
            bail!(
                "{}: no such metric table (run `mbrl eval` first)",
                path.display()
            );
        }
        let lf = LazyFrame::scan_parquet(
            PlRefPath::try_from_path(&path).with_context(|| path.display().to_string())?,
            ScanArgsParquet::default(),
        )
        .with_context(|| path.display().to_string())?;
        frames.push(lf);
    }
    let all = concat(frames, UnionArgs::default())?;
    // Times and the fits' health are recorded once per fold, whatever split is reported.
    let is_time = col("metric")
        .eq(lit("train_s"))
        .or(col("metric").eq(lit("test_s")))
        .or(col("metric").eq(lit("fit_retries")))
        .or(col("metric").eq(lit("fit_unhealthy")));
    let chosen = all
        .filter(col("split").eq(lit(split)).or(is_time))
        .group_by([col("model"), col("dimension"), col("metric")])
        .agg([
            col("value").mean().alias("mean"),
            col("value").std(1).alias("std"),
            col("value").count().alias("n"),
            col("value")
                .gt(lit(0.0))
                .cast(DataType::UInt32)
                .sum()
                .alias("positive"),
            col("horizon").max().alias("horizon"),
            col("density").first().alias("density"),
            col("dataset").first().alias("dataset"),
        ])
        .sort(
            ["model", "dimension", "metric"],
            SortMultipleOptions::default(),
        )
        .collect()
        .context("cannot aggregate the metric tables")?;
    if chosen.height() == 0 {
        bail!("the metric tables hold no rows for split '{split}'");
    }
    let model = chosen.column("model")?.str()?.clone();
    let dimension = chosen.column("dimension")?.str()?.clone();
    let metric = chosen.column("metric")?.str()?.clone();
    let mean = chosen.column("mean")?.f64()?.clone();
    let std = chosen.column("std")?.f64()?.clone();
    let n = chosen.column("n")?.cast(&DataType::UInt64)?.u64()?.clone();
    let positive = chosen
        .column("positive")?
        .cast(&DataType::UInt64)?
        .u64()?
        .clone();
    let horizon = chosen.column("horizon")?.i64()?.clone();
    let density = chosen.column("density")?.str()?.clone();
    let dataset = chosen.column("dataset")?.str()?.clone();
    let mut tables = StaticTables {
        models: vec![],
        dimensions: vec![],
        horizon: None,
        cells: BTreeMap::new(),
        density: BTreeMap::new(),
        dataset: BTreeMap::new(),
    };
    for i in 0..chosen.height() {
        let (m, d, k) = (
            model.get(i).unwrap_or_default().to_string(),
            dimension.get(i).unwrap_or_default().to_string(),
            metric.get(i).unwrap_or_default().to_string(),
        );
        if !tables.models.contains(&m) {
            tables.models.push(m.clone());
        }
        if d != "all" && !tables.dimensions.contains(&d) {
            tables.dimensions.push(d.clone());
        }
        if k == "r2_L" {
            tables.horizon = horizon.get(i);
        }
        if k == "r2" {
            tables
                .density
                .insert(m.clone(), density.get(i).unwrap_or_default().to_string());
            tables
                .dataset
                .insert(m.clone(), dataset.get(i).unwrap_or_default().to_string());
        }
        let folds = n.get(i).unwrap_or(0) as usize;
        tables.cells.insert(
            (m, d, k),
            Aggregate {
                mean: mean.get(i),
                ci: ci90(std.get(i).unwrap_or(0.0), folds),
                folds,
                positive: positive.get(i).unwrap_or(0) as usize,
            },
        );
    }
    Ok(tables)
}

/// `mean ± CI` of one aggregate, scaled, or — where the tables have none.
pub(super) fn cell(
    t: &StaticTables,
    model: &str,
    dim: &str,
    metric: &str,
    scale: f64,
    digits: usize,
) -> String {
    match t
        .cells
        .get(&(model.to_string(), dim.to_string(), metric.to_string()))
    {
        Some(Aggregate {
            mean: Some(m), ci, ..
        }) => {
            format!("{:.*} ± {:.*}", digits, m / scale, digits, ci / scale)
        }
        _ => "—".to_string(),
    }
}

/// `retried/folds` of a model's fits, with the folds kept unhealthy, or — where the tables
/// have no health rows (tables from before the check; ARLin).
pub(super) fn retried_cell(t: &StaticTables, model: &str) -> String {
    let get = |metric: &str| {
        t.cells
            .get(&(model.to_string(), "all".to_string(), metric.to_string()))
    };
    let Some(retried) = get("fit_retries") else {
        return "—".to_string();
    };
    let mut text = format!("{}/{}", retried.positive, retried.folds);
    if let Some(u) = get("fit_unhealthy").filter(|u| u.positive > 0) {
        text.push_str(&format!(" ({} unhealthy)", u.positive));
    }
    text
}

/// The Markdown report: the Table-4 summary and one per-dimension table per model.
pub(crate) fn render(t: &StaticTables, split: &str) -> String {
    let h = t.horizon.unwrap_or(10);
    let mut s = String::new();
    let folds = t
        .cells
        .iter()
        .find(|((_, d, k), _)| d == "all" && k == "r2")
        .map_or(0, |(_, a)| a.folds);
    let _ = writeln!(
        s,
        "# Static evaluation ({split} split, mean ± 90 % CI over {folds} folds)\n"
    );
    let _ = writeln!(
        s,
        "Scored on the {split} split: {}.\n",
        split_meaning(split)
    );
    let _ = writeln!(
        s,
        "| model | LR | OR/1e-4 | R2/1e-4 | KS/1e-3 | R2({h})/1e-4 | KS({h})/1e-3 | trt/min | tst/s | retried |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for m in &t.models {
        let _ = writeln!(
            s,
            "| {m} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            cell(t, m, "all", "lr", 1.0, 1),
            cell(t, m, "all", "or", 1e-4, 1),
            cell(t, m, "all", "r2", 1e-4, 0),
            cell(t, m, "all", "ks", 1e-3, 1),
            cell(t, m, "all", "r2_L", 1e-4, 0),
            cell(t, m, "all", "ks_L", 1e-3, 1),
            cell(t, m, "all", "train_s", 60.0, 2),
            cell(t, m, "all", "test_s", 1.0, 2),
            retried_cell(t, m),
        );
    }
    let _ = writeln!(
        s,
        "\nretried: the folds whose fit failed its health check (on its own rows: finite, R2 near ARLin's, LR above the targets' Gaussian, σ neither collapsed nor exploded) and was fitted again from a derived seed, of all folds; \"unhealthy\" counts folds kept though their last attempt failed (`--keep-unhealthy`), the metric table's `note` says what failed. — : a table from before the check, or a closed-form model.");
    let _ = writeln!(
        s,
        "\n— : does not apply: the model has no density (deterministic), so LR, OR, KS and KS(L) do not; or, for KS and KS(L) of a binary or categorical observable, its CDF has jumps (the metric table's `note` says so)."
    );
    // The circular R2 columns appear beside the paper's for the angle dimensions only.
    let circular = |d: &str| {
        t.cells
            .keys()
            .any(|(_, dim, k)| dim == d && (k == "r2_circ" || k == "r2_circ_L"))
    };
    let any_circular = t.dimensions.iter().any(|d| circular(d));
    for m in &t.models {
        let how = t.density.get(m).map_or("", String::as_str);
        let _ = writeln!(s, "\n## {m} per dimension (densities: {how})\n");
        if any_circular {
            let _ = writeln!(
                s,
                "| dimension | LR | OR/1e-4 | R2/1e-4 | R2∘/1e-4 | KS/1e-3 | R2({h})/1e-4 | R2∘({h})/1e-4 | KS({h})/1e-3 |"
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
        } else {
            let _ = writeln!(
                s,
                "| dimension | LR | OR/1e-4 | R2/1e-4 | KS/1e-3 | R2({h})/1e-4 | KS({h})/1e-3 |"
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|---|");
        }
        for d in &t.dimensions {
            let circ = |metric: &str| {
                if !any_circular {
                    String::new()
                } else if circular(d) {
                    format!(" {} |", cell(t, m, d, metric, 1e-4, 0))
                } else {
                    " |".to_string()
                }
            };
            let _ = writeln!(
                s,
                "| {d} | {} | {} | {} |{} {} | {} |{} {} |",
                cell(t, m, d, "lr", 1.0, 1),
                cell(t, m, d, "or", 1e-4, 1),
                cell(t, m, d, "r2", 1e-4, 0),
                circ("r2_circ"),
                cell(t, m, d, "ks", 1e-3, 1),
                cell(t, m, d, "r2_L", 1e-4, 0),
                circ("r2_circ_L"),
                cell(t, m, d, "ks_L", 1e-3, 1),
            );
        }
    }
    if any_circular {
        let _ = writeln!(
            s,
            "\nR2∘ and R2∘({h}): the circular variants for angle dimensions, R2 on the error wrapped into [−π, π) (the short way round), from the circular mean of the model's predictive distribution or futures; R2 and R2({h}) are the paper's, on the wrapped values."
        );
    }
    s
}

const ORANGE: &str = "#ff8c00";
const RED: &str = "#dc2828";
const BLACK: &str = "#141414";

/// Writes the report's figures of the eval folder `dir` into `beside` (the table's folder, so
/// that the Markdown's relative links resolve) — per model, the calibration plot (from
/// `calibration.parquet`) and the simulated-futures figure at the first logged start (from
/// `futures.mcap` and the training trace it names) — and returns Markdown image lines.
pub(crate) fn figures(dir: &Path, split: &str, beside: &Path) -> Result<Vec<String>> {
    use super::svg::{render, Mark, Panel};
    let mut lines = vec![];
    let calibration = dir.join("calibration.parquet");
    if calibration.exists() {
        let rows = crate::metrics::table::read_calibration(&calibration)?;
        let mut models: Vec<String> = rows
            .iter()
            .filter(|r| r.split == split)
            .map(|r| r.model.clone())
            .collect();
        models.dedup();
        for model in models {
            let mut dims: Vec<String> = vec![];
            for r in rows.iter().filter(|r| r.model == model && r.split == split) {
                if !dims.contains(&r.dimension) {
                    dims.push(r.dimension.clone());
                }
            }
            let panels: Vec<Panel> = dims
                .iter()
                .map(|d| {
                    let mut v: Vec<f64> = rows
                        .iter()
                        .filter(|r| r.model == model && r.split == split && &r.dimension == d)
                        .flat_map(|r| r.sorted_cdf.iter().copied())
                        .collect();
                    v.sort_by(f64::total_cmp);
                    let n = v.len() as f64;
                    let step = (v.len() / 400).max(1);
                    let points: Vec<(f64, f64)> = v
                        .iter()
                        .enumerate()
                        .step_by(step)
                        .map(|(i, &f)| ((i + 1) as f64 / n, f))
                        .collect();
                    Panel {
                        title: format!(
                            "{model} · {d}: KS = {:.4}",
                            crate::metrics::ks_statistic(v.clone())
                        ),
                        x_label: "uniform quantile i/n".into(),
                        y_label: "model CDF at the truth".into(),
                        marks: vec![
                            Mark::Line {
                                points: vec![(0.0, 0.0), (1.0, 1.0)],
                                color: BLACK,
                                opacity: 0.6,
                                width: 1.0,
                            },
                            Mark::Dots {
                                points,
                                color: ORANGE,
                                radius: 1.6,
                            },
                        ],
                        legend: vec![],
                    }
                })
                .collect();
            let file = format!("calibration_{}.svg", crate::model::file_stem(&model));
            crate::output::write_bytes(&beside.join(&file), render(&panels).as_bytes())?;
            lines.push(format!("![calibration of {model}]({file})"));
        }
    }
    let futures_path = dir.join("futures.mcap");
    if futures_path.exists() {
        let (meta, logged) = crate::trace::futures_io::read(&futures_path)?;
        // Test futures start from the test trace's episodes, the others from the training
        // trace's.
        let source = if split == "test" { "test" } else { "train" };
        let trace_path = meta.extra.get(source).map(PathBuf::from);
        if let Some(trace) = trace_path.filter(|p| p.exists()) {
            let t = crate::trace::read_trace(&trace, crate::trace::ReadMode::Strict)?;
            let names = t.system().spec().observation_names();
            let mut models: Vec<String> = logged
                .iter()
                .filter(|f| f.split == split)
                .map(|f| f.model.clone())
                .collect();
            models.dedup();
            for model in models {
                let first = logged
                    .iter()
                    .find(|f| f.model == model && f.split == split)
                    .expect("filtered");
                let (ep, st) = (first.start_episode, first.start_step as usize);
                let Some(episode) = t.episodes.iter().find(|e| e.index == ep) else {
                    continue;
                };
                let mine: Vec<_> = logged
                    .iter()
                    .filter(|f| {
                        f.model == model
                            && f.split == split
                            && f.start_episode == ep
                            && f.start_step as usize == st
                    })
                    .collect();
                let horizon = mine[0].actions.len();
                let from = st.saturating_sub(2 * horizon);
                let to = (st + horizon).min(episode.rows() - 1);
                let panels: Vec<Panel> = names
                    .iter()
                    .enumerate()
                    .map(|(j, name)| {
                        let series = |a: usize, b: usize| {
                            (a..=b)
                                .map(|s| (s as f64, episode.observations[s][j]))
                                .collect()
                        };
                        let mut marks: Vec<Mark> = mine
                            .iter()
                            .map(|f| Mark::Line {
                                points: f
                                    .observations
                                    .iter()
                                    .enumerate()
                                    .map(|(h, o)| ((st + h) as f64, o[j]))
                                    .collect(),
                                color: ORANGE,
                                opacity: 0.25,
                                width: 1.0,
                            })
                            .collect();
                        marks.push(Mark::Line {
                            points: series(from, st),
                            color: RED,
                            opacity: 1.0,
                            width: 2.0,
                        });
                        marks.push(Mark::Line {
                            points: series(st, to),
                            color: BLACK,
                            opacity: 1.0,
                            width: 2.0,
                        });
                        Panel {
                            title: format!(
                                "{model} · {name}: {} futures from episode {ep} step {st}",
                                mine.len()
                            ),
                            x_label: "step".into(),
                            y_label: name.to_string(),
                            marks,
                            legend: vec![
                                (RED, "past".into()),
                                (BLACK, "true future".into()),
                                (ORANGE, "simulated futures".into()),
                            ],
                        }
                    })
                    .collect();
                let file = format!("futures_{}.svg", crate::model::file_stem(&model));
                crate::output::write_bytes(&beside.join(&file), render(&panels).as_bytes())?;
                lines.push(format!("![simulated futures of {model}]({file})"));
            }
        }
    }
    Ok(lines)
}
/// Writes Table 4 of `dirs` on `split`, then what `appendix` makes of the tables (the
/// published values beside ours, or nothing), then the first folder's figures, to `out`
/// [default: FIRST/table.md]; returns the Markdown and where it went.
pub(crate) fn write_report(
    dirs: &[PathBuf],
    split: &str,
    appendix: &dyn Fn(&StaticTables) -> String,
    out: Option<&Path>,
) -> Result<(String, PathBuf)> {
    let tables = aggregate(dirs, split)?;
    let mut text = render(&tables, split);
    text.push_str(&appendix(&tables));
    let out = out.map_or_else(|| dirs[0].join("table.md"), Path::to_path_buf);
    let beside = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let figures = figures(&dirs[0], split, &beside)?;
    text.push_str("\n## Figures\n\n");
    if figures.is_empty() {
        text.push_str("(no calibration.parquet or futures.mcap with its trace in this folder)\n");
    }
    for f in figures {
        text.push_str(&format!("{f}\n\n"));
    }
    crate::output::write_bytes(&out, text.as_bytes())?;
    Ok((text, out))
}
