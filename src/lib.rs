//! mbrl: micro-data model-based reinforcement learning around MCAP trace logs.
//!
//! Modules follow the data flow: [`system`] (real dynamics) → [`policy`] and [`rollout`]
//! (acting and logging) → [`trace`] (the data model and its files) → later stages; [`cli`] is
//! a thin layer on top.

pub mod bench;
pub mod cli;
pub mod mbrl_loop;
pub mod metrics;
pub mod model;
pub mod planning;
pub mod policy;
pub mod render;
pub mod report;
pub mod rollout;
pub mod system;
pub mod trace;
