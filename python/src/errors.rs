//! mbrl's errors as Python exceptions with the CLI's one-line message: a missing file is a
//! `FileNotFoundError`, another I/O failure an `OSError`, a stop by Ctrl-C a
//! `KeyboardInterrupt`, a fit that never passed its health check an `UnhealthyFitError` (a
//! `RuntimeError`), and everything else (bad names, keys, shapes, values) a `ValueError`.

use pyo3::exceptions::{
    PyFileNotFoundError, PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyValueError,
};
use pyo3::PyErr;

pyo3::create_exception!(
    _native,
    UnhealthyFitError,
    PyRuntimeError,
    "A fit that failed its health check on every attempt (`mbrl::metrics::fit_one_checked`)."
);

pub fn to_py(e: anyhow::Error) -> PyErr {
    let line = format!("{e:#}").replace('\n', " ");
    if mbrl::interrupt::of(&e).is_some() {
        return PyKeyboardInterrupt::new_err(line);
    }
    if e.chain().any(|c| c.is::<mbrl::metrics::UnhealthyFit>()) {
        return UnhealthyFitError::new_err(line);
    }
    match e.chain().find_map(|c| c.downcast_ref::<std::io::Error>()) {
        Some(io) if io.kind() == std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(line),
        Some(_) => PyOSError::new_err(line),
        None => PyValueError::new_err(line),
    }
}

/// `?` for mbrl's results inside the bindings.
pub trait OrPyErr<T> {
    fn py(self) -> Result<T, PyErr>;
}

impl<T> OrPyErr<T> for anyhow::Result<T> {
    fn py(self) -> Result<T, PyErr> {
        self.map_err(to_py)
    }
}

pub fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
