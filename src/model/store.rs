//! Model files: weights as `NAME.safetensors`, everything else in the `NAME.json` sidecar
//! (configuration, training data hash, seed, per-epoch losses, training time, and the
//! weights' SHA-256 so that a corrupted or swapped weight file is caught on load).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{Kind, Tensor};

use super::data::Standardizer;
use super::generative::GenerativeModel;
use super::gp::{GpDim, GpModel};
use super::linear::ArLin;
use super::nets::Net;
use super::neural::{NeuralModel, TrainingInfo};
use super::{Family, ModelSpec, SystemModel};

pub const FORMAT: &str = "mbrl-model-v1";

#[derive(Debug, Serialize, Deserialize)]
struct Sidecar {
    format: String,
    model: ModelSpec,
    system: String,
    observation_dim: usize,
    weights_sha256: String,
    mbrl_version: String,
    created_at: String,
    /// Neural models only.
    training: Option<TrainingInfo>,
    /// ARLin only.
    source_hash: Option<String>,
    train_seconds: f64,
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

fn f64_tensor(v: &[f64]) -> Tensor {
    Tensor::from_slice(v)
}

fn write(path: &Path, tensors: Vec<(&str, Tensor)>, mut sidecar: Sidecar) -> Result<()> {
    let (weights, json) = model_paths(path);
    if let Some(dir) = weights.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    let tmp_weights = crate::trace::partial(&weights);
    Tensor::write_safetensors(&tensors, &tmp_weights)
        .with_context(|| format!("{}: cannot write weights", weights.display()))?;
    sidecar.weights_sha256 = sha256_file(&tmp_weights)?;
    let tmp_json = crate::trace::partial(&json);
    std::fs::write(&tmp_json, serde_json::to_string_pretty(&sidecar)?)
        .with_context(|| format!("{}: cannot write", json.display()))?;
    std::fs::rename(&tmp_weights, &weights)?;
    std::fs::rename(&tmp_json, &json)?;
    Ok(())
}

fn sidecar(spec: &ModelSpec, system: &str, d: usize) -> Sidecar {
    Sidecar {
        format: FORMAT.into(),
        model: spec.clone(),
        system: system.into(),
        observation_dim: d,
        weights_sha256: String::new(),
        mbrl_version: env!("CARGO_PKG_VERSION").into(),
        created_at: crate::trace::now_rfc3339(),
        training: None,
        source_hash: None,
        train_seconds: 0.0,
    }
}

pub fn save_neural(m: &NeuralModel, path: &Path) -> Result<()> {
    let mut meta = sidecar(&m.spec, &m.system, m.observation_dim);
    meta.training = Some(m.info.clone());
    meta.train_seconds = m.info.train_seconds;
    let tensors = vec![
        ("params", m.params.shallow_clone()),
        ("buffers", m.buffers.shallow_clone()),
        ("feature_mean", f64_tensor(&m.features.mean)),
        ("feature_std", f64_tensor(&m.features.std)),
        ("target_mean", f64_tensor(&m.targets.mean)),
        ("target_std", f64_tensor(&m.targets.std)),
        ("residual_sigma", f64_tensor(&m.residual_sigma)),
    ];
    write(path, tensors, meta)
}

pub fn save_generative(m: &GenerativeModel, path: &Path) -> Result<()> {
    let mut meta = sidecar(&m.spec, &m.system, m.observation_dim);
    meta.training = Some(m.info.clone());
    meta.train_seconds = m.info.train_seconds;
    let tensors = vec![
        ("params", m.params.shallow_clone()),
        ("buffers", m.buffers.shallow_clone()),
        ("feature_mean", f64_tensor(&m.features.mean)),
        ("feature_std", f64_tensor(&m.features.std)),
        ("target_mean", f64_tensor(&m.targets.mean)),
        ("target_std", f64_tensor(&m.targets.std)),
    ];
    write(path, tensors, meta)
}

pub fn save_gp(m: &GpModel, path: &Path) -> Result<()> {
    let mut meta = sidecar(&m.spec, &m.system, m.observation_dim);
    meta.training = Some(m.info.clone());
    meta.train_seconds = m.info.train_seconds;
    let mut tensors: Vec<(String, Tensor)> = vec![
        ("feature_mean".into(), f64_tensor(&m.features.mean)),
        ("feature_std".into(), f64_tensor(&m.features.std)),
        ("target_mean".into(), f64_tensor(&m.targets.mean)),
        ("target_std".into(), f64_tensor(&m.targets.std)),
    ];
    for (j, g) in m.dims.iter().enumerate() {
        let sparse = if g.sparse { 1.0 } else { 0.0 };
        tensors.push((format!("gp{j}_lengthscales"), f64_tensor(&g.lengthscales)));
        tensors.push((
            format!("gp{j}_hyper"),
            f64_tensor(&[g.scale, g.noise, sparse]),
        ));
        tensors.push((format!("gp{j}_support"), f64_tensor(&g.support)));
        tensors.push((format!("gp{j}_weights"), f64_tensor(&g.weights)));
        tensors.push((format!("gp{j}_cov"), f64_tensor(&g.cov)));
    }
    let named: Vec<(&str, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shallow_clone()))
        .collect();
    write(path, named, meta)
}

pub fn save_arlin(m: &ArLin, path: &Path) -> Result<()> {
    let mut meta = sidecar(&m.spec, &m.system, m.observation_dim);
    meta.source_hash = Some(m.source_hash.clone());
    meta.train_seconds = m.train_seconds;
    let mut tensors: Vec<(String, Tensor)> = m
        .coefficients
        .iter()
        .enumerate()
        .map(|(j, c)| (format!("coefficients_{j}"), f64_tensor(c)))
        .collect();
    tensors.push(("sigma".into(), f64_tensor(&m.sigma)));
    let named: Vec<(&str, Tensor)> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.shallow_clone()))
        .collect();
    write(path, named, meta)
}

fn take(tensors: &mut Vec<(String, Tensor)>, name: &str) -> Result<Tensor> {
    let i = tensors
        .iter()
        .position(|(n, _)| n == name)
        .with_context(|| format!("weights lack tensor '{name}'"))?;
    Ok(tensors.swap_remove(i).1)
}

fn vec_f64(t: &Tensor) -> Result<Vec<f64>> {
    Ok(Vec::<f64>::try_from(t.to_kind(Kind::Double))?)
}

/// Loads a model saved by [`SystemModel::save`]; predictions are bit-identical to the saved
/// model's.
pub fn load(path: &Path) -> Result<Box<dyn SystemModel>> {
    let (weights, json) = model_paths(path);
    load_files(&weights, &json).with_context(|| json.display().to_string())
}

fn load_files(weights: &Path, json: &Path) -> Result<Box<dyn SystemModel>> {
    let text = std::fs::read_to_string(json).context("cannot read model sidecar")?;
    let meta: Sidecar = serde_json::from_str(&text).context("not an mbrl model sidecar")?;
    if meta.format != FORMAT {
        bail!("model format '{}', expected '{FORMAT}'", meta.format);
    }
    let actual = sha256_file(weights)?;
    if actual != meta.weights_sha256 {
        bail!(
            "{} does not match its sidecar (sha256 {actual}, sidecar says {}): corrupted or from another model",
            weights.display(),
            meta.weights_sha256
        );
    }
    let mut tensors = Tensor::read_safetensors(weights)
        .with_context(|| format!("{}: not readable safetensors", weights.display()))?;
    let spec = meta.model;
    let d = meta.observation_dim;
    let fdim = super::data::feature_dim(&meta.system)?;
    if spec.config.family == Family::Arlin {
        let coefficients = (0..d)
            .map(|j| vec_f64(&take(&mut tensors, &format!("coefficients_{j}"))?))
            .collect::<Result<Vec<_>>>()?;
        for (j, c) in coefficients.iter().enumerate() {
            if c.len() != 1 + fdim + j {
                bail!(
                    "coefficients_{j} has {} values, expected {}",
                    c.len(),
                    1 + fdim + j
                );
            }
        }
        return Ok(Box::new(ArLin {
            spec,
            system: meta.system,
            observation_dim: d,
            coefficients,
            sigma: vec_f64(&take(&mut tensors, "sigma")?)?,
            source_hash: meta.source_hash.unwrap_or_default(),
            train_seconds: meta.train_seconds,
            rng: std::cell::RefCell::new(rand::SeedableRng::seed_from_u64(0)),
        }));
    }
    let info = meta.training.clone();
    let std_of =
        |t: &mut Vec<(String, Tensor)>, m: &str, s: &str, width: usize| -> Result<Standardizer> {
            let st = Standardizer {
                mean: vec_f64(&take(t, m)?)?,
                std: vec_f64(&take(t, s)?)?,
            };
            if st.mean.len() != width || st.std.len() != width {
                bail!("{m}/{s} have the wrong width (expected {width})");
            }
            Ok(st)
        };
    let features = std_of(&mut tensors, "feature_mean", "feature_std", fdim)?;
    let targets = std_of(&mut tensors, "target_mean", "target_std", d)?;
    let info = info.context("model sidecar lacks 'training'")?;
    match spec.config.family {
        Family::Gp => {
            let dims = (0..d)
                .map(|j| {
                    let hyper = vec_f64(&take(&mut tensors, &format!("gp{j}_hyper"))?)?;
                    if hyper.len() != 3 {
                        bail!("gp{j}_hyper has {} values, expected 3", hyper.len());
                    }
                    Ok(GpDim {
                        lengthscales: vec_f64(&take(
                            &mut tensors,
                            &format!("gp{j}_lengthscales"),
                        )?)?,
                        scale: hyper[0],
                        noise: hyper[1],
                        sparse: hyper[2] != 0.0,
                        support: vec_f64(&take(&mut tensors, &format!("gp{j}_support"))?)?,
                        weights: vec_f64(&take(&mut tensors, &format!("gp{j}_weights"))?)?,
                        cov: vec_f64(&take(&mut tensors, &format!("gp{j}_cov"))?)?,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            return Ok(Box::new(GpModel::assemble(
                spec,
                meta.system,
                d,
                features,
                targets,
                dims,
                info,
            )?));
        }
        Family::Vae | Family::Realnvp => {
            return Ok(Box::new(GenerativeModel::assemble(
                spec,
                meta.system,
                d,
                take(&mut tensors, "params")?,
                take(&mut tensors, "buffers")?,
                features,
                targets,
                info,
            )?));
        }
        _ => {}
    }
    let net = Net::new(spec.config.family, fdim, d, &spec.config);
    let params = take(&mut tensors, "params")?;
    let buffers = take(&mut tensors, "buffers")?;
    use super::engine::Arch;
    if params.size().len() != 2 || params.size()[1] != net.params().total() {
        bail!(
            "params have shape {:?}, the configuration needs [_, {}]",
            params.size(),
            net.params().total()
        );
    }
    if buffers.size()[1] != net.buffers().total() {
        bail!(
            "buffers have shape {:?}, expected [_, {}]",
            buffers.size(),
            net.buffers().total()
        );
    }
    let residual_sigma = vec_f64(&take(&mut tensors, "residual_sigma")?)?;
    Ok(Box::new(NeuralModel::assemble(
        spec,
        meta.system,
        d,
        params,
        buffers,
        features,
        targets,
        residual_sigma,
        info,
    )?))
}
