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
const ENGINE_KEYS: [&str; 14] = [
    "lr",
    "epochs",
    "batch",
    "val_fraction",
    "plateau_factor",
    "plateau_patience",
    "plateau_cooldown",
    "plateau_rule",
    "min_lr",
    "retries",
    "stop_at_floor",
    "standardize",
    "amsgrad",
    "keep_weights",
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

    /// The configuration keys this family reads: the only ones its preset and `--set` may
    /// hold.
    pub fn keys(self) -> Vec<&'static str> {
        let own: &[&str] = match self {
            Family::Arlin => return vec![],
            Family::Gp => {
                return vec![
                    "lr",
                    "epochs",
                    "sparse_above",
                    "inducing",
                    "inducing_inputs",
                    "init_noise",
                ]
            }
            Family::Darnn => &[
                "layers",
                "width",
                "dropout",
                "activation",
                "last_hidden_width",
            ],
            Family::Dmdn => &["components", "layers", "width", "dropout", "residual"],
            Family::Darmdn => &["components", "layers", "width", "dropout"],
            Family::Pets => &["members", "layers", "width", "dropout"],
            Family::Vae => &[
                "layers",
                "width",
                "latent",
                "kde_samples",
                "reconstruction",
                "vae_validation",
            ],
            Family::Realnvp => &[
                "layers",
                "width",
                "couplings",
                "weight_decay",
                "kde_samples",
                "flow_norm_stats",
                "scale_output",
                "first_kept",
            ],
        };
        own.iter().copied().chain(ENGINE_KEYS).collect()
    }

    /// The authors' code's settings for this family, where they differ from the paper's and
    /// mbrl can follow every difference; None where a difference needs an architecture mbrl
    /// does not have yet.
    fn reference_preset(self) -> Option<&'static str> {
        match self {
            Family::Darmdn => Some(include_str!("presets/reference/darmdn.toml")),
            Family::Dmdn => Some(include_str!("presets/reference/dmdn.toml")),
            Family::Darnn => Some(include_str!("presets/reference/darnn.toml")),
            Family::Vae => Some(include_str!("presets/reference/vae.toml")),
            Family::Realnvp => Some(include_str!("presets/reference/realnvp.toml")),
            _ => None,
        }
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

/// The range each key accepts: wide enough for any model of this field, narrow enough that
/// a typo (`components=1000000`) is refused before anything is allocated.
#[derive(Debug, Clone, Copy)]
enum Range {
    /// Whole numbers in `min..=max`.
    Int(i64, i64),
    /// Reals in the interval; `open_min` excludes `min`, `open_max` excludes `max`.
    Real {
        min: f64,
        max: f64,
        open_min: bool,
        open_max: bool,
    },
}

const fn real(min: f64, max: f64, open_min: bool, open_max: bool) -> Range {
    Range::Real {
        min,
        max,
        open_min,
        open_max,
    }
}

/// Largest mixture size `:D` (and `components`).
pub const MAX_COMPONENTS: usize = 100;

/// The values of the keys that name a choice rather than a number.
fn choices_of(key: &str) -> Option<&'static [&'static str]> {
    match key {
        "plateau_rule" => Some(&["sign_aware", "torch"]),
        "activation" => Some(&["tanh", "leaky_relu"]),
        "keep_weights" => Some(&["best_validation", "last_epoch"]),
        "reconstruction" => Some(&["sum", "mean"]),
        "vae_validation" => Some(&["posterior_mean", "prior_draw"]),
        "flow_norm_stats" => Some(&["running_average", "last_batch"]),
        "scale_output" => Some(&["tanh", "linear"]),
        "first_kept" => Some(&["even", "odd"]),
        "inducing_inputs" => Some(&["fixed", "learned"]),
        _ => None,
    }
}

fn range_of(key: &str) -> Option<Range> {
    Some(match key {
        "components" => Range::Int(1, MAX_COMPONENTS as i64),
        "layers" => Range::Int(1, 64),
        "width" => Range::Int(1, 10_000),
        "last_hidden_width" => Range::Int(0, 10_000),
        "members" => Range::Int(1, 100),
        "epochs" => Range::Int(1, 100_000),
        "batch" => Range::Int(1, 1_000_000),
        "plateau_patience" | "plateau_cooldown" => Range::Int(0, 100_000),
        "retries" => Range::Int(0, 100),
        "latent" => Range::Int(1, 1024),
        "couplings" => Range::Int(1, 64),
        "kde_samples" => Range::Int(2, 10_000),
        // An exact GP holds an n × n kernel matrix per dimension: 20,000 points is 3.2 GB.
        "sparse_above" => Range::Int(0, 20_000),
        "inducing" => Range::Int(1, 20_000),
        // Not a resource: any positive rate is allowed, up to where it can only diverge.
        "lr" => real(0.0, 1e6, true, false),
        "val_fraction" | "dropout" => real(0.0, 1.0, false, true),
        "plateau_factor" => real(0.0, 1.0, true, false),
        "min_lr" => real(0.0, 1.0, false, false),
        "weight_decay" => real(0.0, 1.0, false, false),
        "init_noise" => real(0.0, 100.0, true, false),
        _ => return None,
    })
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Range::Int(lo, hi) => write!(f, "a whole number in {lo}..={hi}"),
            Range::Real {
                min,
                max,
                open_min,
                open_max,
            } => write!(
                f,
                "a number in {}{min}, {max}{}",
                if open_min { "(" } else { "[" },
                if open_max { ")" } else { "]" }
            ),
        }
    }
}

/// Checks one `--set` value against its key's range; the error names key, value and range.
fn check_override(key: &str, raw: &str, value: &toml::Value) -> Result<()> {
    if matches!(
        key,
        "stop_at_floor" | "standardize" | "amsgrad" | "residual"
    ) {
        if !value.is_bool() {
            bail!("--set '{key}={raw}': {key} must be true or false, got {raw}");
        }
        return Ok(());
    }
    if let Some(choices) = choices_of(key) {
        if !value.as_str().is_some_and(|v| choices.contains(&v)) {
            bail!(
                "--set '{key}={raw}': {key} must be one of {}, got {raw}",
                choices.join(", ")
            );
        }
        return Ok(());
    }
    let Some(range) = range_of(key) else {
        return Ok(());
    };
    let ok = match (range, value) {
        (Range::Int(lo, hi), toml::Value::Integer(v)) => (lo..=hi).contains(v),
        (
            Range::Real {
                min,
                max,
                open_min,
                open_max,
            },
            toml::Value::Float(_) | toml::Value::Integer(_),
        ) => {
            let v = value
                .as_float()
                .unwrap_or_else(|| value.as_integer().unwrap_or(0) as f64);
            v.is_finite()
                && if open_min { v > min } else { v >= min }
                && if open_max { v < max } else { v <= max }
        }
        _ => false,
    };
    if !ok {
        bail!("--set '{key}={raw}': {key} must be {range}, got {raw}");
    }
    Ok(())
}

/// A model as the command line names it: family, `_det` variant, `:D` components and the
/// preset set (`@reference`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelName {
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

/// The batched trainer's settings, shared by every family of nets.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainerConfig {
    pub lr: f64,
    pub epochs: usize,
    pub batch: usize,
    /// Fraction of the transitions drawn at random for validation (best-weights selection).
    pub val_fraction: f64,
    pub plateau_factor: f64,
    pub plateau_patience: usize,
    pub plateau_cooldown: usize,
    pub min_lr: f64,
    /// Re-initialisations allowed per net after a NaN/inf loss before training fails.
    pub retries: usize,
    /// L2 weight decay added to the gradient, as torch.optim.Adam's `weight_decay` (a key of
    /// RealNVP only; 0 elsewhere).
    pub weight_decay: f64,
    /// When the plateau schedule counts a validation loss as an improvement.
    pub plateau_rule: PlateauRule,
    /// End the fit at the first epoch where every net's learning rate is at `min_lr`: from
    /// there on the schedule can no longer change, and the epochs left are at the smallest
    /// step size (`reports/stop_at_floor.md` measures what they still change).
    pub stop_at_floor: bool,
    /// Standardise inputs and targets with the training rows' mean and standard deviation
    /// (the default, as the paper describes); false trains on raw values, as the authors'
    /// DARMDN code does.
    pub standardize: bool,
    /// Adam with the AMSGrad maximum of the second moments (the default); false is plain
    /// Adam, as the authors' DARNN code trains.
    pub amsgrad: bool,
    /// Which epoch's weights a fit keeps.
    pub keep_weights: KeepWeights,
}

/// Which epoch's weights a fit keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeepWeights {
    /// Each net's weights of its best validation epoch (the paper's protocol).
    #[default]
    BestValidation,
    /// The weights after the last epoch: the authors' RealNVP code returns its model as
    /// trained (`mbrltools.pytorch_utils.train` without `return_best_model`).
    LastEpoch,
}

/// How the VAE's reconstruction error adds up over the target's dimensions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reconstruction {
    /// Squared error summed over dimensions: the Gaussian log-likelihood's own weighting
    /// against the KL term.
    #[default]
    Sum,
    /// Averaged over dimensions, as `F.mse_loss` in the authors' code: the KL term weighs
    /// d times more.
    Mean,
}

/// What the VAE's validation loss (which picks the kept epoch) decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VaeValidation {
    /// The posterior mean of z given (y, s): a noiseless loss.
    #[default]
    PosteriorMean,
    /// A draw of z from the prior N(0, I), as the authors' code scores its validation set
    /// (it decodes `model.sample(x)`, then adds the posterior's KL).
    PriorDraw,
}

/// The statistics RealNVP's batch-norm flow layers use outside training (sampling, density,
/// validation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowNormStats {
    /// A running average of the training batches' statistics (momentum 0.1, unbiased
    /// variance), as torch's BatchNorm1d keeps.
    #[default]
    RunningAverage,
    /// The last training batch's mean and biased variance: the authors' `BatchNormFlow`
    /// keeps its running statistics with momentum 0.
    LastBatch,
}

/// The hidden activation of the plain MLPs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// The paper's (Table 6).
    #[default]
    Tanh,
    /// max(x, 0.01·x), PyTorch's default slope: the authors' DARNN code.
    LeakyRelu,
}

/// The plateau schedule's improvement test, relative threshold 1e-4 either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlateauRule {
    /// Better than best − 1e-4·|best|: a real relative improvement whatever the loss's sign
    /// (our default; the negative log-likelihoods of density nets are often negative).
    #[default]
    SignAware,
    /// PyTorch's ReduceLROnPlateau (mode min, threshold_mode rel): better than
    /// best·(1 − 1e-4), which for a negative best also accepts a slightly *worse* loss, so the
    /// rate is cut less often. The authors' code trains with it.
    Torch,
}

/// The mixture-density nets (DARNN, DMDN, DARMDN, PETS).
#[derive(Debug, Clone, PartialEq)]
pub struct MdnConfig {
    /// Mixture components D (DMDN, DARMDN; 1 for the Gaussian families).
    pub components: usize,
    /// Hidden layers (DARMDN: the input layer plus two per residual block).
    pub layers: usize,
    pub width: usize,
    pub dropout: f64,
    /// Ensemble members, each trained on its own bootstrap resample (PETS; 1 elsewhere).
    pub members: usize,
    /// DMDN only: the residual batch-norm trunk and per-dimension μ/σ heads of the authors'
    /// code instead of the plain tanh MLP (false, the paper's Table 6).
    pub residual: bool,
    /// The MLPs' hidden activation (DARNN's key; tanh elsewhere).
    pub activation: Activation,
    /// DARNN only: an extra last hidden layer of this width before the output (0: none).
    pub last_hidden_width: usize,
    pub trainer: TrainerConfig,
}

/// The Gaussian process.
#[derive(Debug, Clone, PartialEq)]
pub struct GpConfig {
    /// Adam's learning rate on the log-hyperparameters.
    pub lr: f64,
    /// Optimiser iterations.
    pub epochs: usize,
    /// Above this many training points use the sparse (SGPR) approximation.
    pub sparse_above: usize,
    /// Inducing points of the sparse approximation (a random subset of the inputs).
    pub inducing: usize,
    /// Whether the optimiser also moves the inducing inputs.
    pub inducing_inputs: InducingInputs,
    /// Starting noise variance σ², in standardised target units (s² and the lengthscales
    /// start at 1).
    pub init_noise: f64,
}

/// The sampling-only nets (conditional VAE, RealNVP).
#[derive(Debug, Clone, PartialEq)]
pub struct GenerativeConfig {
    pub layers: usize,
    pub width: usize,
    /// Latent dimension of the conditional VAE (0 for RealNVP).
    pub latent: usize,
    /// Affine coupling layers of RealNVP (0 for the VAE).
    pub couplings: usize,
    /// Draws per input behind the kernel density estimates and their Monte Carlo means.
    pub kde_samples: usize,
    /// VAE only: how the reconstruction error adds up over dimensions.
    pub reconstruction: Reconstruction,
    /// VAE only: what the validation loss decodes.
    pub vae_validation: VaeValidation,
    /// RealNVP only: the batch-norm flow statistics outside training.
    pub flow_norm_stats: FlowNormStats,
    /// RealNVP only: what bounds a coupling's log-scale.
    pub scale_output: ScaleOutput,
    /// RealNVP only: which target dimensions the first coupling keeps (passes unchanged).
    pub first_kept: FirstKept,
    pub trainer: TrainerConfig,
}

/// The output of RealNVP's scale nets, the log-scale of a coupling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScaleOutput {
    /// tanh of the net's output: every coupling scales by a factor in (1/e, e).
    #[default]
    Tanh,
    /// The net's linear output, unbounded, as the authors' `CouplingLayer` (its scale net
    /// ends in a Linear layer).
    Linear,
}

/// The inducing inputs of the sparse GP after their random draw from the training inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InducingInputs {
    /// Kept where they were drawn; only the kernel's hyperparameters are optimised.
    #[default]
    Fixed,
    /// Optimised with the hyperparameters, as the authors' gpytorch `InducingPointKernel`
    /// does (its inducing points are a parameter of the model).
    Learned,
}

/// Which target dimensions RealNVP's first coupling keeps; the couplings alternate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FirstKept {
    /// Dimensions 0, 2, 4, …
    #[default]
    Even,
    /// Dimensions 1, 3, 5, …: the authors' first mask is `arange(d) % 2`.
    Odd,
}

/// A family's own settings.
#[derive(Debug, Clone, PartialEq)]
pub enum Settings {
    /// ARLin: closed form, nothing to set.
    ClosedForm,
    Mdn(MdnConfig),
    Gp(GpConfig),
    Generative(GenerativeConfig),
}

/// The configuration of one model: its family, the `_det` choice of its name, and the
/// family's typed settings. Stored flat (the family's keys only) in presets and sidecars.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "FlatConfig", into = "FlatConfig")]
pub struct ModelConfig {
    pub family: Family,
    /// From the name (`_det`): samples are the mean, no density, one particle suffices.
    pub deterministic: bool,
    pub settings: Settings,
}

impl ModelConfig {
    /// The settings of a mixture-density net; an error for any other family.
    pub fn mdn(&self) -> Result<&MdnConfig> {
        match &self.settings {
            Settings::Mdn(c) => Ok(c),
            _ => bail!("{} is not a mixture-density net", self.family),
        }
    }
    pub fn gp(&self) -> Result<&GpConfig> {
        match &self.settings {
            Settings::Gp(c) => Ok(c),
            _ => bail!("{} is not a Gaussian process", self.family),
        }
    }
    pub fn generative(&self) -> Result<&GenerativeConfig> {
        match &self.settings {
            Settings::Generative(c) => Ok(c),
            _ => bail!("{} is not a VAE or RealNVP", self.family),
        }
    }
    /// Sets the training epochs of a family trained by the gradient engine (the loop's
    /// warm-start budget); other families are left as they are.
    pub fn set_engine_epochs(&mut self, epochs: usize) {
        match &mut self.settings {
            Settings::Mdn(c) => c.trainer.epochs = epochs,
            Settings::Generative(c) => c.trainer.epochs = epochs,
            Settings::ClosedForm | Settings::Gp(_) => {}
        }
    }

    /// Sets the initial learning rate of a family trained by the gradient engine (a warm
    /// start's own rate); other families are left as they are.
    pub fn set_engine_lr(&mut self, lr: f64) {
        match &mut self.settings {
            Settings::Mdn(c) => c.trainer.lr = lr,
            Settings::Generative(c) => c.trainer.lr = lr,
            Settings::ClosedForm | Settings::Gp(_) => {}
        }
    }

    /// Training epochs (GP: optimiser iterations); None for a closed-form fit.
    pub fn epochs(&self) -> Option<usize> {
        match &self.settings {
            Settings::ClosedForm => None,
            Settings::Mdn(c) => Some(c.trainer.epochs),
            Settings::Gp(c) => Some(c.epochs),
            Settings::Generative(c) => Some(c.trainer.epochs),
        }
    }
}

/// [`ModelConfig`] as presets and sidecars store it: one flat table of the family's keys.
/// Sidecars written before the typed configurations carry every key, zeros included; the
/// keys a family does not read are ignored when it is read back.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct FlatConfig {
    family: Option<Family>,
    #[serde(default)]
    deterministic: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    components: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    layers: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    width: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    epochs: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    batch: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    val_fraction: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    dropout: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    members: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    plateau_factor: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    plateau_patience: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    plateau_cooldown: Option<usize>,
    /// Absent means the default rule (presets and sidecars written before the key existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    plateau_rule: Option<PlateauRule>,
    #[serde(skip_serializing_if = "Option::is_none")]
    min_lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    retries: Option<usize>,
    /// Absent means false (presets and sidecars written before the key existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    stop_at_floor: Option<bool>,
    /// Absent means true (presets and sidecars written before the key existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    standardize: Option<bool>,
    /// Absent means true (presets and sidecars written before the key existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    amsgrad: Option<bool>,
    /// Absent means false (presets and sidecars written before the key existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    residual: Option<bool>,
    /// Absent means tanh (presets and sidecars written before the key existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    activation: Option<Activation>,
    /// Absent means 0, none (presets and sidecars written before the key existed).
    #[serde(skip_serializing_if = "Option::is_none")]
    last_hidden_width: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    weight_decay: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    latent: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    couplings: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    kde_samples: Option<usize>,
    /// Absent means the default (presets and sidecars written before the key existed); the
    /// same for the five keys below.
    #[serde(skip_serializing_if = "Option::is_none")]
    keep_weights: Option<KeepWeights>,
    #[serde(skip_serializing_if = "Option::is_none")]
    reconstruction: Option<Reconstruction>,
    #[serde(skip_serializing_if = "Option::is_none")]
    vae_validation: Option<VaeValidation>,
    #[serde(skip_serializing_if = "Option::is_none")]
    flow_norm_stats: Option<FlowNormStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    scale_output: Option<ScaleOutput>,
    #[serde(skip_serializing_if = "Option::is_none")]
    first_kept: Option<FirstKept>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sparse_above: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    inducing: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    inducing_inputs: Option<InducingInputs>,
    #[serde(skip_serializing_if = "Option::is_none")]
    init_noise: Option<f64>,
}

fn need<T>(v: Option<T>, family: Family, key: &str) -> Result<T> {
    v.with_context(|| format!("{family}: missing key '{key}'"))
}

impl FlatConfig {
    fn trainer(&self, family: Family) -> Result<TrainerConfig> {
        Ok(TrainerConfig {
            lr: need(self.lr, family, "lr")?,
            epochs: need(self.epochs, family, "epochs")?,
            batch: need(self.batch, family, "batch")?,
            val_fraction: need(self.val_fraction, family, "val_fraction")?,
            plateau_factor: need(self.plateau_factor, family, "plateau_factor")?,
            plateau_patience: need(self.plateau_patience, family, "plateau_patience")?,
            plateau_cooldown: need(self.plateau_cooldown, family, "plateau_cooldown")?,
            min_lr: need(self.min_lr, family, "min_lr")?,
            retries: need(self.retries, family, "retries")?,
            plateau_rule: self.plateau_rule.unwrap_or_default(),
            stop_at_floor: self.stop_at_floor.unwrap_or(false),
            standardize: self.standardize.unwrap_or(true),
            amsgrad: self.amsgrad.unwrap_or(true),
            keep_weights: self.keep_weights.unwrap_or_default(),
            weight_decay: if family == Family::Realnvp {
                need(self.weight_decay, family, "weight_decay")?
            } else {
                0.0
            },
        })
    }

    fn set_trainer(&mut self, t: &TrainerConfig, family: Family) {
        self.lr = Some(t.lr);
        self.epochs = Some(t.epochs);
        self.batch = Some(t.batch);
        self.val_fraction = Some(t.val_fraction);
        self.plateau_factor = Some(t.plateau_factor);
        self.plateau_patience = Some(t.plateau_patience);
        self.plateau_cooldown = Some(t.plateau_cooldown);
        self.min_lr = Some(t.min_lr);
        self.retries = Some(t.retries);
        // Stored only when it is not the default, so default sidecars stay as they were.
        self.plateau_rule = (t.plateau_rule != PlateauRule::default()).then_some(t.plateau_rule);
        self.stop_at_floor = t.stop_at_floor.then_some(true);
        self.standardize = (!t.standardize).then_some(false);
        self.amsgrad = (!t.amsgrad).then_some(false);
        self.keep_weights = (t.keep_weights != KeepWeights::default()).then_some(t.keep_weights);
        if family == Family::Realnvp {
            self.weight_decay = Some(t.weight_decay);
        }
    }
}

impl TryFrom<FlatConfig> for ModelConfig {
    type Error = anyhow::Error;
    fn try_from(f: FlatConfig) -> Result<Self> {
        let family = f.family.context("missing key 'family'")?;
        let settings = match family {
            Family::Arlin => Settings::ClosedForm,
            Family::Darnn | Family::Dmdn | Family::Darmdn | Family::Pets => {
                Settings::Mdn(MdnConfig {
                    components: if family.has_components() {
                        need(f.components, family, "components")?
                    } else {
                        1
                    },
                    layers: need(f.layers, family, "layers")?,
                    width: need(f.width, family, "width")?,
                    dropout: need(f.dropout, family, "dropout")?,
                    members: if family == Family::Pets {
                        need(f.members, family, "members")?
                    } else {
                        1
                    },
                    residual: f.residual.unwrap_or(false),
                    activation: f.activation.unwrap_or_default(),
                    last_hidden_width: f.last_hidden_width.unwrap_or(0),
                    trainer: f.trainer(family)?,
                })
            }
            Family::Gp => Settings::Gp(GpConfig {
                lr: need(f.lr, family, "lr")?,
                epochs: need(f.epochs, family, "epochs")?,
                sparse_above: need(f.sparse_above, family, "sparse_above")?,
                inducing: need(f.inducing, family, "inducing")?,
                inducing_inputs: f.inducing_inputs.unwrap_or_default(),
                init_noise: need(f.init_noise, family, "init_noise")?,
            }),
            Family::Vae | Family::Realnvp => Settings::Generative(GenerativeConfig {
                layers: need(f.layers, family, "layers")?,
                width: need(f.width, family, "width")?,
                latent: if family == Family::Vae {
                    need(f.latent, family, "latent")?
                } else {
                    0
                },
                couplings: if family == Family::Realnvp {
                    need(f.couplings, family, "couplings")?
                } else {
                    0
                },
                kde_samples: need(f.kde_samples, family, "kde_samples")?,
                reconstruction: f.reconstruction.unwrap_or_default(),
                vae_validation: f.vae_validation.unwrap_or_default(),
                flow_norm_stats: f.flow_norm_stats.unwrap_or_default(),
                scale_output: f.scale_output.unwrap_or_default(),
                first_kept: f.first_kept.unwrap_or_default(),
                trainer: f.trainer(family)?,
            }),
        };
        Ok(ModelConfig {
            family,
            deterministic: f.deterministic,
            settings,
        })
    }
}

impl From<ModelConfig> for FlatConfig {
    fn from(c: ModelConfig) -> Self {
        let family = c.family;
        let mut f = FlatConfig {
            family: Some(family),
            deterministic: c.deterministic,
            ..FlatConfig::default()
        };
        match &c.settings {
            Settings::ClosedForm => {}
            Settings::Mdn(m) => {
                if family.has_components() {
                    f.components = Some(m.components);
                }
                if family == Family::Pets {
                    f.members = Some(m.members);
                }
                f.layers = Some(m.layers);
                f.width = Some(m.width);
                f.dropout = Some(m.dropout);
                // Stored only when set, so default sidecars stay as they were.
                f.residual = m.residual.then_some(true);
                f.activation = (m.activation != Activation::default()).then_some(m.activation);
                f.last_hidden_width = (m.last_hidden_width > 0).then_some(m.last_hidden_width);
                f.set_trainer(&m.trainer, family);
            }
            Settings::Gp(g) => {
                f.lr = Some(g.lr);
                f.epochs = Some(g.epochs);
                f.sparse_above = Some(g.sparse_above);
                f.inducing = Some(g.inducing);
                // Stored only when set, so default sidecars stay as they were.
                f.inducing_inputs =
                    (g.inducing_inputs != InducingInputs::default()).then_some(g.inducing_inputs);
                f.init_noise = Some(g.init_noise);
            }
            Settings::Generative(g) => {
                f.layers = Some(g.layers);
                f.width = Some(g.width);
                if family == Family::Vae {
                    f.latent = Some(g.latent);
                } else {
                    f.couplings = Some(g.couplings);
                }
                f.kde_samples = Some(g.kde_samples);
                // Stored only when not the default, so default sidecars stay as they were.
                f.reconstruction =
                    (g.reconstruction != Reconstruction::default()).then_some(g.reconstruction);
                f.vae_validation =
                    (g.vae_validation != VaeValidation::default()).then_some(g.vae_validation);
                f.flow_norm_stats =
                    (g.flow_norm_stats != FlowNormStats::default()).then_some(g.flow_norm_stats);
                f.scale_output =
                    (g.scale_output != ScaleOutput::default()).then_some(g.scale_output);
                f.first_kept = (g.first_kept != FirstKept::default()).then_some(g.first_kept);
                f.set_trainer(&g.trainer, family);
            }
        }
        f
    }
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
        let mut table: toml::Table = family
            .preset()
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
            .and_then(|t| t.get(&d.to_string()))
            .and_then(toml::Value::as_table)
        {
            for (k, v) in extra {
                table.insert(k.clone(), v.clone());
            }
        }
        if name.reference {
            let reference: toml::Table = family
                .reference_preset()
                .with_context(|| {
                    format!(
                        "model '{name}': {family} has no @reference preset yet (the authors' code differs from the paper in ways mbrl cannot follow for it yet); @reference is available for darmdn, dmdn, darnn, vae and realnvp"
                    )
                })?
                .parse()
                .context("reference preset is not valid TOML")?;
            for (k, v) in reference {
                table.insert(k, v);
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
            let parsed: toml::Value = format!("v = {}", value.trim())
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.trim().to_string()));
            check_override(key, value.trim(), &parsed)?;
            let value = parsed;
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
        config
            .validate()
            .with_context(|| format!("model '{name}'"))?;
        Ok(ModelSpec { name, config })
    }
}

/// Resolves several models with one set of overrides (`eval --set`): each override applies to
/// the models whose family has its key; a key no listed model has is an error.
pub fn resolve_all(names: &[ModelName], overrides: &[String]) -> Result<Vec<ModelSpec>> {
    let key_of = |o: &str| o.split_once('=').map(|(k, _)| k.trim().to_string());
    for o in overrides {
        let key = key_of(o).with_context(|| format!("--set '{o}': expected key=value"))?;
        if key != "deterministic"
            && !names
                .iter()
                .any(|n| n.family.keys().contains(&key.as_str()))
        {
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

impl TrainerConfig {
    fn validate(&self) -> Result<()> {
        if self.batch == 0 || self.epochs == 0 {
            bail!("batch and epochs must be at least 1");
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            bail!("lr must be positive");
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            bail!("val_fraction must be in [0, 1)");
        }
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            bail!("weight_decay must be non-negative");
        }
        Ok(())
    }
}

impl ModelConfig {
    fn validate(&self) -> Result<()> {
        match &self.settings {
            Settings::ClosedForm => {}
            Settings::Mdn(m) => {
                if m.layers == 0 || m.width == 0 {
                    bail!("layers and width must be at least 1");
                }
                if self.family == Family::Darmdn && m.layers % 2 == 0 {
                    bail!(
                        "darmdn needs an odd number of layers (input layer + 2 per residual block)"
                    );
                }
                if !(0.0..1.0).contains(&m.dropout) {
                    bail!("dropout must be in [0, 1)");
                }
                if m.components == 0 || m.members == 0 {
                    bail!("components and members must be at least 1");
                }
                m.trainer.validate()?;
            }
            Settings::Gp(g) => {
                if g.inducing == 0 || g.epochs == 0 {
                    bail!("gp needs inducing ≥ 1 and epochs (optimiser iterations) ≥ 1");
                }
                if !(g.lr > 0.0 && g.lr.is_finite()) {
                    bail!("lr must be positive");
                }
                if !(g.init_noise > 0.0 && g.init_noise.is_finite()) {
                    bail!("init_noise must be positive");
                }
            }
            Settings::Generative(g) => {
                if g.layers == 0 || g.width == 0 {
                    bail!("layers and width must be at least 1");
                }
                if self.family == Family::Vae && (g.latent == 0 || g.kde_samples < 2) {
                    bail!("vae needs latent ≥ 1 and kde_samples ≥ 2");
                }
                if self.family == Family::Realnvp && (g.couplings == 0 || g.kde_samples < 2) {
                    bail!("realnvp needs couplings ≥ 1 and kde_samples ≥ 2");
                }
                g.trainer.validate()?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            (t.weight_decay, t.keep_weights),
            (2e-5, KeepWeights::LastEpoch)
        );
        assert_eq!(
            gen("realnvp").trainer.keep_weights,
            KeepWeights::BestValidation
        );
        let stored =
            |name: &str| serde_json::to_value(ModelSpec::parse(name, &[]).unwrap().config).unwrap();
        let (paper, reference) = (stored("realnvp"), stored("realnvp@reference"));
        for key in [
            "keep_weights",
            "flow_norm_stats",
            "scale_output",
            "first_kept",
        ] {
            assert!(paper.get(key).is_none(), "{key} in {paper}");
            assert!(reference.get(key).is_some(), "{key} not in {reference}");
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
                    "gp's keys: lr, epochs, sparse_above, inducing, inducing_inputs, init_noise"
                ),
            "{gp}"
        );
        assert!(msg(ModelSpec::parse("vae", &["members=3".into()])).contains("vae has no key"));
        assert!(msg(ModelSpec::parse("arlin", &["lr=1".into()])).contains("arlin has no settings"));
        assert!(msg(ModelSpec::parse("gp", &["deterministic=true".into()]))
            .contains("the name chooses it"));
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
                "init_noise",
                "lr",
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
}
