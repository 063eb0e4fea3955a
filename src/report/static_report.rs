//! `mbrl report static`: the paper's Table 4 (models × LR, OR, R2, KS, R2(L), KS(L), training
//! and scoring time, each mean ± 90 % CI over folds) and per-dimension tables, from one or more
//! `metrics.parquet` files that polars reads (tables written before and after a column was
//! added report together).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use polars::prelude::{ParquetReader, SerReader, StringChunked};

use crate::stats::{ci90, kahan_mean, welford_std};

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
            let rows = read_metric_rows(&path)?;
            if rows.iter().any(|r| r.split == "test") {
                return Ok("test");
            }
        }
        Ok("valid")
    })
}

/// The columns of one metric-table row that the report reads.
struct ReportRow {
    model: String,
    dimension: String,
    metric: String,
    split: String,
    horizon: Option<i64>,
    value: Option<f64>,
    density: String,
    dataset: String,
}

/// One `metrics.parquet`, read by polars (eagerly: the report needs every row, and an eager
/// read keeps polars' query engine, some 40 % of polars' compile time, out of the build).
fn read_metric_rows(path: &Path) -> Result<Vec<ReportRow>> {
    let named = || path.display().to_string();
    let file = File::open(path).with_context(named)?;
    let frame = ParquetReader::new(file).finish().with_context(named)?;
    let text = |name: &str| -> Result<StringChunked> {
        frame
            .column(name)
            .and_then(|c| c.str().cloned())
            .with_context(|| format!("{}: column '{name}'", named()))
    };
    let (model, dimension, metric, split) = (
        text("model")?,
        text("dimension")?,
        text("metric")?,
        text("split")?,
    );
    let (density, dataset) = (text("density")?, text("dataset")?);
    let horizon = frame
        .column("horizon")
        .and_then(|c| c.i64().cloned())
        .with_context(|| format!("{}: column 'horizon'", named()))?;
    let value = frame
        .column("value")
        .and_then(|c| c.f64().cloned())
        .with_context(|| format!("{}: column 'value'", named()))?;
    let owned = |c: &StringChunked, i: usize| c.get(i).unwrap_or_default().to_string();
    Ok((0..frame.height())
        .map(|i| ReportRow {
            model: owned(&model, i),
            dimension: owned(&dimension, i),
            metric: owned(&metric, i),
            split: owned(&split, i),
            horizon: horizon.get(i),
            value: value.get(i),
            density: owned(&density, i),
            dataset: owned(&dataset, i),
        })
        .collect())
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

/// The rows of one (model, dimension, metric) cell, in table order; density and data set are
/// its first row's.
struct Cell {
    values: Vec<f64>,
    horizon: Option<i64>,
    density: String,
    dataset: String,
}

fn aggregate_unguarded(dirs: &[PathBuf], split: &str) -> Result<StaticTables> {
    if dirs.is_empty() {
        bail!("no report folder given");
    }
    // (model, dimension, metric) → its rows; the BTreeMap orders the cells as the tables do.
    let mut cells: BTreeMap<(String, String, String), Cell> = BTreeMap::new();
    for dir in dirs {
        let path = metrics_file(dir);
        if !path.exists() {
            bail!(
                "{}: no such metric table (run `mbrl eval` first)",
                path.display()
            );
        }
        for row in read_metric_rows(&path)? {
            // Times and the fits' health are recorded once per fold, whatever split is
            // reported.
            let once_per_fold = matches!(
                row.metric.as_str(),
                "train_s" | "test_s" | "fit_retries" | "fit_unhealthy"
            );
            if row.split != split && !once_per_fold {
                continue;
            }
            let cell = cells
                .entry((row.model, row.dimension, row.metric))
                .or_insert_with(|| Cell {
                    values: vec![],
                    horizon: None,
                    density: row.density,
                    dataset: row.dataset,
                });
            cell.values.extend(row.value);
            cell.horizon = cell.horizon.max(row.horizon);
        }
    }
    if cells.is_empty() {
        bail!("the metric tables hold no rows for split '{split}'");
    }
    let mut tables = StaticTables {
        models: vec![],
        dimensions: vec![],
        horizon: None,
        cells: BTreeMap::new(),
        density: BTreeMap::new(),
        dataset: BTreeMap::new(),
    };
    for ((m, d, k), cell) in cells {
        if !tables.models.contains(&m) {
            tables.models.push(m.clone());
        }
        if d != "all" && !tables.dimensions.contains(&d) {
            tables.dimensions.push(d.clone());
        }
        if k == "r2_L" {
            tables.horizon = cell.horizon;
        }
        if k == "r2" {
            tables.density.insert(m.clone(), cell.density);
            tables.dataset.insert(m.clone(), cell.dataset);
        }
        let folds = cell.values.len();
        tables.cells.insert(
            (m, d, k),
            Aggregate {
                mean: kahan_mean(&cell.values),
                ci: ci90(welford_std(&cell.values).unwrap_or(0.0), folds),
                folds,
                positive: cell.values.iter().filter(|v| **v > 0.0).count(),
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
