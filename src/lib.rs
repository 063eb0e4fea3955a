//! mbrl: micro-data model-based reinforcement learning around MCAP trace logs.
//!
//! Modules follow the data flow, each importing only earlier ones: [`system`] (real
//! dynamics) → [`trace`] (the data model and its files) → [`policy`] and [`rollout`] (acting
//! and logging) → [`model`] (learned
//! system models) → [`metrics`] (static metrics and simulated futures) → [`planning`] →
//! [`mbrl_loop`] → [`sweep`] (many loop runs) → [`render`] and [`report`]; [`seeds`], [`stats`], [`output`] (safe file
//! writing), [`interrupt`] (clean stops on signals) and [`guard`] (decoder panics as errors) are the small shared utilities every
//! stage may use, and [`cli`] is a thin layer on top.

pub mod bench;
pub mod cli;
pub mod determinism;
pub mod guard;
pub mod interrupt;
pub mod mbrl_loop;
pub mod metrics;
pub mod model;
pub mod output;
pub mod planning;
pub mod policy;
pub mod render;
pub mod report;
pub mod rollout;
pub mod seeds;
pub mod stats;
pub mod sweep;
pub mod system;
pub mod trace;
