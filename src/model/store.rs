//! Model files: weights as `NAME.safetensors`, everything else in the `NAME.json` sidecar
//! (configuration, training data hash, seed, per-epoch losses, training time, and the
//! weights' SHA-256 so that a corrupted or swapped weight file is caught on load).
//!
//! This module knows only the file format; each family says which tensors it writes and how
//! it rebuilds itself from them (`model::families`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{Kind, Tensor};

use super::config::ModelSpec;
use super::data::Standardizer;
use super::training::TrainingInfo;

pub(crate) const FORMAT: &str = "mbrl-model-v1";

#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct Sidecar {
    pub format: String,
    pub model: ModelSpec,
    pub system: String,
    pub observation_dim: usize,
    pub weights_sha256: String,
    pub mbrl_version: String,
    pub created_at: String,
    /// Trained families only.
    pub training: Option<TrainingInfo>,
    /// ARLin only.
    pub source_hash: Option<String>,
    pub train_seconds: f64,
}

impl Sidecar {
    /// The sidecar of a model of `spec` on `system` with `observation_dim` outputs; the
    /// weights' hash is filled in by [`write`].
    pub(crate) fn new(spec: &ModelSpec, system: &str, observation_dim: usize) -> Self {
        Sidecar {
            format: FORMAT.into(),
            model: spec.clone(),
            system: system.into(),
            observation_dim,
            weights_sha256: String::new(),
            mbrl_version: env!("CARGO_PKG_VERSION").into(),
            created_at: crate::trace::now_rfc3339(),
            training: None,
            source_hash: None,
            train_seconds: 0.0,
        }
    }

    pub(crate) fn trained(
        spec: &ModelSpec,
        system: &str,
        observation_dim: usize,
        info: &TrainingInfo,
    ) -> Self {
        let mut s = Sidecar::new(spec, system, observation_dim);
        s.training = Some(info.clone());
        s.train_seconds = info.train_seconds;
        s
    }
}

/// `models/NAME` (with or without an extension) → (`NAME.safetensors`, `NAME.json`).
pub fn model_paths(path: &Path) -> (PathBuf, PathBuf) {
    let base = match path.extension().and_then(|e| e.to_str()) {
        Some("json" | "safetensors") => path.with_extension(""),
        _ => path.to_path_buf(),
    };
    let with = |ext: &str| {
        let mut s = base.clone().into_os_string();
        s.push(".");
        s.push(ext);
        PathBuf::from(s)
    };
    (with("safetensors"), with("json"))
}

fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

pub(crate) fn write(path: &Path, tensors: &[(String, Tensor)], mut sidecar: Sidecar) -> Result<()> {
    let (weights, json) = model_paths(path);
    // One lock for the pair; both files are replaced only once both are written.
    let (pending_weights, pending_json) = (
        crate::output::Pending::begin(&weights)?,
        crate::output::Pending::begin(&json)?,
    );
    let _lock = crate::output::Lock::acquire(pending_weights.target())?;
    pending_weights.remove_stale(|_| false);
    pending_json.remove_stale(|_| false);
    Tensor::write_safetensors(tensors, pending_weights.temp())
        .with_context(|| format!("{}: cannot write weights", weights.display()))?;
    sidecar.weights_sha256 = sha256_file(pending_weights.temp())?;
    std::fs::write(pending_json.temp(), serde_json::to_string_pretty(&sidecar)?)
        .with_context(|| format!("{}: cannot write", json.display()))?;
    pending_weights.commit()?;
    pending_json.commit()?;
    Ok(())
}

/// A named f64 tensor for [`write`].
pub(crate) fn f64_tensor(name: impl Into<String>, v: &[f64]) -> (String, Tensor) {
    (name.into(), Tensor::from_slice(v))
}

/// The tensors of a trained net: its stacked parameters and buffers and the standardisers of
/// its inputs and targets, as every net family stores them.
pub(crate) fn net_tensors(
    params: &Tensor,
    buffers: &Tensor,
    features: &Standardizer,
    targets: &Standardizer,
) -> Vec<(String, Tensor)> {
    let mut tensors = vec![
        ("params".to_string(), params.shallow_clone()),
        ("buffers".to_string(), buffers.shallow_clone()),
    ];
    tensors.extend(Stored::standardizer_tensors("feature", features));
    tensors.extend(Stored::standardizer_tensors("target", targets));
    tensors
}

/// A model file read back and checked against its sidecar, its tensors not yet claimed.
pub(crate) struct Stored {
    pub sidecar: Sidecar,
    /// The sidecar's system, resolved once as the model is read.
    pub system: &'static dyn crate::system::System,
    tensors: Vec<(String, Tensor)>,
}

impl Stored {
    pub(crate) fn take(&mut self, name: &str) -> Result<Tensor> {
        let i = self
            .tensors
            .iter()
            .position(|(n, _)| n == name)
            .with_context(|| format!("weights lack tensor '{name}'"))?;
        Ok(self.tensors.swap_remove(i).1)
    }

    pub(crate) fn take_f64(&mut self, name: &str) -> Result<Vec<f64>> {
        Ok(Vec::<f64>::try_from(
            self.take(name)?.to_kind(Kind::Double),
        )?)
    }

    /// A standardiser stored as `<prefix>_mean` and `<prefix>_std`, of `width` columns.
    pub(crate) fn take_standardizer(&mut self, prefix: &str, width: usize) -> Result<Standardizer> {
        let st = Standardizer {
            mean: self.take_f64(&format!("{prefix}_mean"))?,
            std: self.take_f64(&format!("{prefix}_std"))?,
        };
        if st.mean.len() != width || st.std.len() != width {
            bail!("{prefix}_mean/{prefix}_std have the wrong width (expected {width})");
        }
        Ok(st)
    }

    /// The standardiser's two tensors, as [`Stored::take_standardizer`] reads them.
    pub(crate) fn standardizer_tensors(prefix: &str, st: &Standardizer) -> [(String, Tensor); 2] {
        [
            f64_tensor(format!("{prefix}_mean"), &st.mean),
            f64_tensor(format!("{prefix}_std"), &st.std),
        ]
    }
}

/// Reads only the sidecar `PATH.json` (what a model's training left behind), without the
/// weights.
pub(crate) fn read_sidecar(path: &Path) -> Result<Sidecar> {
    let (_, json) = model_paths(path);
    let text = std::fs::read_to_string(&json)
        .with_context(|| format!("{}: cannot read model sidecar", json.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not an mbrl model sidecar", json.display()))
}

/// Reads `PATH.json` and `PATH.safetensors`, checking the format and the weights' hash.
pub(crate) fn read(path: &Path) -> Result<Stored> {
    let (weights, json) = model_paths(path);
    read_files(&weights, &json).with_context(|| json.display().to_string())
}

fn read_files(weights: &Path, json: &Path) -> Result<Stored> {
    let text = std::fs::read_to_string(json).context("cannot read model sidecar")?;
    let sidecar: Sidecar = serde_json::from_str(&text).context("not an mbrl model sidecar")?;
    if sidecar.format != FORMAT {
        bail!("model format '{}', expected '{FORMAT}'", sidecar.format);
    }
    let actual = sha256_file(weights)?;
    if actual != sidecar.weights_sha256 {
        bail!(
            "{} does not match its sidecar (sha256 {actual}, sidecar says {}): corrupted or from another model",
            weights.display(),
            sidecar.weights_sha256
        );
    }
    let tensors = Tensor::read_safetensors(weights)
        .with_context(|| format!("{}: not readable safetensors", weights.display()))?;
    let system = crate::system::by_name(&sidecar.system)?;
    Ok(Stored {
        sidecar,
        system,
        tensors,
    })
}
