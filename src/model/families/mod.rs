//! The model families and the one list that names them. A family trains many models at once
//! (cross-validation folds share one batched run), and rebuilds a model from its stored
//! tensors; everything else goes through the traits of `model::interface`.

pub(crate) mod arlin;
pub(crate) mod generative;
pub(crate) mod gp;
pub(crate) mod mdn;

use anyhow::Result;

use super::config::ModelSpec;
use super::data::Transitions;
use super::engine::{EpochProgress, TrainOptions};
use super::interface::SystemModel;
use super::name::Family;
use super::store::Stored;

/// One family of system models: how to train it and how to load it back.
pub(crate) trait ModelFamily: Sync {
    /// The [`Family`] values (model names) this implementation serves.
    fn serves(&self) -> &'static [Family];
    /// One model per data set; `seeds[k]` seeds data set k.
    fn fit_many(
        &self,
        spec: &ModelSpec,
        datasets: &[Transitions],
        seeds: &[u64],
        options: &TrainOptions,
        progress: &mut dyn FnMut(EpochProgress<'_>),
    ) -> Result<Vec<Box<dyn SystemModel>>>;
    /// Rebuilds a model from what its `save` wrote.
    fn load(&self, stored: Stored) -> Result<Box<dyn SystemModel>>;
}

/// Every family. A new key is one field of its family's struct (`<family>/config.rs`,
/// with its range or choices on the field); the struct is the key list, the sidecar format
/// and the `--set` check at once. A new family is one module above with its `config.rs`,
/// one line here, one line in `model::config`'s `settings!` list, its name in
/// `model::name::Family` and its preset in `src/model/presets/`.
pub(crate) static FAMILIES: [&dyn ModelFamily; 4] = [
    &arlin::ArLinFamily,
    &mdn::MdnFamily,
    &gp::GpFamily,
    &generative::GenerativeFamily,
];

/// The implementation serving `family`.
pub(crate) fn of(family: Family) -> &'static dyn ModelFamily {
    FAMILIES
        .iter()
        .copied()
        .find(|f| f.serves().contains(&family))
        .unwrap_or_else(|| panic!("no family in FAMILIES serves {family}"))
}

/// Boxes a family's concrete models.
pub(crate) fn boxed<M: SystemModel + 'static>(models: Vec<M>) -> Vec<Box<dyn SystemModel>> {
    models
        .into_iter()
        .map(|m| Box::new(m) as Box<dyn SystemModel>)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_is_served_exactly_once() {
        for family in Family::ALL {
            let n = FAMILIES
                .iter()
                .filter(|f| f.serves().contains(&family))
                .count();
            assert_eq!(n, 1, "{family}");
        }
    }
}
