//! The array boundary: float64 C-contiguous rows in, new float64 arrays out, with a
//! `ValueError` that names the argument when a shape does not fit.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::value_error;

/// The rows of a 2-D argument `what`, which must have `width` columns; returns them with
/// their count.
pub fn rows<'a>(
    a: &'a PyReadonlyArray2<'_, f64>,
    what: &str,
    width: usize,
) -> PyResult<(&'a [f64], usize)> {
    let shape = a.shape();
    if shape[1] != width {
        return Err(value_error(format!(
            "{what} has {} columns, expected {width}",
            shape[1]
        )));
    }
    let slice = a
        .as_slice()
        .map_err(|_| value_error(format!("{what} is not a C-contiguous array")))?;
    Ok((slice, shape[0]))
}

/// Rows of several arguments that must agree on their count.
pub fn same_count(counts: &[(&str, usize)]) -> PyResult<usize> {
    let n = counts[0].1;
    if let Some((what, m)) = counts.iter().find(|(_, m)| *m != n) {
        return Err(value_error(format!(
            "{what} has {m} rows, {} has {n}",
            counts[0].0
        )));
    }
    Ok(n)
}

pub fn matrix<'py>(
    py: Python<'py>,
    values: Vec<f64>,
    n: usize,
    d: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    PyArray1::from_vec(py, values).reshape([n, d])
}

/// A model's predictions (N × d), which must be finite before they reach Python: a NaN would
/// travel silently into a learner's replay buffer. Finite but huge inputs (far outside the
/// training data) are what makes a net overflow.
pub fn finite_predictions(values: &[f64], d: usize, model: &str) -> PyResult<()> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(value_error(format!(
            "{model} predicted a non-finite value ({}) for row {}: its inputs lie far outside what it was trained on",
            values[i],
            i / d.max(1)
        )));
    }
    Ok(())
}

/// A model's predictions as the N × d array Python gets, refused where they are not finite
/// ([`finite_predictions`]).
pub fn predictions<'py>(
    py: Python<'py>,
    values: Vec<f64>,
    n: usize,
    d: usize,
    model: &str,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    finite_predictions(&values, d, model)?;
    matrix(py, values, n, d)
}

/// Values that must be finite before they reach a model (NaN would travel silently).
pub fn finite(values: &[f64], what: &str) -> PyResult<()> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(value_error(format!(
            "{what} holds a non-finite value ({}) at flat index {i}",
            values[i]
        )));
    }
    Ok(())
}
