//! The families' presets as TOML data: the paper's settings (`<family>.toml`) and the
//! authors' code's where they differ (`reference/<family>.toml`, each key saying which
//! behaviour of that code it follows). `model::config` deserialises them into the family's
//! struct like any `--set`.

use super::name::Family;

/// The paper's preset of `family` (TOML, the family's keys).
pub(crate) fn paper(family: Family) -> &'static str {
    match family {
        Family::Arlin => include_str!("arlin.toml"),
        Family::Darnn => include_str!("darnn.toml"),
        Family::Dmdn => include_str!("dmdn.toml"),
        Family::Darmdn => include_str!("darmdn.toml"),
        Family::Pets => include_str!("pets.toml"),
        Family::Gp => include_str!("gp.toml"),
        Family::Vae => include_str!("vae.toml"),
        Family::Realnvp => include_str!("realnvp.toml"),
    }
}

/// The authors' code's settings for `family`, where they differ from the paper's and mbrl
/// can follow every difference; None where a difference needs an architecture mbrl does not
/// have yet.
pub(crate) fn reference(family: Family) -> Option<&'static str> {
    match family {
        Family::Darmdn => Some(include_str!("reference/darmdn.toml")),
        Family::Dmdn => Some(include_str!("reference/dmdn.toml")),
        Family::Darnn => Some(include_str!("reference/darnn.toml")),
        Family::Vae => Some(include_str!("reference/vae.toml")),
        Family::Realnvp => Some(include_str!("reference/realnvp.toml")),
        Family::Gp => Some(include_str!("reference/gp.toml")),
        _ => None,
    }
}
