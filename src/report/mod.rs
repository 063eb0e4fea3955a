//! Reports: polars aggregations of the metric tables into Markdown, shaped like the paper's.

pub mod loop_report;
pub mod published;
pub mod static_report;
pub mod svg;
pub mod sweep_report;
