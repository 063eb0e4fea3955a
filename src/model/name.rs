//! Model names as users write them (`darmdn:10`, `pets_det`, `dmdn:3@reference`): the
//! family, its `_det` variant, `:D` components and the preset set, parsed once at the edge.

use std::fmt;
use std::str::FromStr;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A family of system models, as its names start (`darmdn` in `darmdn_det:10`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    /// ARLin_σ (`arlin`): autoregressive least squares per dimension, Gaussian with the
    /// residual σ; closed form.
    Arlin,
    /// DARNN (`darnn`): one regression net per dimension, Gaussian with the residual σ.
    Darnn,
    /// DMDN(D) (`dmdn:D`): one net giving a D-component diagonal Gaussian mixture over all
    /// dimensions.
    Dmdn,
    /// DARMDN(D) (`darmdn:D`): one net per dimension giving a 1-D D-component mixture.
    Darmdn,
    /// PETS (`pets`): an ensemble of DMDN(1) members on bootstrap resamples.
    Pets,
    /// The Gaussian process (`gp`): one GP per dimension on the autoregressive inputs.
    Gp,
    /// The conditional VAE (`vae`), scored through kernel density estimates.
    Vae,
    /// The conditional RealNVP flow (`realnvp`), scored through kernel density estimates.
    Realnvp,
}

impl Family {
    /// Every family, in the order the names are listed.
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

    /// The family's name as model names start (`darmdn`).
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

    /// The family is trained by the batched gradient engine, so a fit can start from an
    /// earlier fit's weights (ARLin is least squares, GP optimises its hyperparameters).
    pub fn trains_by_gradient(self) -> bool {
        !matches!(self, Family::Arlin | Family::Gp)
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
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Largest mixture size `:D` (and `components`).
pub(crate) const MAX_COMPONENTS: usize = 100;

/// A model as the command line names it: family, `_det` variant, `:D` components and the
/// preset set (`@reference`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelName {
    /// The family the name starts with.
    pub family: Family,
    /// The `_det` variants: samples are the mean, no density.
    pub deterministic: bool,
    /// `:D`, where given.
    pub components: Option<usize>,
    /// `@reference`: the authors' code's settings laid over the paper's preset.
    pub reference: bool,
}

/// Model names accepted on the command line (`:D` sets the components where it applies).
pub fn model_names() -> Vec<String> {
    Family::ALL
        .iter()
        .flat_map(|&f| {
            let d = if f.has_components() { ":D" } else { "" };
            let base = format!("{f}{d}");
            let det = f.has_deterministic_variant().then(|| format!("{f}_det{d}"));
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
        if self.reference {
            f.write_str("@reference")?;
        }
        Ok(())
    }
}

impl FromStr for ModelName {
    type Err = anyhow::Error;
    fn from_str(full: &str) -> Result<Self> {
        let (name, reference) = match full.split_once('@') {
            Some((n, "reference")) => (n, true),
            Some((n, "paper")) => (n, false),
            Some((_, other)) => bail!(
                "model '{full}': unknown preset set '@{other}' (known: @paper, the default, and @reference, the authors' code)"
            ),
            None => (full, false),
        };
        let (base, components) = match name.split_once(':') {
            Some((b, d)) => {
                let d: usize = d
                    .parse()
                    .ok()
                    .filter(|&d| (1..=MAX_COMPONENTS).contains(&d))
                    .with_context(|| {
                        format!(
                            "model '{name}': components after ':' must be a positive integer up to {MAX_COMPONENTS}"
                        )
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
            reference,
        })
    }
}

impl ModelName {
    /// The name as a file or folder name (`darmdn_10`): the one place that maps `:` away.
    pub fn file_stem(&self) -> String {
        file_stem(&self.to_string())
    }
}

/// A model name read from a table or trace, as a file or folder name and a Rerun entity path
/// part (`darmdn:10` → `darmdn_10`, `darmdn:10@reference` → `darmdn_10_reference`).
pub fn file_stem(name: &str) -> String {
    name.replace([':', '@'], "_")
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_their_spelling() {
        for s in [
            "darmdn:10",
            "darmdn_det:10",
            "pets_det",
            "gp",
            "arlin",
            "dmdn",
            "darmdn:10@reference",
            "darmdn_det:1@reference",
        ] {
            let name: ModelName = s.parse().unwrap();
            assert_eq!(name.to_string(), s);
        }
        assert_eq!(
            "darmdn:10@paper".parse::<ModelName>().unwrap().to_string(),
            "darmdn:10"
        );
        assert_eq!(
            "darmdn:10@reference"
                .parse::<ModelName>()
                .unwrap()
                .file_stem(),
            "darmdn_10_reference"
        );
        assert_eq!(
            "darmdn_det:10".parse::<ModelName>().unwrap().file_stem(),
            "darmdn_det_10"
        );
        let n: ModelName = "dmdn_det:3".parse().unwrap();
        assert_eq!(
            (n.family, n.deterministic, n.components),
            (Family::Dmdn, true, Some(3))
        );
        assert_eq!(
            serde_json::to_string(&n).unwrap(),
            "\"dmdn_det:3\"",
            "the sidecar keeps today's spelling"
        );
        assert_eq!(model_names().len(), 12);
    }
}
