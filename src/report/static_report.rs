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

use super::ci90;

/// Mean, sample std and count per (model, dimension, metric) of the chosen split.
#[derive(Debug, Clone, PartialEq)]
pub struct Aggregate {
    pub mean: Option<f64>,
    pub ci: f64,
    pub folds: usize,
}

pub struct StaticTables {
    pub models: Vec<String>,
    pub dimensions: Vec<String>,
    pub horizon: Option<i64>,
    /// (model, dimension, metric) → aggregate
    pub cells: BTreeMap<(String, String, String), Aggregate>,
    pub density: BTreeMap<String, String>,
}

fn metrics_file(dir: &Path) -> PathBuf {
    if dir.extension().is_some_and(|e| e == "parquet") {
        dir.to_path_buf()
    } else {
        dir.join("metrics.parquet")
    }
}

/// Loads and aggregates the metric tables of `dirs` for `split` (times come from wherever
/// they were recorded).
pub fn aggregate(dirs: &[PathBuf], split: &str) -> Result<StaticTables> {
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
    let is_time = col("metric")
        .eq(lit("train_s"))
        .or(col("metric").eq(lit("test_s")));
    let chosen = all
        .filter(col("split").eq(lit(split)).or(is_time))
        .group_by([col("model"), col("dimension"), col("metric")])
        .agg([
            col("value").mean().alias("mean"),
            col("value").std(1).alias("std"),
            col("value").count().alias("n"),
            col("horizon").max().alias("horizon"),
            col("density").first().alias("density"),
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
    let horizon = chosen.column("horizon")?.i64()?.clone();
    let density = chosen.column("density")?.str()?.clone();
    let mut tables = StaticTables {
        models: vec![],
        dimensions: vec![],
        horizon: None,
        cells: BTreeMap::new(),
        density: BTreeMap::new(),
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
        }
        let folds = n.get(i).unwrap_or(0) as usize;
        tables.cells.insert(
            (m, d, k),
            Aggregate {
                mean: mean.get(i),
                ci: ci90(std.get(i).unwrap_or(0.0), folds),
                folds,
            },
        );
    }
    Ok(tables)
}

fn cell(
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

/// The Markdown report: the Table-4 summary and one per-dimension table per model.
pub fn render(t: &StaticTables, split: &str) -> String {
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
        "| model | LR | OR/1e-4 | R2/1e-4 | KS/1e-3 | R2({h})/1e-4 | KS({h})/1e-3 | trt/min | tst/s |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for m in &t.models {
        let _ = writeln!(
            s,
            "| {m} | {} | {} | {} | {} | {} | {} | {} | {} |",
            cell(t, m, "all", "lr", 1.0, 1),
            cell(t, m, "all", "or", 1e-4, 1),
            cell(t, m, "all", "r2", 1e-4, 0),
            cell(t, m, "all", "ks", 1e-3, 1),
            cell(t, m, "all", "r2_L", 1e-4, 0),
            cell(t, m, "all", "ks_L", 1e-3, 1),
            cell(t, m, "all", "train_s", 60.0, 2),
            cell(t, m, "all", "test_s", 1.0, 2),
        );
    }
    let _ = writeln!(
        s,
        "\n— : the model has no density (deterministic), so LR, OR, KS and KS(L) do not apply."
    );
    for m in &t.models {
        let how = t.density.get(m).map_or("", String::as_str);
        let _ = writeln!(s, "\n## {m} per dimension (densities: {how})\n");
        let _ = writeln!(
            s,
            "| dimension | LR | OR/1e-4 | R2/1e-4 | KS/1e-3 | R2({h})/1e-4 | KS({h})/1e-3 |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|");
        for d in &t.dimensions {
            let _ = writeln!(
                s,
                "| {d} | {} | {} | {} | {} | {} | {} |",
                cell(t, m, d, "lr", 1.0, 1),
                cell(t, m, d, "or", 1e-4, 1),
                cell(t, m, d, "r2", 1e-4, 0),
                cell(t, m, d, "ks", 1e-3, 1),
                cell(t, m, d, "r2_L", 1e-4, 0),
                cell(t, m, d, "ks_L", 1e-3, 1),
            );
        }
    }
    s
}
