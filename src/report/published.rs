//! Published Table-4 values (`report static --paper FILE`): a TOML file of a paper's static
//! metrics per (data set, model), shown beside ours with where each value comes from, and
//! which of ours fall short of them.
//!
//! ```toml
//! [acrobot_linear."darmdn:10"]   # data set = the training trace's file stem, then the model
//! lr = 143
//! or = 0.0022                    # fractions, as metrics.parquet holds them
//! r2 = 0.9571
//! r2_l = 0.8065                  # R2 of the L-step futures (the paper's L = 10)
//! source = "Kégl et al. 2021, Table 4"
//! ```

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Deserialize;

use super::static_report::{cell, Aggregate, StaticTables};

/// One model's published values on one data set; each is optional, since a paper does not
/// always print every metric for every model.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub(crate) struct PublishedRow {
    pub lr: Option<f64>,
    pub or: Option<f64>,
    pub r2: Option<f64>,
    pub ks: Option<f64>,
    pub r2_l: Option<f64>,
    pub ks_l: Option<f64>,
    /// Where the values come from (paper, table, version).
    pub source: String,
}

impl PublishedRow {
    /// The value for a metrics.parquet metric column.
    fn value(&self, metric: &str) -> Option<f64> {
        match metric {
            "lr" => self.lr,
            "or" => self.or,
            "r2" => self.r2,
            "ks" => self.ks,
            "r2_L" => self.r2_l,
            "ks_L" => self.ks_l,
            _ => None,
        }
    }
}

/// One compared metric: its metrics.parquet column, Table 4's label (`{L}`: the horizon), the
/// scale and digits it is printed with, and whether higher is better.
struct Column {
    metric: &'static str,
    label: &'static str,
    scale: f64,
    digits: usize,
    higher_is_better: bool,
}

const COLUMNS: [Column; 6] = [
    Column {
        metric: "lr",
        label: "LR",
        scale: 1.0,
        digits: 1,
        higher_is_better: true,
    },
    Column {
        metric: "or",
        label: "OR/1e-4",
        scale: 1e-4,
        digits: 1,
        higher_is_better: false,
    },
    Column {
        metric: "r2",
        label: "R2/1e-4",
        scale: 1e-4,
        digits: 0,
        higher_is_better: true,
    },
    Column {
        metric: "ks",
        label: "KS/1e-3",
        scale: 1e-3,
        digits: 1,
        higher_is_better: false,
    },
    Column {
        metric: "r2_L",
        label: "R2({L})/1e-4",
        scale: 1e-4,
        digits: 0,
        higher_is_better: true,
    },
    Column {
        metric: "ks_L",
        label: "KS({L})/1e-3",
        scale: 1e-3,
        digits: 1,
        higher_is_better: false,
    },
];

/// Data set → model → published values.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Published(pub BTreeMap<String, BTreeMap<String, PublishedRow>>);

/// Reads and checks a published-values file; every problem names the file and the row.
pub(crate) fn read(path: &Path) -> Result<Published> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    parse(&text).with_context(|| path.display().to_string())
}

fn parse(text: &str) -> Result<Published> {
    let rows: BTreeMap<String, BTreeMap<String, PublishedRow>> =
        toml::from_str(text).context("not a published-values file")?;
    for (dataset, models) in &rows {
        for (model, row) in models {
            model
                .parse::<crate::model::ModelName>()
                .with_context(|| format!("[{dataset}.\"{model}\"]: unknown model"))?;
            let given: Vec<f64> = COLUMNS.iter().filter_map(|c| row.value(c.metric)).collect();
            if given.is_empty() {
                bail!("[{dataset}.\"{model}\"] gives no value (lr, or, r2, ks, r2_l, ks_l)");
            }
            if given.iter().any(|v| !v.is_finite()) {
                bail!("[{dataset}.\"{model}\"]: values must be finite numbers");
            }
        }
    }
    Ok(Published(rows))
}

/// Whether ours is short of `published`: its 90 % CI lies wholly on the worse side.
fn short(ours: &Aggregate, published: f64, higher_is_better: bool) -> bool {
    match ours.mean {
        Some(m) if higher_is_better => m + ours.ci < published,
        Some(m) => m - ours.ci > published,
        None => false,
    }
}

fn ours<'a>(t: &'a StaticTables, model: &str, metric: &str) -> Option<&'a Aggregate> {
    t.cells
        .get(&(model.to_string(), "all".to_string(), metric.to_string()))
}

/// The section `report static` appends: each of our models that the file names for its data
/// set, ours beside the published values, and the metrics where ours is short. Empty when the
/// file names none of them.
pub(crate) fn beside(t: &StaticTables, published: &Published) -> String {
    let h = t.horizon.unwrap_or(10);
    let label = |c: &Column| c.label.replace("{L}", &h.to_string());
    let mut rows = String::new();
    for model in &t.models {
        let Some(dataset) = t.dataset.get(model) else {
            continue;
        };
        // A preset set (`@reference`) is ours, not the paper's: its row compares with the
        // model's published values unless the file names the preset set itself.
        let base = model.split('@').next().unwrap_or(model);
        let Some(row) = published
            .0
            .get(dataset)
            .and_then(|m| m.get(model).or_else(|| m.get(base)))
        else {
            continue;
        };
        let mut cells = vec![];
        let mut short_on = vec![];
        for c in &COLUMNS {
            let value = row.value(c.metric);
            let theirs = value.map_or("–".to_string(), |v| {
                format!("{:.*}", c.digits, v / c.scale)
            });
            cells.push(format!(
                "{} / {theirs}",
                cell(t, model, "all", c.metric, c.scale, c.digits)
            ));
            if let (Some(a), Some(v)) = (ours(t, model, c.metric), value) {
                if short(a, v, c.higher_is_better) {
                    short_on.push(label(c));
                }
            }
        }
        let short_on = if short_on.is_empty() {
            "none".to_string()
        } else {
            short_on.join(", ")
        };
        let _ = writeln!(
            rows,
            "| {dataset} | {model} | {} | {short_on} | {} |",
            cells.join(" | "),
            row.source
        );
    }
    if rows.is_empty() {
        return String::new();
    }
    let mut s = String::new();
    let _ = writeln!(s, "\n## Beside the published values\n");
    let _ = writeln!(
        s,
        "Each cell: ours (mean ± 90 % CI over folds) / published.\n"
    );
    let headers: Vec<String> = COLUMNS.iter().map(label).collect();
    let _ = writeln!(
        s,
        "| data set | model | {} | short on | source |",
        headers.join(" | ")
    );
    let _ = writeln!(s, "|---|---|{}---|---|", "---|".repeat(headers.len()));
    s.push_str(&rows);
    let _ = writeln!(
        s,
        "\n*Short on*: the published value lies beyond our 90 % CI on the worse side (higher is better for LR and R2, lower for OR and KS). The published CIs are not in the file, so a published value inside our CI counts as met."
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tables(mean: f64, ci: f64) -> StaticTables {
        let mut t = StaticTables {
            models: vec!["darmdn:10".into()],
            dimensions: vec![],
            horizon: Some(10),
            cells: BTreeMap::new(),
            density: BTreeMap::new(),
            dataset: BTreeMap::from([("darmdn:10".into(), "acrobot_linear".into())]),
        };
        for metric in ["lr", "r2", "or"] {
            t.cells.insert(
                ("darmdn:10".into(), "all".into(), metric.into()),
                Aggregate {
                    mean: Some(mean),
                    ci,
                    folds: 10,
                    positive: 10,
                },
            );
        }
        t
    }

    const FILE: &str =
        "[acrobot_linear.\"darmdn:10\"]\nlr = 0.5\nr2 = 0.9\nor = 0.5\nsource = \"p\"\n";

    #[test]
    fn a_published_value_beyond_our_ci_is_short_and_one_inside_it_is_met() {
        let p = parse(FILE).unwrap();
        // ours 0.8 ± 0.05: LR 0.5 below → met; R2 0.9 above the CI → short; OR 0.5 (lower is
        // better) below our CI → short.
        let s = beside(&tables(0.8, 0.05), &p);
        assert!(s.contains("| acrobot_linear | darmdn:10 |"), "{s}");
        assert!(s.contains("| OR/1e-4, R2/1e-4 |"), "{s}");
        // A CI wide enough to hold both: met everywhere.
        let s = beside(&tables(0.8, 0.35), &p);
        assert!(s.contains("| none |"), "{s}");
        // An @reference row compares with the model's published values.
        let mut reference = tables(0.8, 0.05);
        reference.models = vec!["darmdn:10@reference".into()];
        reference.dataset =
            BTreeMap::from([("darmdn:10@reference".into(), "acrobot_linear".into())]);
        reference.cells = reference
            .cells
            .into_iter()
            .map(|((_, d, k), a)| (("darmdn:10@reference".to_string(), d, k), a))
            .collect();
        let s = beside(&reference, &p);
        assert!(
            s.contains("| acrobot_linear | darmdn:10@reference |")
                && s.contains("| OR/1e-4, R2/1e-4 |"),
            "{s}"
        );
        // Another data set: nothing beside.
        let other = parse(&FILE.replace("acrobot_linear", "acrobot_random")).unwrap();
        assert_eq!(beside(&tables(0.8, 0.05), &other), "");
    }

    #[test]
    fn bad_files_are_refused_naming_the_row() {
        let err = |text: &str| format!("{:#}", parse(text).unwrap_err());
        assert!(err("[acrobot_linear.nosuch]\nlr = 1\nsource = \"p\"\n").contains("nosuch"));
        assert!(err("[acrobot_linear.arlin]\nsource = \"p\"\n").contains("gives no value"));
        assert!(err("[acrobot_linear.arlin]\nlr = 1\n").contains("source"));
        assert!(err("[acrobot_linear.arlin]\nlr = nan\nsource = \"p\"\n").contains("finite"));
        assert!(err("[acrobot_linear.arlin]\nlrr = 1\nsource = \"p\"\n").contains("lrr"));
    }
}
