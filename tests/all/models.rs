//! System models trained on the paper authors' raw-angle linear data.

use crate::common;

/// As the binary does at start-up, before any test of this process runs a tensor operation:
/// MKL's automatic branch blocks a batched GEMM differently from the same GEMMs alone.
fn pin() {
    mbrl::determinism::pin_cpu_kernels();
}

use mbrl::model::{self, Density, ModelSpec, Predictive, TrainOptions, Transitions};
use mbrl::trace::csv_io;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn linear_data() -> Transitions {
    let trace = csv_io::import(
        &common::reference_csv("acrobot", "linear"),
        mbrl::system_by_name("acrobot").unwrap(),
        "linear",
    )
    .unwrap();
    Transitions::from_trace(&trace).unwrap()
}

/// Episodes 0–7 for training, 8–9 held out.
fn split(data: &Transitions) -> (Transitions, Transitions) {
    let held_out = [8, 9];
    (
        data.select(&data.rows_of_episodes(&held_out, false)),
        data.select(&data.rows_of_episodes(&held_out, true)),
    )
}

fn spec(name: &str, epochs: usize) -> ModelSpec {
    // ARLin is closed-form: it has no epochs to set.
    let overrides = if name == "arlin" {
        vec![]
    } else {
        vec![format!("epochs={epochs}")]
    };
    ModelSpec::parse(name, &overrides).unwrap()
}

use common::one_step_r2;

#[test]
fn every_model_beats_a_one_step_r2_floor() {
    pin();
    let (train, test) = split(&linear_data());
    let cases = [
        ("arlin", 1, 0.55),
        ("darnn", 20, 0.80),
        ("darnn_det", 20, 0.80),
        ("dmdn:10", 20, 0.60),
        ("dmdn_det:10", 20, 0.60),
        ("darmdn:10", 20, 0.75),
        ("darmdn_det:10", 20, 0.75),
        ("darmdn:1", 20, 0.45),
        ("pets", 10, 0.55),
        ("pets_det", 10, 0.55),
    ];
    let mut report = vec![];
    for (name, epochs, floor) in cases {
        let m = model::fit(&spec(name, epochs), &train, 1).unwrap();
        let r2 = one_step_r2(m.as_ref(), &test);
        report.push(format!("{name}: {r2:.4}"));
        assert!(
            r2 > floor,
            "{name}: one-step R2 {r2:.4} below floor {floor}; all: {report:?}"
        );
        assert_eq!(m.is_deterministic(), name.contains("_det"));
        let predictive = m.predictive(&test).unwrap();
        assert_eq!(
            predictive == Predictive::None,
            name.contains("_det"),
            "{name}"
        );
        assert_eq!(predictive.density(), m.density(), "{name}");
    }
    eprintln!("one-step R2 on held-out episodes: {report:?}");
}

#[test]
fn deterministic_samples_are_means() {
    pin();
    let (train, test) = split(&linear_data());
    let few = test.select(&(0..50).collect::<Vec<_>>());
    for name in ["darmdn_det:10", "dmdn_det:3", "darnn_det", "pets_det"] {
        let m = model::fit(&spec(name, 2), &train, 3).unwrap();
        let a = m
            .sample(&few.observations, &few.actions, &mut rng(0))
            .unwrap();
        let b = m.predict_mean(&few.observations, &few.actions).unwrap();
        assert_eq!(a, b, "{name}: samples must equal means");
    }
}

/// Kolmogorov–Smirnov distance between samples and a CDF.
fn ks(mut samples: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
    samples.sort_by(f64::total_cmp);
    let n = samples.len() as f64;
    samples
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            let f = cdf(x);
            (f - i as f64 / n).abs().max((f - (i + 1) as f64 / n).abs())
        })
        .fold(0.0, f64::max)
}

#[test]
fn samples_follow_the_predictive_distribution() {
    pin();
    let (train, test) = split(&linear_data());
    let n = 4000;
    for name in ["arlin", "darnn", "dmdn:5", "darmdn:10", "pets"] {
        let m = model::fit(&spec(name, 5), &train, 5).unwrap();
        let mut draws_rng = rng(11);
        for row in [3usize, 400] {
            let one = test.select(&vec![row; n]);
            let draws = m
                .sample(&one.observations, &one.actions, &mut draws_rng)
                .unwrap();
            let first: Vec<f64> = draws.chunks(4).map(|c| c[0]).collect();
            let predictive = m.predictive(&test.select(&[row])).unwrap();
            let predictive = predictive.columns().unwrap();
            let d = ks(first, |y| predictive[0].cdf(0, y));
            // 1.95/√n is the 0.1 % critical value.
            assert!(d < 1.95 / (n as f64).sqrt(), "{name} row {row}: KS {d:.4}");
        }
    }
}

#[test]
fn save_then_load_gives_identical_predictions_and_bad_files_are_clear_errors() {
    pin();
    let (train, test) = split(&linear_data());
    let dir = common::tmp();
    let few = test.select(&(0..200).collect::<Vec<_>>());
    for name in [
        "arlin",
        "darnn",
        "dmdn:4",
        "darmdn:10",
        "pets_det",
        "gp",
        "vae",
        "realnvp",
    ] {
        let m = model::fit(&spec(name, 2), &train, 7).unwrap();
        let path = dir.path().join(m.spec().name.file_stem());
        m.save(&path).unwrap();
        let back = model::load(&path).unwrap();
        assert_eq!(back.spec(), m.spec());
        assert_eq!(
            back.predict_mean(&few.observations, &few.actions).unwrap(),
            m.predict_mean(&few.observations, &few.actions).unwrap(),
            "{name}"
        );
        assert_eq!(
            back.predictive(&few).unwrap(),
            m.predictive(&few).unwrap(),
            "{name}"
        );
        let s1 = m
            .sample(&few.observations, &few.actions, &mut rng(5))
            .unwrap();
        let s2 = back
            .sample(&few.observations, &few.actions, &mut rng(5))
            .unwrap();
        assert_eq!(s1, s2, "{name}: same seed, same samples");
        // The Python safetensors reader sees the same file.
        let summary: serde_json::Value =
            serde_json::from_str(&common::python("check_model.py", &[path.to_str().unwrap()]))
                .unwrap();
        assert_eq!(summary["model"], name);
        assert_eq!(summary["source_hash"], train.source_hash);
    }
    // A flipped byte in the weights, a sidecar of another model, a missing file.
    let base = dir.path().join("darmdn_10");
    let weights = base.with_extension("safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    let last = bytes.len() - 10;
    bytes[last] ^= 0xff;
    std::fs::write(&weights, &bytes).unwrap();
    let err = format!("{:#}", model::load(&base).err().unwrap());
    assert!(
        err.contains("darmdn_10") && err.contains("corrupted"),
        "{err}"
    );
    std::fs::copy(dir.path().join("arlin.json"), base.with_extension("json")).unwrap();
    let err = format!("{:#}", model::load(&base).err().unwrap());
    assert!(err.contains("does not match"), "{err}");
    let err = format!(
        "{:#}",
        model::load(&dir.path().join("nothing")).err().unwrap()
    );
    assert!(err.contains("nothing.json"), "{err}");
}

/// Model files the binary wrote before each family had its own configuration struct
/// (`tests/data/before_typed_configs/`: ARLin, and RealNVP@reference with its four
/// non-default keys) load, and predict the means recorded then, bit for bit.
#[test]
fn models_saved_before_the_typed_configurations_load_and_predict_as_then() {
    pin();
    let dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/before_typed_configs");
    let recorded: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("predictions.json")).unwrap())
            .unwrap();
    let rows = |key: &str| -> Vec<f64> {
        recorded[key]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
            .collect()
    };
    let (obs, act) = (rows("obs"), rows("act"));
    for (file, key) in [("arlin", "m1"), ("realnvp_reference", "m11")] {
        let m = model::load(&dir.join(file)).unwrap();
        let mean = m.predict_mean(&obs, &act).unwrap();
        let then = rows(key);
        assert_eq!(mean.len(), then.len(), "{file}");
        for (now, then) in mean.iter().zip(&then) {
            assert_eq!(now.to_bits(), then.to_bits(), "{file}: {now} vs {then}");
        }
    }
}

#[test]
fn batched_training_equals_training_each_model_alone() {
    pin();
    let data = linear_data();
    let fold_a = data.select(&data.rows_of_episodes(&[0, 1, 2, 3, 4], true));
    let fold_b = data.select(&data.rows_of_episodes(&[5, 6, 7, 8, 9], true));
    let probe = data.select(&(0..100).collect::<Vec<_>>());
    for name in ["darmdn:10", "dmdn:3", "darnn", "pets"] {
        // Dropout masks come from one stream per run, so equality needs dropout off.
        let spec = ModelSpec::parse(name, &["epochs=3".into(), "dropout=0.0".into()]).unwrap();
        let options = TrainOptions::default();
        let both = model::fit_many(
            &spec,
            &[fold_a.clone(), fold_b.clone()],
            &[21, 22],
            &options,
            &mut |_| {},
        )
        .unwrap();
        let alone = |fold: &Transitions, seed| {
            model::fit_many(
                &spec,
                std::slice::from_ref(fold),
                &[seed],
                &options,
                &mut |_| {},
            )
            .unwrap()
        };
        let (alone_a, alone_b) = (alone(&fold_a, 21), alone(&fold_b, 22));
        for (batched, alone) in [(&both[0], &alone_a[0]), (&both[1], &alone_b[0])] {
            // The per-epoch losses of every net agree; final weights are the best-validation
            // epoch's, which a last-bit difference in a near tie could move, so they are not
            // compared directly.
            for (eb, ea) in batched
                .training()
                .unwrap()
                .history
                .iter()
                .zip(&alone.training().unwrap().history)
            {
                for (vb, va) in eb
                    .val_loss
                    .iter()
                    .zip(&ea.val_loss)
                    .chain(eb.train_loss.iter().zip(&ea.train_loss))
                {
                    assert!(
                        (vb - va).abs() <= 1e-3 * va.abs().max(1.0),
                        "{name} epoch {}: {vb} vs {va}",
                        eb.epoch
                    );
                }
            }
            assert_eq!(
                batched.training().unwrap().history.len(),
                alone.training().unwrap().history.len()
            );
        }
        let differ = both[0]
            .predict_mean(&probe.observations, &probe.actions)
            .unwrap()
            .iter()
            .zip(
                &both[1]
                    .predict_mean(&probe.observations, &probe.actions)
                    .unwrap(),
            )
            .any(|(a, b)| (a - b).abs() > 1e-3);
        assert!(differ, "{name}: the two folds must give different models");
    }
}

#[test]
fn train_command_writes_a_model_and_rejects_bad_requests() {
    pin();
    let dir = common::tmp();
    let trace = dir.path().join("lin");
    let csv = common::reference_csv("acrobot_sincos", "linear");
    common::ok(&[
        "import",
        csv.to_str().unwrap(),
        "--system",
        "acrobot_sincos",
        "--out",
        trace.to_str().unwrap(),
    ]);
    let out = dir.path().join("models/d1");
    let trace_file = trace.with_extension("parquet");
    let t = trace_file.to_str().unwrap();
    let msg = common::ok(&[
        "train",
        "--model",
        "darmdn:1",
        "--trace",
        t,
        "--out",
        out.to_str().unwrap(),
        "--set",
        "epochs=4",
        "--seed",
        "3",
    ]);
    assert!(msg.contains("5000 transitions"), "{msg}");
    let summary: serde_json::Value =
        serde_json::from_str(&common::python("check_model.py", &[out.to_str().unwrap()])).unwrap();
    assert_eq!(summary["epochs_logged"], 4);
    assert_eq!(summary["system"], "acrobot_sincos");
    assert_eq!(summary["tensors"]["feature_mean"], serde_json::json!([7]));
    let o = out.to_str().unwrap();
    // --preset reference gives every named model the authors' code's settings, read back
    // from the sidecar by Python's json.
    let reference = dir.path().join("models/d1_reference");
    common::ok(&[
        "train",
        "--model",
        "darmdn:1",
        "--preset",
        "reference",
        "--trace",
        t,
        "--out",
        reference.to_str().unwrap(),
        "--set",
        "epochs=2",
    ]);
    let sidecar: serde_json::Value = serde_json::from_str(&common::python(
        "check_model.py",
        &[reference.to_str().unwrap()],
    ))
    .unwrap();
    assert_eq!(sidecar["model"], "darmdn:1@reference", "{sidecar}");
    assert_eq!(sidecar["config"]["standardize"], false, "{sidecar}");
    assert_eq!(sidecar["config"]["plateau_rule"], "torch", "{sidecar}");
    common::fails_with(
        &[
            "train",
            "--model",
            "pets",
            "--preset",
            "reference",
            "--trace",
            t,
            "--out",
            o,
        ],
        "pets has no @reference preset yet",
    );
    // The authors' GP holds starting values for sincos Acrobot only: on another system its
    // preset is refused in one line, before anything is written.
    let raw = dir.path().join("raw_acrobot");
    let raw_csv = common::reference_csv("acrobot", "linear");
    common::ok(&[
        "import",
        raw_csv.to_str().unwrap(),
        "--system",
        "acrobot",
        "--out",
        raw.to_str().unwrap(),
    ]);
    let raw_trace = raw.with_extension("parquet");
    common::fails_with(
        &[
            "train",
            "--model",
            "gp@reference",
            "--trace",
            raw_trace.to_str().unwrap(),
            "--out",
            o,
        ],
        "gp@reference holds starting values for acrobot_sincos only, not for acrobot",
    );
    // The first model's training again under a global flag: its stderr, and whether its
    // weights are the first model's bit for bit.
    let retrain = |flag: &str, value: &str| {
        let other = dir
            .path()
            .join(format!("models/d1_{}{value}", flag.trim_start_matches('-')));
        let (ok, _, err) = common::run(&[
            flag,
            value,
            "train",
            "--model",
            "darmdn:1",
            "--trace",
            t,
            "--out",
            other.to_str().unwrap(),
            "--set",
            "epochs=4",
            "--seed",
            "3",
        ]);
        assert!(ok, "{flag} {value}: {err}");
        let same = common::sha(&other.with_extension("safetensors"))
            == common::sha(&out.with_extension("safetensors"));
        (err, same)
    };
    // Without a GPU, --device cuda says it trains on the CPU and gives the CPU's model bit for
    // bit; auto falls back silently.
    if !tch::Cuda::is_available() {
        for (device, says) in [("cuda", true), ("auto", false)] {
            let (err, same) = retrain("--device", device);
            assert_eq!(
                err.contains("--device cuda: libtorch sees no CUDA device"),
                says,
                "{err}"
            );
            assert!(same, "{device}");
        }
    }
    // Training steps split between threads of our own give the same model bit for bit
    // (DARMDN(1) on cos/sin Acrobot: 6 nets, so 2 and 3 workers both split them).
    for workers in ["2", "3"] {
        assert!(retrain("--workers", workers).1, "--workers {workers}");
    }
    common::fails_with(
        &["train", "--model", "gpt", "--trace", t, "--out", o],
        "unknown model 'gpt'",
    );
    common::fails_with(
        &[
            "train", "--model", "dmdn", "--trace", t, "--out", o, "--set", "wdith=3",
        ],
        "dmdn has no key 'wdith'",
    );
    common::fails_with(
        &[
            "train", "--model", "dmdn", "--trace", t, "--out", o, "--set", "lr",
        ],
        "key=value",
    );
    common::fails_with(
        &[
            "train",
            "--model",
            "dmdn",
            "--trace",
            "/no/trace.parquet",
            "--out",
            o,
        ],
        "no such trace",
    );
    // An absurd learning rate makes every retry blow up: a clear error, not a silent NaN model.
    let err = common::fails_with(
        &[
            "train", "--model", "dmdn:3", "--trace", t, "--out", o, "--set", "epochs=5", "--set",
            "lr=1e6",
        ],
        "diverged",
    );
    assert!(err.contains("lin.parquet"), "{err}");
}

/// The paper's other model families (GP, conditional VAE, RealNVP) on the same held-out
/// episodes; the density-free ones are scored through KDEs.
#[test]
fn gp_vae_and_realnvp_beat_a_one_step_r2_floor() {
    pin();
    let (train, test) = split(&linear_data());
    let mut report = vec![];
    for (name, epochs, floor, density) in [
        ("gp", 50, 0.85, Density::Exact),
        ("vae", 15, 0.55, Density::Kde),
        ("realnvp", 15, 0.55, Density::Kde),
    ] {
        let started = std::time::Instant::now();
        // Fewer inducing points than the preset keep the test quick; the fit is still sparse.
        let spec = ModelSpec::parse(name, &[format!("epochs={epochs}")]).unwrap();
        let spec = if name == "gp" {
            ModelSpec::parse(name, &[format!("epochs={epochs}"), "inducing=200".into()]).unwrap()
        } else {
            spec
        };
        let m = model::fit(&spec, &train, 3).unwrap();
        let r2 = one_step_r2(m.as_ref(), &test);
        report.push(format!(
            "{name}: {r2:.4} ({:.1} s)",
            started.elapsed().as_secs_f64()
        ));
        assert!(
            r2 > floor,
            "{name}: one-step R2 {r2:.4} below floor {floor}; all: {report:?}"
        );
        assert_eq!(m.density(), density);
        let few = test.select(&(0..300).collect::<Vec<_>>());
        let predictive = m.predictive(&few).unwrap();
        assert_eq!(predictive.density(), density);
        let cols = predictive.columns().expect("a density").to_vec();
        for (j, col) in cols.iter().enumerate() {
            for i in 0..few.len() {
                let y = few.next[i * few.observation_dim + j];
                let p = col.density(i, y);
                assert!(p.is_finite() && p >= 0.0, "{name} dim {j} row {i}: p {p}");
                let c = col.cdf(i, y);
                assert!((0.0..=1.0).contains(&c), "{name}: cdf {c}");
            }
        }
        // Scoring twice gives the same numbers (the KDE draws do not use the sampling RNG).
        let _ = m
            .sample(&few.observations, &few.actions, &mut rng(1))
            .unwrap();
        assert_eq!(
            m.predictive(&few).unwrap().columns().unwrap(),
            &cols[..],
            "{name}"
        );
    }
    eprintln!("one-step R2 on held-out episodes: {report:?}");
}

/// One call draws 500 queries, a dimension at a time; the draws differ per query and follow
/// the predictive mean and variance.
#[test]
fn gp_samples_500_queries_in_one_call() {
    pin();
    let (train, test) = split(&linear_data());
    let spec = ModelSpec::parse("gp", &["epochs=30".into(), "inducing=200".into()]).unwrap();
    let m = model::fit(&spec, &train, 2).unwrap();
    let row = test.select(&vec![17; 500]);
    let draws = m
        .sample(&row.observations, &row.actions, &mut rng(9))
        .unwrap();
    assert_eq!(draws.len(), 500 * 4);
    let d = 4;
    let mean = m
        .predict_mean(&row.observations[..d], &row.actions[..1])
        .unwrap();
    let predictive = m.predictive(&row.select(&[0])).unwrap();
    let cols = predictive.columns().unwrap();
    // Dimension 0 is not conditioned on drawn dimensions, so its draws are N(mean, σ²).
    let first: Vec<f64> = (0..500).map(|i| draws[i * d]).collect();
    let mut distinct = first.clone();
    distinct.sort_by(f64::total_cmp);
    distinct.dedup();
    assert_eq!(distinct.len(), 500, "every query gets its own draw");
    let avg = first.iter().sum::<f64>() / 500.0;
    let sd = (first.iter().map(|v| (v - avg).powi(2)).sum::<f64>() / 499.0).sqrt();
    let sigma = cols[0].sigmas[0];
    assert!(
        (avg - mean[0]).abs() < 4.0 * sigma / 500f64.sqrt(),
        "mean {avg} vs {}",
        mean[0]
    );
    assert!((sd / sigma - 1.0).abs() < 0.15, "sd {sd} vs σ {sigma}");
    assert_eq!(
        m.sample(&row.observations, &row.actions, &mut rng(9))
            .unwrap(),
        draws
    );
}

/// `--set plateau_rule=torch` is a setting kept with the model: the sidecar stores it, the
/// loaded model has it, and a default sidecar has no such key (files written before the key
/// existed read the same). The rules themselves are checked on synthetic losses in the
/// engine's unit tests: on this data, with dropout's noise in the validation loss, they
/// gave identical schedules (no new loss landed within 1e-4 of the best).
#[test]
fn the_plateau_rule_is_a_setting_kept_with_the_model() {
    pin();
    let (train, _) = split(&linear_data());
    let fit = |rule: Option<&str>| {
        let mut sets = vec!["epochs=5".to_string()];
        sets.extend(rule.map(|r| format!("plateau_rule={r}")));
        model::fit(&ModelSpec::parse("darmdn:1", &sets).unwrap(), &train, 5).unwrap()
    };
    let dir = common::tmp();
    for (rule, has_key) in [(None, false), (Some("torch"), true)] {
        let m = fit(rule);
        let path = dir.path().join(rule.unwrap_or("default"));
        m.save(&path).unwrap();
        let json = std::fs::read_to_string(path.with_extension("json")).unwrap();
        assert_eq!(
            json.contains("\"plateau_rule\": \"torch\""),
            has_key,
            "{json}"
        );
        // Every key of the family is stored, the default's value too.
        assert!(json.contains("\"plateau_rule\": \""), "{json}");
        let loaded = model::load(&path).unwrap();
        assert_eq!(loaded.spec(), m.spec());
        let trainer = loaded.spec().config.trainer().unwrap();
        let want = if has_key {
            model::PlateauRule::Torch
        } else {
            model::PlateauRule::SignAware
        };
        assert_eq!(trainer.plateau_rule, want);
    }
}

#[test]
fn stop_at_floor_ends_the_fit_at_the_first_epoch_with_every_rate_at_the_floor() {
    pin();
    let data = linear_data();
    let small = data.select(&(0..500).collect::<Vec<_>>());
    // A schedule that cuts at every epoch without improvement, down to 1e-5 in three cuts.
    let spec = |stop: bool| {
        ModelSpec::parse(
            "darnn",
            &[
                "epochs=80".into(),
                "plateau_patience=0".into(),
                "plateau_cooldown=0".into(),
                "min_lr=1e-5".into(),
                format!("stop_at_floor={stop}"),
            ],
        )
        .unwrap()
    };
    let fit = |stop: bool| {
        model::fit_many(
            &spec(stop),
            std::slice::from_ref(&small),
            &[3],
            &TrainOptions::default(),
            &mut |_| {},
        )
        .unwrap()
        .remove(0)
    };
    let (full, stopped) = (fit(false), fit(true));
    assert_eq!(full.training().unwrap().history.len(), 80);
    // The first epoch after which every net trains at the floor, read off the full fit.
    let last = full
        .training()
        .unwrap()
        .history
        .iter()
        .position(|r| r.lr.iter().all(|&lr| lr <= 1e-5))
        .expect("the schedule reaches its floor within 80 epochs");
    assert!(last < 79, "reached the floor only at the end");
    assert_eq!(stopped.training().unwrap().history.len(), last + 1);
    // Up to there the two fits are the same fit, epoch for epoch.
    for (a, b) in stopped
        .training()
        .unwrap()
        .history
        .iter()
        .zip(&full.training().unwrap().history)
    {
        assert_eq!(a.val_loss, b.val_loss);
        assert_eq!(a.lr, b.lr);
    }
    // The key is kept with the model, on or off.
    let on = serde_json::to_value(spec(true)).unwrap();
    let off = serde_json::to_value(spec(false)).unwrap();
    assert_eq!(on["config"]["stop_at_floor"], true);
    assert_eq!(off["config"]["stop_at_floor"], false, "{off}");
}

#[test]
fn drop_last_skips_only_an_incomplete_last_minibatch() {
    pin();
    let small = linear_data().select(&(0..500).collect::<Vec<_>>());
    // 500 rows, a 0.2 validation share: 400 training rows.
    let fit = |batch: usize, drop: bool| {
        let spec = ModelSpec::parse(
            "darmdn:2",
            &[
                "epochs=4".into(),
                "width=16".into(),
                "val_fraction=0.2".into(),
                format!("batch={batch}"),
                format!("drop_last={drop}"),
            ],
        )
        .unwrap();
        let m = model::fit_many(
            &spec,
            std::slice::from_ref(&small),
            &[7],
            &TrainOptions::default(),
            &mut |_| {},
        )
        .unwrap()
        .remove(0);
        let history = &m.training().unwrap().history;
        history
            .iter()
            .map(|r| r.val_loss.clone())
            .collect::<Vec<_>>()
    };
    // 50 divides 400: no minibatch is incomplete, the same fit either way, to the bit.
    assert_eq!(fit(50, true), fit(50, false));
    // 60 does not (6 full minibatches and 40 rows): the seventh is skipped, so the fits part.
    assert_ne!(fit(60, true), fit(60, false));
}

#[test]
fn a_warm_started_fit_starts_from_the_earlier_weights_and_refuses_another_architecture() {
    use mbrl::model::SplitRule;
    use std::rc::Rc;
    pin();
    let data = linear_data();
    let small = data.select(&(0..600).collect::<Vec<_>>());
    let stable = SplitRule::Stable { key: 5 };
    let spec = |extra: &[&str]| {
        let mut o: Vec<String> = vec!["epochs=3".into(), "width=20".into()];
        o.extend(extra.iter().map(|s| s.to_string()));
        ModelSpec::parse("darmdn:3", &o).unwrap()
    };
    let fit = |spec: &ModelSpec, options: &TrainOptions| {
        model::fit_many(
            spec,
            std::slice::from_ref(&small),
            &[11],
            options,
            &mut |_| {},
        )
        .map(|mut v| v.remove(0))
    };
    let stable_options = TrainOptions {
        split: stable,
        ..TrainOptions::default()
    };
    let earlier = fit(&spec(&[]), &stable_options).unwrap();
    let dir = common::tmp();
    let path = dir.path().join("earlier");
    earlier.save(&path).unwrap();
    let weights = |spec: &ModelSpec| model::starting_weights(&path, spec, "acrobot");
    // A learning rate far below one f32 ulp of any weight: Adam's steps cannot move a weight,
    // so the kept weights are the starting ones, bit for bit, and nothing else.
    let frozen = spec(&["lr=1e-30", "min_lr=1e-31", "epochs=2"]);
    let warm = fit(
        &frozen,
        &TrainOptions {
            initial: Some(Rc::new(weights(&frozen).unwrap())),
            ..stable_options.clone()
        },
    )
    .unwrap();
    // The saved tensors, read back by an independent safetensors reader: the parameters
    // equal the starting ones bit for bit, and so do the standardisers (the stable split gives
    // the same validation rows). Batch-norm statistics are buffers, not weights: training
    // updates them even when no weight can move.
    let tensors = |m: &dyn mbrl::SystemModel, name: &str| {
        let path = dir.path().join(name);
        m.save(&path).unwrap();
        let file = path.with_extension("safetensors");
        let read = common::python("read_safetensors.py", &[file.to_str().unwrap()]);
        serde_json::from_str::<serde_json::Value>(&read).unwrap()
    };
    let (earlier_tensors, warm_tensors) = (
        tensors(earlier.as_ref(), "earlier_again"),
        tensors(warm.as_ref(), "warm"),
    );
    for name in [
        "params",
        "feature_mean",
        "feature_std",
        "target_mean",
        "target_std",
    ] {
        assert_eq!(warm_tensors[name], earlier_tensors[name], "{name}");
    }
    assert_eq!(warm.training().unwrap().history.len(), 2);
    assert_eq!(
        warm.training().unwrap().val_transitions,
        earlier.training().unwrap().val_transitions
    );
    // Without the starting weights the same frozen fit keeps a fresh initialisation.
    let cold = fit(&frozen, &stable_options).unwrap();
    assert_ne!(
        tensors(cold.as_ref(), "cold")["params"],
        earlier_tensors["params"]
    );
    // Another width is another parameter layout; another family another model.
    let wider = spec(&["width=30"]);
    let e = fit(
        &wider,
        &TrainOptions {
            initial: Some(Rc::new(weights(&wider).unwrap())),
            ..stable_options.clone()
        },
    )
    .err()
    .expect("a wider net cannot start from these weights");
    assert!(
        format!("{e:#}").contains("warm start needs a model of the same configuration"),
        "{e:#}"
    );
    let Err(e) = weights(&ModelSpec::parse("darnn", &[]).unwrap()) else {
        panic!("another family");
    };
    assert!(
        format!("{e:#}").contains("cannot warm-start a darnn model"),
        "{e:#}"
    );
    // Families fitted without gradient steps refuse starting weights.
    let e = model::fit_many(
        &ModelSpec::parse("arlin", &[]).unwrap(),
        std::slice::from_ref(&small),
        &[1],
        &TrainOptions {
            initial: Some(Rc::new(weights(&spec(&[])).unwrap())),
            ..TrainOptions::default()
        },
        &mut |_| {},
    )
    .err()
    .expect("arlin has no weights to start from");
    assert!(
        format!("{e:#}").contains("cannot start from earlier weights"),
        "{e:#}"
    );
}

/// The GPU path (only libtorch operations: autograd steps and the tensor Adam, data and
/// weights on the options' device) run on the CPU, against the CPU path with the same
/// autograd steps and the fused Adam loop: the same numbers bit for bit, so the device code
/// is the CPU code's arithmetic, not an approximation of it. Against the hand-written fused
/// steps its first epoch agrees to rounding.
#[test]
fn the_device_path_computes_the_cpu_paths_numbers() {
    pin();
    let data = linear_data();
    let small = data.select(&(0..800).collect::<Vec<_>>());
    let probe = data.select(&(900..1000).collect::<Vec<_>>());
    for (name, extra) in [
        ("darmdn:3", vec![]),
        ("darnn", vec!["amsgrad=false"]),
        ("pets", vec![]),
        ("vae", vec![]),
        ("realnvp", vec!["weight_decay=1e-4"]),
    ] {
        let mut overrides = vec!["epochs=4".to_string()];
        overrides.extend(extra.iter().map(|s| s.to_string()));
        let spec = ModelSpec::parse(name, &overrides).unwrap();
        let fit = |options: TrainOptions| {
            model::fit_many(
                &spec,
                std::slice::from_ref(&small),
                &[7],
                &options,
                &mut |_| {},
            )
            .unwrap()
            .remove(0)
        };
        let autograd = fit(TrainOptions {
            fused_steps: false,
            ..TrainOptions::default()
        });
        let device_path = fit(TrainOptions {
            libtorch_only: true,
            device: tch::Device::Cpu,
            ..TrainOptions::default()
        });
        let fused = fit(TrainOptions::default());
        let history = |m: &dyn model::SystemModel| m.training().unwrap().history.clone();
        assert_eq!(history(&*device_path), history(&*autograd), "{name}");
        let mean = |m: &dyn model::SystemModel| {
            m.predict_mean(&probe.observations, &probe.actions).unwrap()
        };
        assert_eq!(mean(&*device_path), mean(&*autograd), "{name}");
        assert_eq!(device_path.training().unwrap().trained_on, "cpu");
        // Training amplifies last-bit differences, so only the first epoch is compared.
        let (d, f) = (&history(&*device_path)[0], &history(&*fused)[0]);
        for (a, b) in d.train_loss.iter().zip(&f.train_loss) {
            assert!(
                (a - b).abs() <= 1e-4 * b.abs().max(1.0),
                "{name}: {a} vs {b}"
            );
        }
    }
}

/// `standardize=false` trains on raw values (the authors' DARMDN code does): a model that
/// still predicts, and a setting the sidecar keeps (its identity standardisers are checked
/// beside the nets, in `model::families::mdn`'s unit tests).
#[test]
fn a_model_can_train_on_raw_values() {
    pin();
    let (train, test) = split(&linear_data());
    let raw = ModelSpec::parse(
        "darmdn:1",
        &["epochs=30".into(), "standardize=false".into()],
    )
    .unwrap();
    let fit = |spec: &ModelSpec| {
        model::fit_many(
            spec,
            std::slice::from_ref(&train),
            &[4],
            &TrainOptions::default(),
            &mut |_| {},
        )
        .unwrap()
        .remove(0)
    };
    let m = fit(&raw);
    let r2 = one_step_r2(m.as_ref(), &test);
    assert!(r2 > 0.5, "one-step R2 {r2}");
    let dir = common::tmp();
    let path = dir.path().join("raw");
    m.save(&path).unwrap();
    let back = model::load(&path).unwrap();
    assert!(!back.spec().config.trainer().unwrap().standardize);
    assert_eq!(
        back.predict_mean(&test.observations[..40], &test.actions[..10])
            .unwrap(),
        m.predict_mean(&test.observations[..40], &test.actions[..10])
            .unwrap()
    );
    // The authors' code's DARMDN (@reference) trains on raw values too, and its model keeps
    // its name and settings through the sidecar.
    let reference = ModelSpec::parse("darmdn:1@reference", &["epochs=2".into()]).unwrap();
    let r = fit(&reference);
    let rpath = dir.path().join("reference");
    r.save(&rpath).unwrap();
    let back = model::load(&rpath).unwrap();
    assert_eq!(back.spec().name.to_string(), "darmdn:1@reference");
    let t = back.spec().config.trainer().unwrap();
    assert!(!t.standardize && t.plateau_rule == model::PlateauRule::Torch);
    // The default standardises, and a sidecar without the key reads as the default.
    let standard = ModelSpec::parse("darmdn:1", &[]).unwrap();
    assert!(standard.config.trainer().unwrap().standardize);
    common::fails_with(
        &[
            "train",
            "--model",
            "darmdn:1",
            "--trace",
            "x",
            "--out",
            "y",
            "--set",
            "standardize=2",
        ],
        "standardize must be true or false",
    );
}
