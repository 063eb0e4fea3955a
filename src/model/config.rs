//! Model identities and settings: the typed name a user writes (`darmdn:10`, `pets_det`),
//! the family's TOML preset (`src/model/presets/`), and `--set key=value` overrides, resolved
//! once at the edge into a [`ModelSpec`]. Each family has its own keys; a key a family does
//! not read is an error, never silently ignored.

use std::fmt;
use std::str::FromStr;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    Arlin,
    Darnn,
    Dmdn,
    Darmdn,
    Pets,
    Gp,
    Vae,
    Realnvp,
}

/// Keys every trained net reads (the batched engine's optimiser and schedule).
const ENGINE_KEYS: [&str; 9] = [
    "lr",
    "epochs",
    "batch",
    "val_fraction",
    "plateau_factor",
    "plateau_patience",
    "plateau_cooldown",
    "min_lr",
    "retries",
];

impl Family {
    pub const ALL: [Family; 8] = [
        Family::Arlin,
        Family::Darnn,
        Family::Dmdn,
        Family::Darmdn,
        Family::Pets,
        Family::Gp,
        Family::Vae,
        Family::Realnvp,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Family::Arlin => "arlin",
            Family::Darnn => "darnn",
            Family::Dmdn => "dmdn",
            Family::Darmdn => "darmdn",
            Family::Pets => "pets",
            Family::Gp => "gp",
            Family::Vae => "vae",
            Family::Realnvp => "realnvp",
        }
    }

    /// The family takes a number of mixture components (`dmdn:D`).
    pub fn has_components(self) -> bool {
        matches!(self, Family::Dmdn | Family::Darmdn)
    }

    /// The family has a `_det` variant (samples are the mean).
    pub fn has_deterministic_variant(self) -> bool {
        matches!(
            self,
            Family::Darnn | Family::Dmdn | Family::Darmdn | Family::Pets
        )
    }

    /// The configuration keys this family reads: the only ones its preset and `--set` may
    /// hold.
    pub fn keys(self) -> Vec<&'static str> {
        let own: &[&str] = match self {
            Family::Arlin => return vec![],
            Family::Gp => return vec!["lr", "epochs", "sparse_above", "inducing", "init_noise"],
            Family::Darnn => &["layers", "width", "dropout"],
            Family::Dmdn | Family::Darmdn => &["components", "layers", "width", "dropout"],
            Family::Pets => &["members", "layers", "width", "dropout"],
            Family::Vae => &["layers", "width", "latent", "kde_samples"],
            Family::Realnvp => &["layers", "width", "couplings", "weight_decay", "kde_samples"],
        };
        own.iter().copied().chain(ENGINE_KEYS).collect()
    }

    fn preset(self) -> &'static str {
        match self {
            Family::Arlin => include_str!("presets/arlin.toml"),
            Family::Darnn => include_str!("presets/darnn.toml"),
            Family::Dmdn => include_str!("presets/dmdn.toml"),
            Family::Darmdn => include_str!("presets/darmdn.toml"),
            Family::Pets => include_str!("presets/pets.toml"),
            Family::Gp => include_str!("presets/gp.toml"),
            Family::Vae => include_str!("presets/vae.toml"),
            Family::Realnvp => include_str!("presets/realnvp.toml"),
        }
    }
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A model as the command line names it: family, `_det` variant and `:D` components.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelName {
    pub family: Family,
    /// The `_det` variants: samples are the mean, no density.
    pub deterministic: bool,
    /// `:D`, where given.
    pub components: Option<usize>,
}

/// Model names accepted on the command line (`:D` sets the components where it applies).
pub fn model_names() -> Vec<String> {
    Family::ALL
        .iter()
        .flat_map(|&f| {
            let d = if f.has_components() { ":D" } else { "" };
            let base = format!("{f}{d}");
            let det = f
                .has_deterministic_variant()
                .then(|| format!("{f}_det{d}"));
            std::iter::once(base).chain(det)
        })
        .collect()
}

impl fmt::Display for ModelName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.family)?;
        if self.deterministic {
            f.write_str("_det")?;
        }
        if let Some(d) = self.components {
            write!(f, ":{d}")?;
        }
        Ok(())
    }
}

impl FromStr for ModelName {
    type Err = anyhow::Error;
    fn from_str(name: &str) -> Result<Self> {
        let (base, components) = match name.split_once(':') {
            Some((b, d)) => {
                let d: usize = d.parse().ok().filter(|&d| d >= 1).with_context(|| {
                    format!("model '{name}': components after ':' must be a positive integer")
                })?;
                (b, Some(d))
            }
            None => (name, None),
        };
        let (family_name, deterministic) = match base.strip_suffix("_det") {
            Some(f) => (f, true),
            None => (base, false),
        };
        let unknown = || {
            anyhow::anyhow!(
                "unknown model '{name}' (known: {})",
                model_names().join(", ")
            )
        };
        let family = Family::ALL
            .into_iter()
            .find(|f| f.as_str() == family_name)
            .ok_or_else(unknown)?;
        if deterministic && !family.has_deterministic_variant() {
            return Err(unknown());
        }
        if components.is_some() && !family.has_components() {
            bail!("model '{name}': only dmdn and darmdn take a number of components");
        }
        Ok(ModelName {
            family,
            deterministic,
            components,
        })
    }
}

impl ModelName {
    /// The name as a file or folder name (`darmdn_10`): the one place that maps `:` away.
    pub fn file_stem(&self) -> String {
        file_stem(&self.to_string())
    }
}

/// A model name read from a table or trace, as a file or folder name (`darmdn:10` →
/// `darmdn_10`).
pub fn file_stem(name: &str) -> String {
    name.replace(':', "_")
}

impl Serialize for ModelName {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ModelName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

fn one() -> usize {
    1
}

/// Hyperparameters of one model. A family reads only its own keys ([`Family::keys`]); the
/// others keep their defaults and are refused in presets and `--set`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub family: Family,
    /// From the name (`_det`): samples are the mean, no density, one particle suffices.
    #[serde(default)]
    pub deterministic: bool,
    /// Mixture components D (DMDN, DARMDN; 1 for the Gaussian families).
    #[serde(default = "one")]
    pub components: usize,
    /// Hidden layers (DARMDN: the input layer plus two per residual block).
    #[serde(default)]
    pub layers: usize,
    #[serde(default)]
    pub width: usize,
    #[serde(default)]
    pub lr: f64,
    #[serde(default)]
    pub epochs: usize,
    #[serde(default)]
    pub batch: usize,
    /// Fraction of the transitions drawn at random for validation (best-weights selection).
    #[serde(default)]
    pub val_fraction: f64,
    #[serde(default)]
    pub dropout: f64,
    /// Ensemble members, each trained on its own bootstrap resample (PETS).
    #[serde(default = "one")]
    pub members: usize,
    #[serde(default)]
    pub plateau_factor: f64,
    #[serde(default)]
    pub plateau_patience: usize,
    #[serde(default)]
    pub plateau_cooldown: usize,
    #[serde(default)]
    pub min_lr: f64,
    /// Re-initialisations allowed per net after a NaN/inf loss before training fails.
    #[serde(default)]
    pub retries: usize,
    /// L2 weight decay added to the gradient, as torch.optim.Adam's `weight_decay` (RealNVP).
    #[serde(default)]
    pub weight_decay: f64,
    /// Latent dimension of the conditional VAE.
    #[serde(default)]
    pub latent: usize,
    /// Affine coupling layers of RealNVP.
    #[serde(default)]
    pub couplings: usize,
    /// Draws per input behind the kernel density estimates of the sampling-only models
    /// (VAE, RealNVP per-dimension marginals) and their Monte Carlo means.
    #[serde(default)]
    pub kde_samples: usize,
    /// GP: above this many training points use the sparse (SGPR) approximation.
    #[serde(default)]
    pub sparse_above: usize,
    /// GP: inducing points of the sparse approximation (a random subset of the inputs).
    #[serde(default)]
    pub inducing: usize,
    /// GP: starting noise variance σ², in standardised target units (s² and the lengthscales
    /// start at 1).
    #[serde(default)]
    pub init_noise: f64,
}

/// A model name resolved to its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelSpec {
    pub name: ModelName,
    pub config: ModelConfig,
}

impl ModelSpec {
    /// Resolves `name` (e.g. `darmdn:10`) with `overrides` (`key=value`) applied on the preset.
    pub fn parse(name: &str, overrides: &[String]) -> Result<Self> {
        Self::resolve(name.parse()?, overrides)
    }

    /// The configuration of `name`: its family's preset, the preset's `by_components` table
    /// for D, then `overrides`.
    pub fn resolve(name: ModelName, overrides: &[String]) -> Result<Self> {
        let family = name.family;
        let keys = family.keys();
        let mut table: toml::Table = family.preset().parse().context("preset is not valid TOML")?;
        let by_components = table.remove("by_components");
        if let Some(d) = name.components {
            table.insert("components".into(), toml::Value::Integer(d as i64));
        }
        let d = table
            .get("components")
            .and_then(toml::Value::as_integer)
            .unwrap_or(1);
        if let Some(extra) = by_components
            .as_ref()
            .and_then(|t| t.get(&d.to_string()))
            .and_then(toml::Value::as_table)
        {
            for (k, v) in extra {
                table.insert(k.clone(), v.clone());
            }
        }
        let known = || {
            if keys.is_empty() {
                format!("{family} has no settings")
            } else {
                format!("{family}'s keys: {}", keys.join(", "))
            }
        };
        for o in overrides {
            let (key, value) = o
                .split_once('=')
                .with_context(|| format!("--set '{o}': expected key=value"))?;
            let key = key.trim();
            if key == "deterministic" {
                bail!("--set '{o}': the name chooses it (`{family}_det`)");
            }
            if !keys.contains(&key) {
                bail!("--set '{o}': {family} has no key '{key}' ({})", known());
            }
            let value: toml::Value = format!("v = {}", value.trim())
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.trim().to_string()));
            // Integers are accepted where floats are expected (`lr=1` is fine).
            let value = match (table.get(key), value) {
                (Some(toml::Value::Float(_)), toml::Value::Integer(i)) => {
                    toml::Value::Float(i as f64)
                }
                (_, v) => v,
            };
            table.insert(key.to_string(), value);
        }
        // The presets hold only their family's keys; a stray key is a defect of the preset.
        if let Some(k) = table
            .keys()
            .find(|k| k.as_str() != "family" && !keys.contains(&k.as_str()))
        {
            bail!("preset of {family} holds '{k}', which {family} does not read");
        }
        table.insert(
            "deterministic".into(),
            toml::Value::Boolean(name.deterministic),
        );
        let config: ModelConfig = table
            .try_into()
            .with_context(|| format!("model '{name}': invalid configuration"))?;
        if config.family != family {
            bail!("preset of {family} names family {}", config.family);
        }
        config.validate().with_context(|| format!("model '{name}'"))?;
        Ok(ModelSpec { name, config })
    }
}

/// Resolves several models with one set of overrides (`eval --set`): each override applies to
/// the models whose family has its key; a key no listed model has is an error.
pub fn resolve_all(names: &[ModelName], overrides: &[String]) -> Result<Vec<ModelSpec>> {
    let key_of = |o: &str| o.split_once('=').map(|(k, _)| k.trim().to_string());
    for o in overrides {
        let key = key_of(o).with_context(|| format!("--set '{o}': expected key=value"))?;
        if key != "deterministic" && !names.iter().any(|n| n.family.keys().contains(&key.as_str())) {
            let listed: Vec<String> = names.iter().map(ToString::to_string).collect();
            bail!(
                "--set '{o}': none of the models ({}) has a key '{key}'",
                listed.join(", ")
            );
        }
    }
    names
        .iter()
        .map(|&name| {
            let keys = name.family.keys();
            let own: Vec<String> = overrides
                .iter()
                .filter(|o| {
                    key_of(o).is_some_and(|k| k == "deterministic" || keys.contains(&k.as_str()))
                })
                .cloned()
                .collect();
            ModelSpec::resolve(name, &own)
        })
        .collect()
}

impl ModelConfig {
    fn validate(&self) -> Result<()> {
        let neural = !matches!(self.family, Family::Arlin | Family::Gp);
        if neural && (self.layers == 0 || self.width == 0 || self.batch == 0 || self.epochs == 0) {
            bail!("layers, width, batch and epochs must be at least 1");
        }
        if self.family == Family::Darmdn && self.layers % 2 == 0 {
            bail!("darmdn needs an odd number of layers (input layer + 2 per residual block)");
        }
        if neural && !(self.lr > 0.0 && self.lr.is_finite()) {
            bail!("lr must be positive");
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            bail!("val_fraction must be in [0, 1)");
        }
        if !(0.0..1.0).contains(&self.dropout) {
            bail!("dropout must be in [0, 1)");
        }
        if self.components == 0 || self.members == 0 {
            bail!("components and members must be at least 1");
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            bail!("weight_decay must be non-negative");
        }
        match self.family {
            Family::Vae if self.latent == 0 || self.kde_samples < 2 => {
                bail!("vae needs latent ≥ 1 and kde_samples ≥ 2")
            }
            Family::Realnvp if self.couplings == 0 || self.kde_samples < 2 => {
                bail!("realnvp needs couplings ≥ 1 and kde_samples ≥ 2")
            }
            Family::Gp if self.inducing == 0 || self.epochs == 0 => {
                bail!("gp needs inducing ≥ 1 and epochs (optimiser iterations) ≥ 1")
            }
            Family::Gp if !(self.lr > 0.0 && self.lr.is_finite()) => bail!("lr must be positive"),
            Family::Gp if !(self.init_noise > 0.0 && self.init_noise.is_finite()) => {
                bail!("init_noise must be positive")
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_resolve_with_components_and_overrides() {
        let d10 = ModelSpec::parse("darmdn:10", &[]).unwrap().config;
        assert_eq!((d10.components, d10.width, d10.lr), (10, 100, 1e-3));
        let d1 = ModelSpec::parse("darmdn:1", &[]).unwrap().config;
        assert_eq!((d1.components, d1.width), (1, 50));
        let pets = ModelSpec::parse("pets", &[]).unwrap().config;
        assert_eq!((pets.members, pets.components, pets.width), (5, 1, 200));
        let set = ModelSpec::parse("dmdn:3", &["epochs=7".into(), "lr=1".into()])
            .unwrap()
            .config;
        assert_eq!((set.components, set.epochs, set.lr), (3, 7, 1.0));
        let det = ModelSpec::parse("darnn_det", &[]).unwrap().config;
        assert!(det.deterministic && det.batch == 200 && det.val_fraction == 0.05);
        assert!(!ModelSpec::parse("darnn", &[]).unwrap().config.deterministic);
    }

    #[test]
    fn names_round_trip_through_their_spelling() {
        for s in ["darmdn:10", "darmdn_det:10", "pets_det", "gp", "arlin", "dmdn"] {
            let name: ModelName = s.parse().unwrap();
            assert_eq!(name.to_string(), s);
        }
        assert_eq!("darmdn_det:10".parse::<ModelName>().unwrap().file_stem(), "darmdn_det_10");
        let n: ModelName = "dmdn_det:3".parse().unwrap();
        assert_eq!((n.family, n.deterministic, n.components), (Family::Dmdn, true, Some(3)));
        assert_eq!(
            serde_json::to_string(&n).unwrap(),
            "\"dmdn_det:3\"",
            "the sidecar keeps today's spelling"
        );
        assert_eq!(model_names().len(), 12);
    }

    #[test]
    fn bad_names_and_overrides_are_errors() {
        let msg = |r: Result<ModelSpec>| format!("{:#}", r.unwrap_err());
        assert!(msg(ModelSpec::parse("gpt", &[])).contains("unknown model 'gpt'"));
        assert!(msg(ModelSpec::parse("gp_det", &[])).contains("unknown model 'gp_det'"));
        assert!(msg(ModelSpec::parse("darmdn:x", &[])).contains("positive integer"));
        assert!(msg(ModelSpec::parse("pets:3", &[])).contains("only dmdn and darmdn"));
        assert!(msg(ModelSpec::parse("dmdn", &["wdith=3".into()])).contains("no key 'wdith'"));
        assert!(msg(ModelSpec::parse("dmdn", &["epochs=-1".into()])).contains("invalid"));
        assert!(msg(ModelSpec::parse("darmdn", &["layers=2".into()])).contains("odd"));
        // A key of another family names this family and its own keys.
        let gp = msg(ModelSpec::parse("gp", &["dropout=0.2".into()]));
        assert!(
            gp.contains("gp has no key 'dropout'")
                && gp.contains("gp's keys: lr, epochs, sparse_above, inducing, init_noise"),
            "{gp}"
        );
        assert!(msg(ModelSpec::parse("vae", &["members=3".into()])).contains("vae has no key"));
        assert!(msg(ModelSpec::parse("arlin", &["lr=1".into()])).contains("arlin has no settings"));
        assert!(msg(ModelSpec::parse("gp", &["deterministic=true".into()]))
            .contains("the name chooses it"));
    }

    #[test]
    fn shared_overrides_apply_where_the_family_has_the_key() {
        let names: Vec<ModelName> = ["arlin", "darmdn:10", "gp"]
            .iter()
            .map(|n| n.parse().unwrap())
            .collect();
        let specs = resolve_all(&names, &["epochs=3".into(), "dropout=0.2".into()]).unwrap();
        assert_eq!(specs[0].config, ModelSpec::parse("arlin", &[]).unwrap().config);
        assert_eq!((specs[1].config.epochs, specs[1].config.dropout), (3, 0.2));
        assert_eq!((specs[2].config.epochs, specs[2].config.dropout), (3, 0.0));
        let err = format!("{:#}", resolve_all(&names, &["latent=2".into()]).unwrap_err());
        assert!(err.contains("none of the models (arlin, darmdn:10, gp) has a key 'latent'"), "{err}");
    }
}
