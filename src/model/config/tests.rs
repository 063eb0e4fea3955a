//! Resolving names, presets and overrides into specs, and reading sidecars back.

use super::*;
use crate::model::families::generative::{
    FirstKept, FlowNormStats, Reconstruction, ScaleOutput, VaeValidation,
};
use crate::model::settings::{KeepWeights, PlateauRule};

#[test]
fn presets_resolve_with_components_and_overrides() {
    let mdn = |name: &str, set: &[&str]| {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        ModelSpec::parse(name, &set)
            .unwrap()
            .config
            .mdn()
            .unwrap()
            .clone()
    };
    let d10 = mdn("darmdn:10", &[]);
    assert_eq!((d10.components, d10.width, d10.trainer.lr), (10, 100, 1e-3));
    let d1 = mdn("darmdn:1", &[]);
    assert_eq!((d1.components, d1.width), (1, 50));
    let pets = mdn("pets", &[]);
    assert_eq!((pets.members, pets.components, pets.width), (5, 1, 200));
    let set = mdn("dmdn:3", &["epochs=7", "lr=1"]);
    assert_eq!(
        (set.components, set.trainer.epochs, set.trainer.lr),
        (3, 7, 1.0)
    );
    let det = ModelSpec::parse("darnn_det", &[]).unwrap().config;
    let t = &det.mdn().unwrap().trainer;
    assert!(det.deterministic && t.batch == 200 && t.val_fraction == 0.05);
    assert!(!ModelSpec::parse("darnn", &[]).unwrap().config.deterministic);
    let gp = ModelSpec::parse("gp", &[]).unwrap().config;
    assert_eq!(gp.gp().unwrap().inducing, 500);
    assert!(gp.mdn().is_err() && gp.generative().is_err());
    assert_eq!(
        ModelSpec::parse("arlin", &[]).unwrap().config.epochs(),
        None
    );
    // @reference lays the authors' code's settings over the paper's preset, then the
    // overrides; a family without one is refused by name.
    let r = mdn("darmdn:10@reference", &[]);
    assert_eq!((r.components, r.width, r.trainer.lr), (10, 50, 1e-3));
    assert!(!r.trainer.standardize && r.trainer.amsgrad);
    assert_eq!(r.trainer.plateau_rule, PlateauRule::Torch);
    assert_eq!(mdn("darmdn:10@reference", &["width=70"]).width, 70);
    let paper = mdn("darmdn:10", &[]);
    assert!(paper.trainer.standardize && paper.trainer.plateau_rule == PlateauRule::SignAware);
    // The generative families: the authors' loss, validation, coupling and statistics
    // keys over the paper's numbers; the paper's preset keeps every default, and the keys
    // are stored (and read back) only when not the default.
    let gen = |name: &str| {
        ModelSpec::parse(name, &[])
            .unwrap()
            .config
            .generative()
            .unwrap()
            .clone()
    };
    let (vae, vae_ref) = (gen("vae"), gen("vae@reference"));
    assert_eq!(
        (vae_ref.reconstruction, vae_ref.vae_validation),
        (Reconstruction::Mean, VaeValidation::PriorDraw)
    );
    assert_eq!((vae_ref.latent, vae_ref.width, vae_ref.layers), (5, 60, 3));
    assert_eq!(vae_ref.trainer.plateau_rule, PlateauRule::Torch);
    assert_eq!(
        (vae.reconstruction, vae.vae_validation),
        (Reconstruction::Sum, VaeValidation::PosteriorMean)
    );
    let nvp = gen("realnvp@reference");
    assert_eq!(
        (nvp.flow_norm_stats, nvp.scale_output, nvp.first_kept),
        (
            FlowNormStats::LastBatch,
            ScaleOutput::Linear,
            FirstKept::Odd
        )
    );
    let t = &nvp.trainer;
    assert_eq!((t.plateau_patience, t.plateau_cooldown), (20, 10));
    assert_eq!(
        (nvp.weight_decay, t.keep_weights),
        (2e-5, KeepWeights::LastEpoch)
    );
    assert_eq!(
        gen("realnvp").trainer.keep_weights,
        KeepWeights::BestValidation
    );
    let stored =
        |name: &str| serde_json::to_value(ModelSpec::parse(name, &[]).unwrap().config).unwrap();
    let (paper, reference) = (stored("realnvp"), stored("realnvp@reference"));
    for (key, default) in [
        ("keep_weights", "best_validation"),
        ("flow_norm_stats", "running_average"),
        ("scale_output", "tanh"),
        ("first_kept", "even"),
    ] {
        assert_eq!(paper[key], default, "{key} in {paper}");
        assert_ne!(reference[key], default, "{key} in {reference}");
    }
    assert_eq!(reference["keep_weights"], "last_epoch");
    let back: ModelConfig = serde_json::from_value(reference).unwrap();
    assert_eq!(
        back,
        ModelSpec::parse("realnvp@reference", &[]).unwrap().config
    );
    assert_eq!(stored("vae@reference")["reconstruction"], "mean");
    let e = format!(
        "{:#}",
        ModelSpec::parse("vae", &["reconstruction=median".into()]).unwrap_err()
    );
    assert!(e.contains("reconstruction must be one of sum, mean"), "{e}");
    let e = format!("{:#}", ModelSpec::parse("pets@reference", &[]).unwrap_err());
    assert!(e.contains("pets has no @reference preset yet"), "{e}");
    let e = format!(
        "{:#}",
        ModelSpec::parse("darmdn:10@authors", &[]).unwrap_err()
    );
    assert!(e.contains("unknown preset set '@authors'"), "{e}");
}

#[test]
fn bad_names_and_overrides_are_errors() {
    let msg = |r: Result<ModelSpec>| format!("{:#}", r.unwrap_err());
    assert!(msg(ModelSpec::parse("gpt", &[])).contains("unknown model 'gpt'"));
    assert!(msg(ModelSpec::parse("gp_det", &[])).contains("unknown model 'gp_det'"));
    assert!(msg(ModelSpec::parse("darmdn:x", &[])).contains("positive integer"));
    assert!(msg(ModelSpec::parse("pets:3", &[])).contains("only dmdn and darmdn"));
    assert!(msg(ModelSpec::parse("dmdn", &["wdith=3".into()])).contains("no key 'wdith'"));
    assert!(msg(ModelSpec::parse("dmdn", &["epochs=-1".into()]))
        .contains("--set 'epochs=-1': epochs must be a whole number in 1..=100000, got -1"));
    assert!(msg(ModelSpec::parse("dmdn", &["lr=0".into()]))
        .contains("lr must be a number in (0, 1000000], got 0"));
    assert!(msg(ModelSpec::parse("dmdn", &["dropout=1".into()])).contains("[0, 1)"));
    assert!(msg(ModelSpec::parse("dmdn", &["width=wide".into()])).contains("got wide"));
    assert!(msg(ModelSpec::parse("darmdn:99999999999", &[])).contains("up to 100"));
    assert!(msg(ModelSpec::parse("gp", &["sparse_above=50000".into()])).contains("0..=20000"));
    assert!(msg(ModelSpec::parse("darmdn", &["layers=2".into()])).contains("odd"));
    // A key of another family names this family and its own keys.
    let gp = msg(ModelSpec::parse("gp", &["dropout=0.2".into()]));
    assert!(
        gp.contains("gp has no key 'dropout'")
            && gp.contains(
                "gp's keys: epochs, inducing, inducing_inputs, init_noise, lr, noise_fit, parameterization, prior_mean, sparse_above"
            ),
        "{gp}"
    );
    assert!(msg(ModelSpec::parse("vae", &["members=3".into()])).contains("vae has no key"));
    assert!(msg(ModelSpec::parse("arlin", &["lr=1".into()])).contains("arlin has no settings"));
    assert!(
        msg(ModelSpec::parse("gp", &["deterministic=true".into()])).contains("the name chooses it")
    );
}

#[test]
fn configurations_are_stored_flat_with_their_own_keys_and_read_old_sidecars() {
    let spec = ModelSpec::parse("gp", &["inducing=7".into()]).unwrap();
    let json = serde_json::to_value(&spec).unwrap();
    assert_eq!(json["name"], "gp");
    let keys: Vec<&String> = json["config"].as_object().unwrap().keys().collect();
    assert_eq!(
        keys,
        [
            "deterministic",
            "epochs",
            "family",
            "inducing",
            "inducing_inputs",
            "init_noise",
            "lr",
            "noise_fit",
            "parameterization",
            "prior_mean",
            "sparse_above"
        ]
    );
    let back: ModelSpec = serde_json::from_value(json).unwrap();
    assert_eq!(back, spec);
    // A sidecar from before the typed configurations: every key, placeholders included.
    let old = r#"{"name": "gp", "config": {"family": "gp", "deterministic": false,
        "components": 1, "layers": 0, "width": 0, "lr": 0.05, "epochs": 50, "batch": 0,
        "val_fraction": 0.0, "dropout": 0.0, "members": 1, "plateau_factor": 1.0,
        "plateau_patience": 0, "plateau_cooldown": 0, "min_lr": 0.0, "retries": 0,
        "weight_decay": 0.0, "latent": 0, "couplings": 0, "kde_samples": 0,
        "sparse_above": 1000, "inducing": 500, "init_noise": 0.0001}}"#;
    let old: ModelSpec = serde_json::from_str(old).unwrap();
    assert_eq!(old, ModelSpec::parse("gp", &[]).unwrap());
}

#[test]
fn shared_overrides_apply_where_the_family_has_the_key() {
    let names: Vec<ModelName> = ["arlin", "darmdn:10", "gp"]
        .iter()
        .map(|n| n.parse().unwrap())
        .collect();
    let specs = resolve_all(&names, &["epochs=3".into(), "dropout=0.2".into()]).unwrap();
    assert_eq!(
        specs[0].config,
        ModelSpec::parse("arlin", &[]).unwrap().config
    );
    let d = specs[1].config.mdn().unwrap();
    assert_eq!((d.trainer.epochs, d.dropout), (3, 0.2));
    assert_eq!(specs[2].config.gp().unwrap().epochs, 3);
    let err = format!(
        "{:#}",
        resolve_all(&names, &["latent=2".into()]).unwrap_err()
    );
    assert!(
        err.contains("none of the models (arlin, darmdn:10, gp) has a key 'latent'"),
        "{err}"
    );
}

#[test]
fn sidecars_written_before_the_typed_configurations_read_as_today() {
    // Specs from sidecars the binary wrote before each family had its own struct
    // (`tests/data/before_typed_configs/specs.json`, one per family and preset set).
    let file: serde_json::Value = serde_json::from_str(include_str!(
        "../../../tests/data/before_typed_configs/specs.json"
    ))
    .unwrap();
    let sidecars = file["sidecars"].as_array().unwrap();
    assert_eq!(sidecars.len(), 11);
    for entry in sidecars {
        let set: Vec<String> = serde_json::from_value(entry["set"].clone()).unwrap();
        let name = entry["model"].as_str().unwrap();
        let now = ModelSpec::parse(name, &set).unwrap();
        let then: ModelSpec = serde_json::from_value(entry["spec"].clone()).unwrap();
        assert_eq!(then, now, "{name} {set:?}");
    }
}
