//! `mbrl report sweep`: Table 3 of a sweep folder (every cell that has a complete epoch, as
//! `report loop` shows it), the cells not started, and the sweep file's published values
//! beside ours; from the run folders alone, so it works while the sweep runs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;

use super::loop_report;
use crate::sweep::{PaperValues, Sweep};

/// What `write` saved.
pub(crate) struct SweepReport {
    pub text: String,
    /// The learning curves (none before any cell has an epoch).
    pub curves: Option<PathBuf>,
}

/// Writes `out` (Markdown) and, beside it, the learning curves of the sweep in `folder`.
pub(crate) fn write(folder: &Path, out: &Path) -> Result<SweepReport> {
    let sweep = Sweep::of_folder(folder, u64::MAX)?;
    let (mut started, mut waiting) = (vec![], vec![]);
    for cell in &sweep.cells {
        let dir = folder.join(&cell.name);
        let mut epochs = 0;
        for &seed in &cell.run.config.seeds {
            let seed_dir = crate::mbrl_loop::seed_dir(&dir, seed);
            epochs += crate::mbrl_loop::read_epoch_rows(&seed_dir.join("epochs.parquet"))?.len();
        }
        if epochs == 0 {
            waiting.push(cell.name.clone());
        } else {
            started.push((cell, dir));
        }
    }
    let (mut text, curves) = if started.is_empty() {
        (
            "# MBRL loop\n\nNo cell of this sweep has a complete epoch yet.\n".to_string(),
            None,
        )
    } else {
        let dirs: Vec<PathBuf> = started.iter().map(|(_, d)| d.clone()).collect();
        let summary = loop_report::summarize(&dirs, None, None)?;
        let (mut text, curves) = loop_report::write_report(&summary, out)?;
        let beside: Vec<(&loop_report::RunSummary, &PaperValues)> = started
            .iter()
            .zip(&summary)
            .filter_map(|((cell, _), run)| {
                sweep
                    .file
                    .paper_values(&cell.run.config.system, &cell.run.config.model)
                    .map(|v| (run, v))
            })
            .collect();
        if !beside.is_empty() {
            text += &paper_table(&beside);
        }
        (text, Some(curves))
    };
    if !waiting.is_empty() {
        text += &format!("\nNot started: {}.\n", waiting.join(", "));
    }
    crate::output::write_bytes(out, text.as_bytes())?;
    Ok(SweepReport { text, curves })
}

fn value(v: Option<f64>, ci: Option<f64>, scale: f64) -> String {
    match (v, ci) {
        (None, _) => "–".to_string(),
        (Some(v), None) => format!("{:.0}", v * scale),
        (Some(v), Some(ci)) => format!("{:.0} ± {:.0}", v * scale, ci * scale),
    }
}

/// Our cells beside the values the sweep file quotes, with their sources.
fn paper_table(rows: &[(&loop_report::RunSummary, &PaperValues)]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "\n## Beside the published values\n");
    let _ = writeln!(
        s,
        "| system | model | seeds | epochs | RMAR/1e-3 | RMAR/1e-3, published | MRCP(70) | MRCP(70), published | source |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for (run, paper) in rows {
        let c = loop_report::table_cells(run);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            run.system,
            run.model,
            c.seeds,
            c.epochs,
            c.rmar,
            value(paper.rmar, paper.rmar_ci, 1e3),
            c.mrcp,
            value(paper.mrcp, paper.mrcp_ci, 1.0),
            paper.source
        );
    }
    let _ = writeln!(
        s,
        "\nPublished values as the sweep file's `[paper]` table quotes them; ours by this report's definitions (the authors' code's are in the table above)."
    );
    s
}
