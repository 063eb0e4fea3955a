//! Reports: the metric tables (read by polars) aggregated into Markdown, shaped like the paper's.

pub(crate) mod loop_report;
pub(crate) mod published;
pub(crate) mod static_report;
pub(crate) mod svg;
pub(crate) mod sweep_report;

pub use static_report::aggregate;
