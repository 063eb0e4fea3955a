//! Reports: polars aggregations of the metric tables into Markdown, shaped like the paper's.

pub mod loop_report;
pub mod static_report;
pub mod svg;

/// 90 % Gaussian confidence half-width of a mean over `n` values with sample std `std`.
pub fn ci90(std: f64, n: usize) -> f64 {
    if n < 2 || !std.is_finite() {
        return 0.0;
    }
    1.645 * std / (n as f64).sqrt()
}
