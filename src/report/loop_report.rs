//! `mbrl report loop`: the paper's Table 3 (RMAR and MRCP(70) per model and system, mean ±
//! 90 % CI over seeds) and the learning curves, from the epoch rows of loop runs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use polars::prelude::{df, ParquetWriter};

use crate::mbrl_loop::metrics::{mar, mrcp, reference as authors, rmar};
use crate::mbrl_loop::{read_config, read_run_rows, EpochRow};
use crate::stats::{ci90, five_epoch_mean, sample_mean_std};

pub(crate) struct SeedSummary {
    pub seed: u64,
    pub epochs: usize,
    pub mar: f64,
    pub rmar: f64,
    pub mrcp: Option<usize>,
    /// MRCP(70) as the authors' code counts it.
    pub mrcp_authors: Option<usize>,
    /// MR per epoch (1-based epoch at index epoch − 1).
    pub mr: Vec<f64>,
    /// Model training time of the last epoch (the most data), when the run logged it.
    pub last_train_s: Option<f64>,
    /// Median over epochs of the per-episode p50 planning latency.
    pub plan_p50_s: Option<f64>,
    /// The seed's CPU hours over its epochs, when every trained epoch logged its CPU time.
    pub cpu_hours: Option<f64>,
    /// Retried fits of the seed's trained epochs (epochs whose fit failed its health check
    /// and was fitted again), and of those the ones planned with though unhealthy; None
    /// when no epoch recorded its health (runs from before the check).
    pub retried_fits: Option<(usize, usize)>,
    /// A live process holds the seed's lock (set by `summarize`; rows alone cannot tell).
    pub running: bool,
}

/// Per-seed MAR, RMAR and MRCP(70) of a run's rows, against `reference` = (MAR_ran,
/// MAR_opt); without reference scores RMAR is NaN and MRCP(70) undefined (None).
pub(crate) fn summarize_rows(
    rows: &[EpochRow],
    steps: usize,
    reference: Option<(f64, f64)>,
) -> Result<Vec<SeedSummary>> {
    let (ran, opt) = reference.unwrap_or((f64::NAN, f64::NAN));
    let mut seeds: Vec<u64> = rows.iter().map(|r| r.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    seeds
        .into_iter()
        .map(|seed| {
            let mut mine: Vec<&EpochRow> = rows.iter().filter(|r| r.seed == seed).collect();
            mine.sort_by_key(|r| r.epoch);
            if mine.iter().enumerate().any(|(i, r)| r.epoch != i + 1) {
                bail!("seed {seed}: epochs are not 1..N without gaps");
            }
            let mr: Vec<f64> = mine.iter().map(|r| r.mean_reward).collect();
            let m = mar(&mr);
            let mut latencies: Vec<f64> = mine.iter().filter_map(|r| r.plan_p50_s).collect();
            latencies.sort_by(f64::total_cmp);
            Ok(SeedSummary {
                seed,
                epochs: mr.len(),
                mar: m,
                rmar: rmar(m, ran, opt),
                mrcp: reference.and_then(|_| mrcp(&mr, steps, 0.7, ran, opt)),
                mrcp_authors: reference.and_then(|_| authors::mrcp(&mr, steps, 0.7, ran, opt)),
                last_train_s: mine.last().and_then(|r| r.train_s),
                plan_p50_s: latencies.get(latencies.len() / 2).copied(),
                cpu_hours: mine
                    .iter()
                    .filter(|r| r.epoch > 1)
                    .map(|r| r.cpu_s)
                    .sum::<Option<f64>>()
                    .map(|s| s / 3600.0),
                retried_fits: {
                    let recorded: Vec<&&EpochRow> =
                        mine.iter().filter(|r| r.fit_retries.is_some()).collect();
                    (!recorded.is_empty()).then(|| {
                        let retried = recorded
                            .iter()
                            .filter(|r| r.fit_retries.unwrap_or(0) > 0)
                            .count();
                        let unhealthy = recorded
                            .iter()
                            .filter(|r| r.fit_unhealthy == Some(true))
                            .count();
                        (retried, unhealthy)
                    })
                },
                running: false,
                mr,
            })
        })
        .collect()
}

pub(crate) struct RunSummary {
    pub system: String,
    pub model: String,
    pub planner: String,
    pub seeds: Vec<SeedSummary>,
    /// N and the number of seeds the run was started with (a run in progress has fewer).
    pub planned_epochs: usize,
    pub planned_seeds: usize,
    /// System steps per epoch (T).
    pub steps: usize,
    /// (epoch, mean MR over seeds, 5-epoch centred running mean of that)
    pub curve: Vec<(i64, f64, f64)>,
    /// (MAR_ran, MAR_opt) the run was scored against, if its system has them.
    pub reference: Option<(f64, f64)>,
}

/// The learning curve of a run: per epoch, the mean MR over the seeds that have it, and
/// its centred 5-epoch running mean.
fn learning_curve(rows: &[EpochRow]) -> Vec<(i64, f64, f64)> {
    let mut epochs: Vec<usize> = rows.iter().map(|r| r.epoch).collect();
    epochs.sort_unstable();
    epochs.dedup();
    let mr: Vec<f64> = epochs
        .iter()
        .map(|&e| {
            let v: Vec<f64> = rows
                .iter()
                .filter(|r| r.epoch == e)
                .map(|r| r.mean_reward)
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        })
        .collect();
    let smooth = five_epoch_mean(&mr);
    epochs
        .iter()
        .zip(mr)
        .zip(smooth)
        .map(|((&e, m), s)| (e as i64, m, s))
        .collect()
}

/// The reference scores of a system: its own (MAR_ran, MAR_opt), each replaceable by an
/// override; None when the system has none and no override gives both.
pub(crate) fn reference_of(
    system: &str,
    mar_random: Option<f64>,
    mar_optimum: Option<f64>,
) -> Result<Option<(f64, f64)>> {
    let own = crate::system::reference_scores(system)?;
    Ok(
        match (
            mar_random.or(own.map(|r| r.mar_random)),
            mar_optimum.or(own.map(|r| r.mar_optimum)),
        ) {
            (Some(ran), Some(opt)) => Some((ran, opt)),
            _ => None,
        },
    )
}

/// Summaries of loop runs, each scored against its system's reference scores (or the
/// overrides).
pub(crate) fn summarize(
    runs: &[PathBuf],
    mar_random: Option<f64>,
    mar_optimum: Option<f64>,
) -> Result<Vec<RunSummary>> {
    if runs.is_empty() {
        bail!("no run folder given");
    }
    runs.iter()
        .map(|run| {
            let config = read_config(run)?;
            let rows = read_run_rows(run, &config.seeds)?;
            let reference = reference_of(&config.system, mar_random, mar_optimum)?;
            let mut seeds = summarize_rows(&rows, config.steps, reference)
                .with_context(|| run.display().to_string())?;
            for x in &mut seeds {
                x.running = crate::mbrl_loop::running_pid(&crate::mbrl_loop::seed_dir(run, x.seed))
                    .is_some();
            }
            // A warm-started run is another protocol: say so wherever the model is named.
            let model = match config.warm() {
                Some(warm) => {
                    let mut label = format!("{} (warm start {}", config.model, warm.epochs);
                    if let Some(lr) = warm.lr {
                        label += &format!(", lr {lr:e}");
                    }
                    if config.warm_start_from.is_some() {
                        label += &format!(", from epoch {}", warm.from);
                    }
                    label + ")"
                }
                None => config.model.clone(),
            };
            Ok(RunSummary {
                seeds,
                curve: learning_curve(&rows),
                planned_epochs: config.epochs,
                planned_seeds: config.seeds.len(),
                steps: config.steps,
                reference,
                system: config.system,
                model,
                planner: config.planner,
            })
        })
        .collect()
}

/// One run's Table 3 cells, formatted: what `render` prints and a sweep's comparison with the
/// paper reuses.
pub(crate) struct TableCells {
    pub seeds: String,
    pub epochs: String,
    pub rmar: String,
    pub mrcp: String,
    pub reached: String,
    pub rmar_authors: String,
    pub mrcp_authors: String,
}

pub(crate) fn table_cells(r: &RunSummary) -> TableCells {
    // Once a seed has finished, the unfinished seeds would pull the mean towards
    // their early epochs: score the finished ones and count the others apart.
    let finished: Vec<&SeedSummary> = r
        .seeds
        .iter()
        .filter(|x| x.epochs == r.planned_epochs)
        .collect();
    let scored: Vec<&SeedSummary> = if finished.is_empty() {
        r.seeds.iter().collect()
    } else {
        finished
    };
    let unscored = r.seeds.len() - scored.len();
    let rm: Vec<f64> = scored.iter().map(|x| x.rmar).collect();
    let (m, sd) = sample_mean_std(&rm);
    let reached: Vec<f64> = scored
        .iter()
        .filter_map(|x| x.mrcp.map(|v| v as f64))
        .collect();
    // One value has no spread to show.
    let pm = |sd: f64, n: usize, scale: f64| {
        if n < 2 {
            String::new()
        } else {
            format!(" ± {:.0}", ci90(sd, n) * scale)
        }
    };
    let no_reference = rm.iter().any(|v| v.is_nan());
    let mrcp = if no_reference {
        "n/a".to_string()
    } else if reached.is_empty() {
        "never".to_string()
    } else {
        let (mm, msd) = sample_mean_std(&reached);
        format!("{mm:.0}{}", pm(msd, reached.len(), 1.0))
    };
    let lo = scored.iter().map(|x| x.epochs).min().unwrap_or(0);
    let hi = scored.iter().map(|x| x.epochs).max().unwrap_or(0);
    let epochs = match (lo == r.planned_epochs, lo == hi) {
        (true, _) => lo.to_string(),
        (false, true) => format!("{lo} of {} (unfinished)", r.planned_epochs),
        (false, false) => format!("{lo}–{hi} of {} (unfinished)", r.planned_epochs),
    };
    let mut seeds = if scored.len() == r.planned_seeds {
        scored.len().to_string()
    } else {
        format!("{} of {}", scored.len(), r.planned_seeds)
    };
    if unscored > 0 {
        let _ = write!(seeds, " (+{unscored} unfinished, not scored)");
    }
    let rmar = if no_reference {
        let mars: Vec<f64> = scored.iter().map(|x| x.mar).collect();
        let (mm, msd) = sample_mean_std(&mars);
        let spread = if mars.len() < 2 {
            String::new()
        } else {
            format!(" ± {:.3}", ci90(msd, mars.len()))
        };
        format!(
            "n/a: {} has no reference scores (MAR {mm:.3}{spread})",
            r.system
        )
    } else {
        format!("{:.0}{}", m * 1e3, pm(sd, rm.len(), 1e3))
    };
    let (rmar_authors, mrcp_authors) = match r.reference {
        None => ("n/a".to_string(), "n/a".to_string()),
        Some((ran, opt)) => {
            let mrs: Vec<Vec<f64>> = scored.iter().map(|x| x.mr.clone()).collect();
            let (v, ci) = authors::rmar_pooled(&mrs, ran, opt);
            let rmar = if ci.is_finite() {
                format!("{:.0} ± {:.0}", v * 1e3, ci * 1e3)
            } else {
                format!("{:.0}", v * 1e3)
            };
            let reached: Vec<f64> = scored
                .iter()
                .filter_map(|x| x.mrcp_authors.map(|v| v as f64))
                .collect();
            // The code's mean over all seeds: one seed that never gets there makes it ∞.
            let mrcp = if reached.len() < scored.len() {
                format!("∞ ({}/{} reached)", reached.len(), scored.len())
            } else {
                let (mm, ci) = authors::mean_ci_ddof0(&reached);
                if reached.len() < 2 {
                    format!("{mm:.0}")
                } else {
                    format!("{mm:.0} ± {ci:.0}")
                }
            };
            (rmar, mrcp)
        }
    };
    TableCells {
        reached: format!("{}/{}", reached.len(), scored.len()),
        seeds,
        epochs,
        rmar,
        mrcp,
        rmar_authors,
        mrcp_authors,
    }
}

pub(crate) fn render(runs: &[RunSummary]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# MBRL loop (mean ± 90 % CI over seeds)\n");
    let _ = writeln!(
        s,
        "| system | model | planner | seeds | epochs | RMAR/1e-3 | MRCP(70) | reached | RMAR/1e-3, authors' code | MRCP(70), authors' code |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for r in runs {
        let c = table_cells(r);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.system,
            r.model,
            r.planner,
            c.seeds,
            c.epochs,
            c.rmar,
            c.mrcp,
            c.reached,
            c.rmar_authors,
            c.mrcp_authors
        );
    }
    let _ = writeln!(s, "\nRMAR = (MAR − MAR_ran) / (MAR_opt − MAR_ran), MAR over epochs ≥ N/2; MRCP(70) in system steps, over the seeds that reached it. The authors' code (`ramp-kits/rl_simulator`) computes them differently, shown in the last two columns: MAR over the epochs after N/2 (50 of 100, ours 51), RMAR's CI over the per-epoch MRs of all seeds pooled with numpy's ddof-0 standard deviation (ours: over the seeds' RMARs), and MRCP(70) = (τ − 1)·T with a zero-padded centred 5-epoch mean, averaged over all seeds (∞ if one never gets there; ours τ·T, the window shrinking at the ends, over the seeds that reached it). Unfinished seeds (fewer epochs than planned) are not scored once a seed of the same run has finished; a run with no finished seed is scored on the epochs it has (N = epochs done). In the per-seed table, \"running\" means a live process holds the seed's lock and \"stopped\" that it waits for `mbrl loop --resume`; CPU h is the seed's process CPU time over its trained epochs (`cpu_s` in `epochs.parquet`), – when an epoch predates that column or was rebuilt after a kill. Fits retried: the trained epochs whose model failed its health check and was fitted again (`fit_retries` in `epochs.parquet`; \"unhealthy\": planned with though it never passed, `--keep-unhealthy`), – for runs from before the check.");
    render_seeds(&mut s, runs);
    s
}

/// Every seed on its own, so a wide CI can be traced to the seed behind it, with the cost of
/// its last epoch (the most data), its typical planning latency and its CPU hours.
fn render_seeds(s: &mut String, runs: &[RunSummary]) {
    let _ = writeln!(s, "\n## Per seed\n");
    let _ = writeln!(
        s,
        "| system | model | planner | seed | epochs | MAR | RMAR/1e-3 | MRCP(70) | last epoch: steps, train s | plan p50 ms | CPU h | fits retried |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    let or_dash = |v: Option<String>| v.unwrap_or_else(|| "–".to_string());
    for r in runs {
        for x in &r.seeds {
            let running = match (x.epochs < r.planned_epochs, x.running) {
                (false, _) => "",
                (true, true) => " (running)",
                (true, false) => " (stopped)",
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {}{running} | {:.4} | {} | {} | {}, {} | {} | {} | {} |",
                r.system,
                r.model,
                r.planner,
                x.seed,
                x.epochs,
                x.mar,
                if r.reference.is_some() {
                    format!("{:.0}", x.rmar * 1e3)
                } else {
                    "n/a".to_string()
                },
                match (r.reference, x.mrcp) {
                    (None, _) => "n/a".to_string(),
                    (Some(_), None) => "never".to_string(),
                    (Some(_), Some(v)) => v.to_string(),
                },
                x.epochs * r.steps,
                or_dash(x.last_train_s.map(|t| format!("{t:.1}"))),
                or_dash(x.plan_p50_s.map(|t| format!("{:.1}", t * 1e3))),
                or_dash(x.cpu_hours.map(|h| format!("{h:.2}"))),
                or_dash(x.retried_fits.map(|(retried, unhealthy)| {
                    if unhealthy > 0 {
                        format!("{retried} ({unhealthy} unhealthy)")
                    } else {
                        retried.to_string()
                    }
                })),
            );
        }
    }
}

/// Writes the learning curves (run, epoch, mean MR over seeds, its 5-epoch running mean).
pub(crate) fn write_curves(runs: &[RunSummary], path: &Path) -> Result<()> {
    let mut labels = vec![];
    let mut epochs = vec![];
    let mut mr = vec![];
    let mut smooth = vec![];
    for r in runs {
        for &(e, m, sm) in &r.curve {
            labels.push(format!("{}/{}/{}", r.system, r.model, r.planner));
            epochs.push(e);
            mr.push(m);
            smooth.push(sm);
        }
    }
    let mut df = df!(
        "run" => labels,
        "epoch" => epochs,
        "mean_reward" => mr,
        "mean_reward_smoothed" => smooth,
    )?;
    crate::output::write_verified(
        path,
        |file| {
            ParquetWriter::new(file).finish(&mut df)?;
            Ok(())
        },
        crate::output::verify_parquet,
    )
}

/// The learning curves as an SVG figure: per run the mean MR over seeds (thin) and its
/// 5-epoch running mean (thick), with MAR_opt and MAR_ran as reference lines.
pub(crate) fn curves_svg(runs: &[RunSummary]) -> String {
    use super::svg::{render, Mark, Panel};
    const COLORS: [&str; 6] = [
        "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
    ];
    let last = runs
        .iter()
        .flat_map(|r| r.curve.iter().map(|c| c.0))
        .max()
        .unwrap_or(1) as f64;
    let mut marks = vec![];
    if let Some((ran, opt)) = runs.iter().find_map(|r| r.reference) {
        marks.extend([
            Mark::Line {
                points: vec![(1.0, opt), (last, opt)],
                color: "#000000",
                opacity: 0.5,
                width: 1.0,
            },
            Mark::Line {
                points: vec![(1.0, ran), (last, ran)],
                color: "#888888",
                opacity: 0.5,
                width: 1.0,
            },
        ]);
    }
    let mut legend = vec![];
    for (i, r) in runs.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        marks.push(Mark::Line {
            points: r.curve.iter().map(|c| (c.0 as f64, c.1)).collect(),
            color,
            opacity: 0.35,
            width: 1.0,
        });
        marks.push(Mark::Line {
            points: r.curve.iter().map(|c| (c.0 as f64, c.2)).collect(),
            color,
            opacity: 1.0,
            width: 2.5,
        });
        legend.push((color, format!("{} {} {}", r.system, r.model, r.planner)));
    }
    render(&[Panel {
        title: "Mean reward per epoch (mean over seeds; thick: 5-epoch running mean; lines: MAR_opt, MAR_ran)".into(),
        x_label: "epoch".into(),
        y_label: "mean reward".into(),
        marks,
        legend,
    }])
}

/// Writes the report of `summary` to `out` (Markdown), with its learning curves beside it
/// (`OUT.curves.svg`, linked from the Markdown, and `OUT.curves.parquet`); returns the
/// Markdown and the curves table's path.
pub(crate) fn write_report(summary: &[RunSummary], out: &Path) -> Result<(String, PathBuf)> {
    let mut text = render(summary);
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    let svg = out.with_extension("curves.svg");
    crate::output::write_bytes(&svg, curves_svg(summary).as_bytes())?;
    let name = svg
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    text.push_str(&format!("\n![learning curves]({name})\n"));
    crate::output::write_bytes(out, text.as_bytes())?;
    let curves = out.with_extension("curves.parquet");
    write_curves(summary, &curves)?;
    Ok((text, curves))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seed(seed: u64, epochs: usize, rmar: f64, mrcp: Option<usize>) -> SeedSummary {
        SeedSummary {
            seed,
            epochs,
            mar: 0.0,
            rmar,
            mrcp,
            mrcp_authors: mrcp.map(|v| v - 200),
            mr: vec![],
            last_train_s: Some(epochs as f64),
            plan_p50_s: Some(0.025),
            cpu_hours: None,
            retried_fits: None,
            running: false,
        }
    }

    #[test]
    fn the_authors_statistics_are_shown_beside_ours() {
        let rows: Vec<EpochRow> = [(0, [0.0, 0.0, 3.0, 4.0]), (1, [0.0, 0.0, 5.0, 8.0])]
            .iter()
            .flat_map(|(seed, mr)| {
                mr.iter()
                    .enumerate()
                    .map(move |(i, &m)| EpochRow::of_episode(*seed, i + 1, m, (i + 1) * 200))
            })
            .collect();
        let seeds = summarize_rows(&rows, 200, Some((1.0, 3.0))).unwrap();
        let table = render(&[RunSummary {
            planned_epochs: 4,
            planned_seeds: 2,
            reference: Some((1.0, 3.0)),
            ..run(seeds)
        }]);
        // Pooled windows {3, 4, 5, 8}: mean 5, so RMAR (5 − 1)/2 = 2; population sd √(14/4),
        // CI 1.645·√3.5/√4 / 2 = 0.769. MRCP: seed 1's zero-padded mean at epoch 2 is
        // (0 + 0 + 5 + 8)/5 = 2.6 > 1 + 0.7·2, counted (2 − 1)·200; seed 0 never gets there,
        // which makes the code's mean over seeds infinite.
        assert!(
            table.contains("| 2000 ± 769 | ∞ (1/2 reached) |"),
            "{table}"
        );
    }

    fn run(seeds: Vec<SeedSummary>) -> RunSummary {
        RunSummary {
            system: "acrobot".into(),
            model: "darmdn:10".into(),
            planner: "rs:100".into(),
            seeds,
            planned_epochs: 100,
            planned_seeds: 3,
            steps: 200,
            curve: vec![],
            reference: Some((0.1, 2.0)),
        }
    }

    #[test]
    fn unfinished_seeds_are_left_out_once_one_has_finished() {
        let live = SeedSummary {
            running: true,
            ..seed(1, 30, 0.7, Some(1000))
        };
        let table = render(&[
            run(vec![
                seed(0, 100, 0.9, Some(2000)),
                seed(1, 100, 0.8, Some(3000)),
                seed(2, 15, 0.1, None),
            ]),
            run(vec![seed(0, 40, 0.5, None), live]),
        ]);
        // RMAR 0.9 and 0.8: mean 0.85, sample std 0.1/√2, so the 90 % CI is
        // 1.645 · (0.1/√2) / √2 = 0.08225, printed ×1e3 as 82.
        let want =
            "| acrobot | darmdn:10 | rs:100 | 2 of 3 (+1 unfinished, not scored) | 100 | 850 ± 82 |";
        assert!(table.contains(&want), "{table}");
        assert!(table.contains("| 2/2 |"), "{table}");
        // No seed finished: all of them are scored on what they have.
        assert!(
            table.contains("| 2 of 3 | 30–40 of 100 (unfinished) | 600 ± "),
            "{table}"
        );
        assert!(table.contains("| 1000 | 1/2 |"), "{table}");
        // The per-seed table lists every seed, unfinished ones marked running or stopped,
        // with its own scores.
        assert!(
            table.contains(
                "| acrobot | darmdn:10 | rs:100 | 1 | 30 (running) | 0.0000 | 700 | 1000 |"
            ),
            "{table}"
        );
        assert!(
            table.contains("| acrobot | darmdn:10 | rs:100 | 2 | 15 (stopped) | 0.0000 | 100 | never | 3000, 15.0 | 25.0 |"),
            "{table}"
        );
        assert!(
            table.contains("| acrobot | darmdn:10 | rs:100 | 0 | 100 | 0.0000 | 900 | 2000 | 20000, 100.0 | 25.0 |"),
            "{table}"
        );
    }
}
