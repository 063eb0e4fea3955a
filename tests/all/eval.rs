//! Static evaluation end to end: cross-validation, metric table, logged futures, report.

use crate::common;

use std::path::Path;

use common::{fails_with, ok, python, s, tmp};
use mbrl::metrics::fold_episodes;
use mbrl::metrics::r2;
use mbrl::trace::{self, futures_io, ReadMode};

fn import(dir: &Path, system: &str, set: &str) -> std::path::PathBuf {
    let out = dir.join(format!("{system}_{set}"));
    let csv = common::reference_csv(system, set);
    ok(&[
        "import",
        s(&csv),
        "--system",
        system,
        "--policy",
        set,
        "--out",
        s(&out),
    ]);
    out.with_extension("parquet")
}

/// The committed Table-4 runs (ten folds, times and fit retries recorded once per fold, two
/// tables at once): `report static`'s cells against polars' own group-by.
#[test]
fn the_report_aggregates_the_committed_tables_as_polars_does() {
    let reports = Path::new(env!("CARGO_MANIFEST_DIR")).join("reports");
    let cases: [(&[&str], &str); 4] = [
        (&["static_acrobot_linear_health/metrics.parquet"], "valid"),
        (
            &["static_acrobot_sincos_random_test/metrics.parquet"],
            "test",
        ),
        (&["static_acrobot_linear/metrics.parquet"], "valid"),
        (
            &[
                "static_acrobot_sincos_random_gp_test/metrics.parquet",
                "static_acrobot_sincos_random_gp_test/metrics_reference.parquet",
            ],
            "test",
        ),
    ];
    for (files, split) in cases {
        let paths: Vec<std::path::PathBuf> = files.iter().map(|f| reports.join(f)).collect();
        let tables = mbrl::report::aggregate(&paths, split).unwrap();
        let mut args = vec![split];
        args.extend(paths.iter().map(|p| s(p)));
        let by_polars: serde_json::Map<String, serde_json::Value> =
            serde_json::from_str(&python("report_cells.py", &args)).unwrap();
        assert_eq!(tables.cells.len(), by_polars.len(), "{files:?}");
        let mut null_means = 0;
        let mut retried = 0;
        for ((model, dim, metric), cell) in &tables.cells {
            let want = &by_polars[&format!("{model}|{dim}|{metric}")];
            let n = want["n"].as_u64().unwrap() as usize;
            assert_eq!(
                (cell.folds, cell.positive as u64),
                (n, want["positive"].as_u64().unwrap())
            );
            match (cell.mean, want["mean"].as_f64()) {
                (Some(got), Some(mean)) => {
                    assert!(
                        (got - mean).abs() <= 1e-12 * mean.abs().max(1.0),
                        "{model} {dim} {metric}: {got} vs {mean}"
                    );
                    let sd = want["sd"].as_f64().unwrap_or(0.0);
                    let ci = if n > 1 {
                        1.645 * sd / (n as f64).sqrt()
                    } else {
                        0.0
                    };
                    assert!(
                        (cell.ci - ci).abs() <= 1e-12 * ci.max(1e-300),
                        "{model} {dim} {metric}: ci {} vs {ci}",
                        cell.ci
                    );
                }
                (None, None) => null_means += 1,
                (got, mean) => panic!("{model} {dim} {metric}: {got:?} vs {mean:?}"),
            }
            if metric == "fit_retries" {
                retried += cell.positive;
            }
            if metric == "r2" {
                assert_eq!(tables.density[model], want["density"].as_str().unwrap());
                assert_eq!(tables.dataset[model], want["dataset"].as_str().unwrap());
            }
            if metric == "r2_L" {
                assert_eq!(tables.horizon, want["horizon"].as_i64());
            }
        }
        assert_eq!(null_means, 0, "{files:?}");
        // The health run retried two fits (docs/health.md): the count of positive values is
        // exercised there.
        if files[0].starts_with("static_acrobot_linear_health") {
            assert!(retried > 0, "{files:?}");
        }
    }
}

#[test]
fn folds_partition_the_episodes_without_leaks() {
    let episodes: Vec<u32> = (0..10).collect();
    for k in [2, 3, 4, 10] {
        let folds = fold_episodes(&episodes, k).unwrap();
        assert_eq!(folds.len(), k);
        let mut all: Vec<u32> = folds.iter().flatten().copied().collect();
        all.sort_unstable();
        assert_eq!(all, episodes, "every episode is held out exactly once");
        let sizes: Vec<usize> = folds.iter().map(Vec::len).collect();
        assert!(
            sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1,
            "{sizes:?}"
        );
    }
    assert!(fold_episodes(&episodes, 11)
        .unwrap_err()
        .to_string()
        .contains("at least 11 episodes"));
    assert!(fold_episodes(&episodes, 1).is_err());
    // The fold's training rows never include a held-out episode.
    let csv = common::reference_csv("acrobot", "random");
    let t =
        trace::csv_io::import(&csv, mbrl::system_by_name("acrobot").unwrap(), "random").unwrap();
    let data = mbrl::model::Transitions::from_trace(&t).unwrap();
    for held in fold_episodes(&data.episodes(), 5).unwrap() {
        let train = data.select(&data.rows_of_episodes(&held, false));
        assert!(train.episode.iter().all(|e| !held.contains(e)));
        assert_eq!(train.len() + 500 * held.len(), data.len());
    }
}

#[test]
fn eval_writes_a_polars_readable_table_and_the_futures_it_scored() {
    let dir = tmp();
    let train = import(dir.path(), "acrobot", "linear");
    let test = import(dir.path(), "acrobot", "random");
    let out = dir.path().join("report");
    let msg = ok(&[
        "eval",
        "--models",
        "arlin,darmdn_det:10,dmdn:3",
        "--train",
        s(&train),
        "--test",
        s(&test),
        "--out",
        s(&out),
        "--folds",
        "2",
        "--set",
        "epochs=3",
        "--starts",
        "20",
        "--futures",
        "10",
        "--seed",
        "4",
        "--log-futures",
        "all",
    ]);
    assert!(msg.contains("metrics.parquet"), "{msg}");
    let summary: serde_json::Value = serde_json::from_str(&python(
        "check_metrics.py",
        &[s(&out.join("metrics.parquet"))],
    ))
    .unwrap();
    let schema = &summary["schema"];
    for (name, dtype) in [
        ("system", "String"),
        ("dataset", "String"),
        ("model", "String"),
        ("fold", "Int64"),
        ("split", "String"),
        ("dimension", "String"),
        ("metric", "String"),
        ("horizon", "Int64"),
        ("value", "Float64"),
        ("density", "String"),
        ("note", "String"),
    ] {
        assert_eq!(schema[name], dtype, "column {name}: {schema}");
    }
    assert_eq!(schema.as_object().unwrap().len(), 11);
    assert_eq!(summary["folds"], serde_json::json!([0, 1]));
    assert_eq!(
        summary["splits"],
        serde_json::json!(["test", "train", "valid"])
    );
    assert_eq!(summary["dimensions"].as_array().unwrap().len(), 5);
    // rows: per model, fold: train (5 dims × 4, and r2_circ of the two angles) + valid and
    // test (5 × 6 each, and r2_circ, r2_circ_L of the two angles) + 2 times; and, for the
    // two trained models, the fit's health (fit_retries, fit_unhealthy).
    assert_eq!(
        summary["rows"],
        3 * 2 * ((20 + 2) + (30 + 4) + (30 + 4) + 2) + 2 * 2 * 2
    );
    let cells = &summary["cells"];
    assert_eq!(
        cells["darmdn_det:10/lr"]["nulls"], 2,
        "deterministic: no density"
    );
    assert_eq!(cells["darmdn_det:10/ks_L"]["nulls"], 2);
    assert_eq!(cells["dmdn:3/lr"]["nulls"], 0);
    let arlin_r2 = cells["arlin/r2"]["mean"].as_f64().unwrap();
    assert!(
        arlin_r2 > 0.5 && arlin_r2 < 0.9,
        "ARLin one-step R2 {arlin_r2}"
    );
    assert!(cells["arlin/lr"]["mean"].as_f64().unwrap() > 1.0);

    // The futures file holds exactly the scored futures, and they reproduce R2(L).
    let mcap = python(
        "check_mcap.py",
        &[s(&out.join("futures.mcap")), &common::schemas_dir()],
    );
    let mcap: serde_json::Value = serde_json::from_str(&mcap).unwrap();
    // per fold and scored split (valid, test): 20 starts × (10 + 1 + 10) futures
    assert_eq!(mcap["topics"]["/acrobot/future"], 2 * 2 * 20 * 21);
    let (_, logged) = futures_io::read(&out.join("futures.mcap")).unwrap();
    let valid = trace::read_trace(&train, ReadMode::Strict).unwrap();
    let fold0: Vec<_> = logged
        .iter()
        .filter(|f| f.model == "dmdn:3" && f.fold == 0 && f.split == "valid")
        .collect();
    assert_eq!(fold0.len(), 200);
    let mut starts: Vec<(u32, u32)> = fold0
        .iter()
        .map(|f| (f.start_episode, f.start_step))
        .collect();
    starts.dedup();
    let mut r2_dims = vec![];
    for j in 0..4 {
        let mut pred = vec![];
        let mut truth = vec![];
        for &(e, st) in &starts {
            let fs: Vec<_> = fold0
                .iter()
                .filter(|f| (f.start_episode, f.start_step) == (e, st))
                .collect();
            pred.push(fs.iter().map(|f| f.observations[10][j]).sum::<f64>() / fs.len() as f64);
            let ep = valid.episodes.iter().find(|x| x.index == e).unwrap();
            truth.push(ep.observations[st as usize + 10][j]);
            assert_eq!(
                fs[0].observations[0], ep.observations[st as usize],
                "a future starts at the record"
            );
            assert_eq!(
                fs[0].actions,
                ep.actions[st as usize..st as usize + 10].to_vec()
            );
        }
        r2_dims.push(r2(&pred, &truth));
    }
    let from_logs = r2_dims.iter().sum::<f64>() / 4.0;
    let rows = mbrl_table_value(&out, "dmdn:3", 0, "valid", "r2_L");
    assert!(
        (from_logs - rows).abs() < 1e-12,
        "logged futures give R2(L) {from_logs}, table says {rows}"
    );

    // The report aggregates with polars into the paper's table.
    let report = ok(&["report", "static", s(&out)]);
    // With a test trace, the report shows the test split (as the paper's Table 4) and says so.
    assert!(
        report.contains("(test split, mean ± 90 % CI over 2 folds)")
            && report.contains("Scored on the test split: a separate test trace"),
        "{report}"
    );
    let valid = ok(&[
        "report",
        "static",
        s(&out),
        "--split",
        "valid",
        "--out",
        "-",
    ]);
    assert!(valid.contains("(valid split, "), "{valid}");
    assert!(report.contains("| model | LR | OR/1e-4 | R2/1e-4 | KS/1e-3 | R2(10)/1e-4 | KS(10)/1e-3 | trt/min | tst/s |"), "{report}");
    for m in ["arlin", "darmdn_det:10", "dmdn:3"] {
        assert!(report.contains(&format!("| {m} |")), "{report}");
    }
    let det_row = report
        .lines()
        .find(|l| l.starts_with("| darmdn_det:10 |"))
        .unwrap();
    assert!(det_row.contains("—"), "{det_row}");
    assert!(report.contains("## dmdn:3 per dimension (densities: exact)"));
    assert!(out.join("table.md").exists());
    // The report embeds its figures: calibration plots and simulated-futures figures.
    let table = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(
        table.contains("![calibration of dmdn:3](calibration_dmdn_3.svg)"),
        "{table}"
    );
    assert!(
        table.contains("![simulated futures of arlin](futures_arlin.svg)"),
        "{table}"
    );
    let figs: serde_json::Value = serde_json::from_str(&python(
        "check_svg.py",
        &[
            s(&out.join("calibration_dmdn_3.svg")),
            s(&out.join("futures_arlin.svg")),
        ],
    ))
    .unwrap();
    assert!(
        figs["calibration_dmdn_3.svg"]["circles"].as_u64().unwrap() > 400,
        "{figs}"
    );
    // 4 panels × (10 futures + past + future) lines
    assert_eq!(figs["futures_arlin.svg"]["polylines"], 4 * 12, "{figs}");
    assert!(
        figs["futures_arlin.svg"]["polyline_points"]
            .as_u64()
            .unwrap()
            > 400,
        "{figs}"
    );
    let test_report = ok(&[
        "report",
        "static",
        s(&out),
        "--split",
        "test",
        "--out",
        s(&dir.path().join("t.md")),
    ]);
    assert!(test_report.contains("test split"));
    // A table written elsewhere gets its figures beside it, so that every image link resolves.
    let elsewhere = dir.path().join("elsewhere");
    let table = std::fs::read_to_string(elsewhere.join("t.md")).unwrap_or_default();
    assert!(table.is_empty(), "nothing there before");
    ok(&[
        "report",
        "static",
        s(&out),
        "--out",
        s(&elsewhere.join("t.md")),
    ]);
    let table = std::fs::read_to_string(elsewhere.join("t.md")).unwrap();
    let links: Vec<&str> = table
        .split("](")
        .skip(1)
        .filter_map(|rest| rest.split_once(')').map(|(link, _)| link))
        .collect();
    assert_eq!(links.len(), 2 * 3 - 1, "{table}");
    for link in links {
        assert!(
            elsewhere.join(link).is_file(),
            "{link} is not beside {table}"
        );
    }

    // Published values beside ours: an R2 no model reaches (arlin is short on it), one every
    // model beats (dmdn:3 meets it), and a data set we did not score (not shown).
    let paper = dir.path().join("paper.toml");
    std::fs::write(
        &paper,
        "[acrobot_linear.arlin]\nr2 = 1.5\nsource = \"unreachable\"\n\
         [acrobot_linear.\"dmdn:3\"]\nr2 = -1e9\nr2_l = -1e9\nsource = \"trivial\"\n\
         [acrobot_random.\"darmdn_det:10\"]\nr2 = 0.5\nsource = \"elsewhere\"\n",
    )
    .unwrap();
    let beside = ok(&[
        "report",
        "static",
        s(&out),
        "--paper",
        s(&paper),
        "--out",
        "-",
    ]);
    let row = |m: &str| {
        beside
            .lines()
            .find(|l| l.starts_with(&format!("| acrobot_linear | {m} |")))
            .unwrap_or_else(|| panic!("no {m} row beside the published values:\n{beside}"))
            .to_string()
    };
    assert!(
        row("arlin").contains("/ 15000 |") && row("arlin").ends_with("| R2/1e-4 | unreachable |"),
        "{beside}"
    );
    assert!(row("dmdn:3").ends_with("| none | trivial |"), "{beside}");
    assert!(!beside.contains("elsewhere"), "{beside}");
    // A bad file is one line naming it, before anything is written.
    std::fs::write(&paper, "[acrobot_linear.arlin]\nsource = \"no value\"\n").unwrap();
    let table_before = std::fs::read(out.join("table.md")).unwrap();
    let err = fails_with(
        &["report", "static", s(&out), "--paper", s(&paper)],
        "gives no value",
    );
    assert!(err.contains("paper.toml"), "{err}");
    assert_eq!(std::fs::read(out.join("table.md")).unwrap(), table_before);
}

/// The mean over the fold's table rows, read back with the library's own Parquet stack.
#[test]
fn by_default_only_the_reported_split_keeps_its_futures() {
    let dir = tmp();
    let train = import(dir.path(), "acrobot", "linear");
    let test = import(dir.path(), "acrobot", "random");
    let eval = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--models",
            "arlin",
            "--train",
            s(&train),
            "--out",
            s(out),
            "--folds",
            "2",
            "--starts",
            "20",
            "--futures",
            "10",
        ];
        args.extend(extra);
        ok(&args);
        let mcap: serde_json::Value = serde_json::from_str(&python(
            "check_mcap.py",
            &[s(&out.join("futures.mcap")), &common::schemas_dir()],
        ))
        .unwrap();
        mcap
    };
    // With a test trace the report shows test: 2 folds × 20 starts × 10 futures of it alone.
    let with_test = dir.path().join("with_test");
    let mcap = eval(&with_test, &["--test", s(&test)]);
    assert_eq!(
        mcap["topics"]["futures_by_split"],
        serde_json::json!({"test": 400}),
        "{mcap}"
    );
    // Without one, valid; with `all`, both; every split is scored all the same.
    let mcap = eval(&dir.path().join("valid_only"), &[]);
    assert_eq!(
        mcap["topics"]["futures_by_split"],
        serde_json::json!({"valid": 400})
    );
    let all = dir.path().join("all");
    let mcap = eval(&all, &["--test", s(&test), "--log-futures", "all"]);
    assert_eq!(
        mcap["topics"]["futures_by_split"],
        serde_json::json!({"test": 400, "valid": 400})
    );
    for split in ["valid", "test"] {
        assert_eq!(
            mbrl_table_value(&with_test, "arlin", 0, split, "r2_L"),
            mbrl_table_value(&all, "arlin", 0, split, "r2_L"),
            "{split}"
        );
    }
    let size = |d: &Path| std::fs::metadata(d.join("futures.mcap")).unwrap().len();
    assert!(
        size(&with_test) * 3 < size(&all) * 2,
        "{} vs {}",
        size(&with_test),
        size(&all)
    );
}

fn mbrl_table_value(out: &Path, model: &str, fold: i64, split: &str, metric: &str) -> f64 {
    use arrow::array::{Array, Float64Array, Int64Array, StringArray};
    let file = std::fs::File::open(out.join("metrics.parquet")).unwrap();
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
        .unwrap()
        .build()
        .unwrap();
    for batch in reader {
        let b = batch.unwrap();
        let str_col = |n: &str| {
            b.column_by_name(n)
                .unwrap()
                .as_any()
                .downcast_ref::<StringArray>()
                .unwrap()
                .clone()
        };
        let (m, sp, d, k) = (
            str_col("model"),
            str_col("split"),
            str_col("dimension"),
            str_col("metric"),
        );
        let f = b
            .column_by_name("fold")
            .unwrap()
            .as_any()
            .downcast_ref::<Int64Array>()
            .unwrap()
            .clone();
        let v = b
            .column_by_name("value")
            .unwrap()
            .as_any()
            .downcast_ref::<Float64Array>()
            .unwrap()
            .clone();
        for i in 0..b.num_rows() {
            if m.value(i) == model
                && f.value(i) == fold
                && sp.value(i) == split
                && d.value(i) == "all"
                && k.value(i) == metric
            {
                assert!(!v.is_null(i));
                return v.value(i);
            }
        }
    }
    panic!("no row for {model} fold {fold} {split} {metric}");
}

#[test]
fn eval_rejects_bad_requests_before_training() {
    let dir = tmp();
    let train = import(dir.path(), "acrobot", "random");
    let out = dir.path().join("r");
    let base = ["eval", "--train", s(&train), "--out", s(&out)];
    fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
        base.iter().chain(extra).copied().collect()
    }
    fails_with(
        &with(&base, &["--models", "darmdn:10,gpt"]),
        "unknown model 'gpt'",
    );
    fails_with(
        &with(&base, &["--models", "arlin", "--folds", "11"]),
        "at least 11 episodes",
    );
    let sincos = import(dir.path(), "acrobot_sincos", "random");
    fails_with(
        &with(&base, &["--models", "arlin", "--test", s(&sincos)]),
        "expected 'acrobot'",
    );
    // A test trace without any episode.
    let empty = dir.path().join("empty");
    let meta = trace::RunMeta::new(
        mbrl::system_by_name("acrobot").unwrap(),
        "random",
        Some(1),
        10,
    );
    trace::write_trace(
        &trace::Trace {
            meta,
            episodes: vec![],
        },
        &empty,
    )
    .unwrap();
    fails_with(
        &with(
            &base,
            &[
                "--models",
                "arlin",
                "--test",
                s(&empty.with_extension("parquet")),
            ],
        ),
        "empty test trace",
    );
    fails_with(
        &["report", "static", s(&dir.path().join("nothing"))],
        "no such metric table",
    );
}

/// GP, VAE and RealNVP go through the same protocol; the table says how their densities are
/// obtained, and the KDE-scored ones still get every density metric.
#[test]
fn eval_scores_gp_vae_and_realnvp_and_names_their_densities() {
    let dir = tmp();
    let train = import(dir.path(), "acrobot_sincos", "random");
    let out = dir.path().join("report");
    ok(&[
        "eval",
        "--models",
        "gp,vae,realnvp",
        "--train",
        s(&train),
        "--out",
        s(&out),
        "--folds",
        "2",
        "--set",
        "epochs=3",
        "--starts",
        "10",
        "--futures",
        "5",
        "--seed",
        "2",
    ]);
    let summary: serde_json::Value = serde_json::from_str(&python(
        "check_metrics.py",
        &[s(&out.join("metrics.parquet"))],
    ))
    .unwrap();
    assert_eq!(
        summary["density"],
        serde_json::json!({"gp": "exact", "vae": "kde", "realnvp": "kde"})
    );
    let cells = &summary["cells"];
    for m in ["gp", "vae", "realnvp"] {
        for metric in ["lr", "ks", "r2", "r2_L", "ks_L"] {
            let cell = &cells[format!("{m}/{metric}")];
            assert_eq!(cell["nulls"], 0, "{m}/{metric}: {cell}");
        }
        let r2 = cells[format!("{m}/r2")]["mean"].as_f64().unwrap();
        assert!(r2 > 0.3, "{m}: one-step R2 {r2} after 3 epochs");
    }
    // Densities that beat the marginal Gaussian of the targets even after 3 epochs/iterations.
    for m in ["gp", "vae", "realnvp"] {
        let lr = cells[format!("{m}/lr")]["mean"].as_f64().unwrap();
        assert!(lr > 1.5, "{m}: likelihood ratio {lr}");
    }
}
