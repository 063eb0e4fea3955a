//! ARLin's keys.

use serde::{Deserialize, Serialize};

use crate::model::settings::FamilyConfig;

/// ARLin's keys: none, a least-squares fit has nothing to set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArlinConfig {}

impl FamilyConfig for ArlinConfig {}
