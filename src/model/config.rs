//! A model's configuration: each family's typed keys (its struct lives in its module under
//! `model::families`), one enum over them tagged by `family`, and the resolution of a name
//! into a [`ModelSpec`]: the family's TOML preset (`src/model/presets/`), the authors'
//! settings laid over it for `@reference`, then `--set key=value` overrides, each checked
//! by deserialising into the family's struct. A key a family does not read is an error,
//! never silently ignored.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::families::arlin::config::ArlinConfig;
use super::families::generative::config::{GenerativeArchitecture, RealnvpConfig, VaeConfig};
use super::families::gp::config::GpConfig;
use super::families::mdn::config::{DarmdnConfig, DarnnConfig, DmdnConfig, PetsConfig};
use super::name::{Family, ModelName};
use super::nets::MdnArchitecture;
use super::presets;
pub use super::settings::FamilyConfig;
use super::settings::TrainerConfig;

/// Defines [`Settings`] with one variant per family, and its dispatch to the family's
/// struct: the one list a new family adds a line to.
macro_rules! settings {
    ($($family:ident($config:ty),)*) => {
        /// A family's own settings, stored flat with the family's name as the tag
        /// (`{"family": "gp", "lr": 0.05, …}`).
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(tag = "family", rename_all = "lowercase")]
        pub enum Settings {
            $(#[doc = concat!("The settings of ", stringify!($family), " models.")] $family($config),)*
        }

        impl Settings {
            fn family(&self) -> Family {
                match self {
                    $(Settings::$family(_) => Family::$family,)*
                }
            }
            fn as_family(&self) -> &dyn FamilyConfig {
                match self {
                    $(Settings::$family(c) => c,)*
                }
            }
            fn as_family_mut(&mut self) -> &mut dyn FamilyConfig {
                match self {
                    $(Settings::$family(c) => c,)*
                }
            }
        }
    };
}

settings! {
    Arlin(ArlinConfig),
    Darnn(DarnnConfig),
    Dmdn(DmdnConfig),
    Darmdn(DarmdnConfig),
    Pets(PetsConfig),
    Gp(GpConfig),
    Vae(VaeConfig),
    Realnvp(RealnvpConfig),
}

impl Settings {
    /// The keys this family reads, as its struct spells them (sorted).
    pub fn keys(&self) -> Vec<String> {
        let table = toml::Table::try_from(self).expect("a configuration always serialises");
        table.keys().filter(|k| *k != "family").cloned().collect()
    }
}

/// The configuration of one model: the `_det` choice of its name and the family's typed
/// settings. Stored flat in sidecars; old sidecars' keys that a family does not read (they
/// once held every key, zeros included) are ignored when read back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// From the name (`_det`): samples are the mean, no density, one particle suffices.
    #[serde(default)]
    pub deterministic: bool,
    /// The family (the `family` tag) and its own settings, stored flat beside `deterministic`.
    #[serde(flatten)]
    pub settings: Settings,
}

impl ModelConfig {
    /// The family these settings belong to.
    pub fn family(&self) -> Family {
        self.settings.family()
    }

    /// The trainer's shared keys; None for a family not trained by the gradient engine.
    pub fn trainer(&self) -> Option<&TrainerConfig> {
        self.settings.as_family().trainer()
    }

    /// The net of a mixture-density family; an error for any other family.
    pub fn mdn(&self) -> Result<MdnArchitecture> {
        Ok(match &self.settings {
            Settings::Darnn(c) => c.into(),
            Settings::Dmdn(c) => c.into(),
            Settings::Darmdn(c) => c.into(),
            Settings::Pets(c) => c.into(),
            _ => bail!("{} is not a mixture-density net", self.family()),
        })
    }

    /// The settings of a Gaussian process; an error for any other family.
    pub fn gp(&self) -> Result<&GpConfig> {
        match &self.settings {
            Settings::Gp(c) => Ok(c),
            _ => bail!("{} is not a Gaussian process", self.family()),
        }
    }

    /// The net of a sampling family; an error for any other family.
    pub fn generative(&self) -> Result<GenerativeArchitecture> {
        Ok(match &self.settings {
            Settings::Vae(c) => c.into(),
            Settings::Realnvp(c) => c.into(),
            _ => bail!("{} is not a VAE or RealNVP", self.family()),
        })
    }

    /// Sets the training epochs of a family trained by the gradient engine (the loop's
    /// warm-start budget); other families are left as they are.
    pub fn set_engine_epochs(&mut self, epochs: usize) {
        if let Some(t) = self.settings.as_family_mut().trainer_mut() {
            t.epochs = epochs;
        }
    }

    /// Sets the initial learning rate of a family trained by the gradient engine (a warm
    /// start's own rate); other families are left as they are.
    pub fn set_engine_lr(&mut self, lr: f64) {
        if let Some(t) = self.settings.as_family_mut().trainer_mut() {
            t.lr = lr;
        }
    }

    /// Training epochs (GP: optimiser iterations); None for a closed-form fit.
    pub fn epochs(&self) -> Option<usize> {
        self.settings.as_family().epochs()
    }
}

/// Deserialises a flat table into a configuration; the error is the field's own message
/// ("must be a whole number in 1..=64").
fn read_table(table: &toml::Table) -> std::result::Result<ModelConfig, String> {
    toml::Value::Table(table.clone())
        .try_into()
        .map_err(|e: toml::de::Error| e.message().trim().to_string())
}

/// A model name resolved to its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelSpec {
    /// The name as written (`darmdn:10`, `pets_det`, `dmdn:3@reference`).
    pub name: ModelName,
    /// The configuration it resolves to: preset, `@reference` settings and overrides applied.
    pub config: ModelConfig,
}

impl ModelSpec {
    /// Resolves `name` (e.g. `darmdn:10`) with `overrides` (`key=value`) applied on the preset.
    pub fn parse(name: &str, overrides: &[String]) -> Result<Self> {
        Self::resolve(name.parse()?, overrides)
    }

    /// The configuration of `name`: its family's preset, the preset's `by_components` table
    /// for D, `@reference`'s settings, then `overrides`.
    pub fn resolve(name: ModelName, overrides: &[String]) -> Result<Self> {
        let family = name.family;
        let mut table = preset_table(name)?;
        let base = read_table(&table)
            .map_err(|e| anyhow::anyhow!("model '{name}': invalid preset: {e}"))?;
        if base.family() != family {
            bail!("preset of {family} names family {}", base.family());
        }
        let keys = base.settings.keys();
        // The presets hold only their family's keys; a stray key is a defect of the preset.
        if let Some(k) = table
            .keys()
            .find(|k| !matches!(k.as_str(), "family" | "deterministic") && !keys.contains(k))
        {
            bail!("preset of {family} holds '{k}', which {family} does not read");
        }
        let mut config = base;
        for o in overrides {
            let (key, raw) = o
                .split_once('=')
                .with_context(|| format!("--set '{o}': expected key=value"))?;
            let (key, raw) = (key.trim(), raw.trim());
            if key == "deterministic" {
                bail!("--set '{o}': the name chooses it (`{family}_det`)");
            }
            if !keys.iter().any(|k| k == key) {
                let known = if keys.is_empty() {
                    format!("{family} has no settings")
                } else {
                    format!("{family}'s keys: {}", keys.join(", "))
                };
                bail!("--set '{o}': {family} has no key '{key}' ({known})");
            }
            // A TOML value where it parses as one (`3`, `1e-3`, `true`, `"torch"`), else the
            // bare word as a string (`plateau_rule=torch`).
            let value = format!("v = {raw}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(raw.to_string()));
            table.insert(key.to_string(), value);
            config = read_table(&table)
                .map_err(|e| anyhow::anyhow!("--set '{key}={raw}': {key} {e}, got {raw}"))?;
        }
        config
            .settings
            .as_family()
            .validate()
            .with_context(|| format!("model '{name}'"))?;
        Ok(ModelSpec { name, config })
    }
}

/// The flat table of `name` before any override: its family's preset, `by_components` for
/// its D, `@reference`'s keys, and `deterministic` from the name.
fn preset_table(name: ModelName) -> Result<toml::Table> {
    let family = name.family;
    let mut table: toml::Table = presets::paper(family)
        .parse()
        .context("preset is not valid TOML")?;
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
        .and_then(|t| t.get(d.to_string()))
        .and_then(toml::Value::as_table)
    {
        table.extend(extra.clone());
    }
    if name.reference {
        let reference: toml::Table = presets::reference(family)
            .with_context(|| {
                format!(
                    "model '{name}': {family} has no @reference preset yet (the authors' code differs from the paper in ways mbrl cannot follow for it yet); @reference is available for darmdn, dmdn, darnn, gp, vae and realnvp"
                )
            })?
            .parse()
            .context("reference preset is not valid TOML")?;
        table.extend(reference);
    }
    table.insert(
        "deterministic".into(),
        toml::Value::Boolean(name.deterministic),
    );
    Ok(table)
}

/// Resolves several models with one set of overrides (`eval --set`): each override applies to
/// the models whose family has its key; a key no listed model has is an error.
pub(crate) fn resolve_all(names: &[ModelName], overrides: &[String]) -> Result<Vec<ModelSpec>> {
    let key_of = |o: &str| o.split_once('=').map(|(k, _)| k.trim().to_string());
    let keys = names
        .iter()
        .map(|&n| Ok(ModelSpec::resolve(n, &[])?.config.settings.keys()))
        .collect::<Result<Vec<_>>>()?;
    for o in overrides {
        let key = key_of(o).with_context(|| format!("--set '{o}': expected key=value"))?;
        if key != "deterministic" && !keys.iter().any(|k| k.contains(&key)) {
            let listed: Vec<String> = names.iter().map(ToString::to_string).collect();
            bail!(
                "--set '{o}': none of the models ({}) has a key '{key}'",
                listed.join(", ")
            );
        }
    }
    names
        .iter()
        .zip(&keys)
        .map(|(&name, keys)| {
            let own: Vec<String> = overrides
                .iter()
                .filter(|o| key_of(o).is_some_and(|k| k == "deterministic" || keys.contains(&k)))
                .cloned()
                .collect();
            ModelSpec::resolve(name, &own)
        })
        .collect()
}

#[cfg(test)]
mod tests;
