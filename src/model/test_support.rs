//! Unit tests' shared data: the paper authors' reference files and the project's Python
//! clients, found as the integration tests find them, for the unit tests that check an
//! internal (a model's weights, a baseline's coefficients) against an independent source.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::Transitions;

/// The binary pins libtorch's and MKL's CPU kernels before its first tensor operation
/// (`crate::determinism`); so must the unit-test process, whose tests run tensor operations
/// in any order and on any thread. A constructor in `.init_array` runs before the harness
/// starts: without it, MKL's unpinned branch made a product's last bits depend on where its
/// arrays sat in memory, and a bit-for-bit test passed alone and failed beside the others.
#[used]
#[link_section = ".init_array"]
static PIN_CPU_KERNELS: extern "C" fn() = {
    extern "C" fn pin() {
        crate::determinism::pin_cpu_kernels();
    }
    pin
};

/// `../shared/reference-data`, or `MBRL_REFERENCE_DATA`.
pub(crate) fn reference_csv(system: &str, set: &str) -> PathBuf {
    let dir = std::env::var_os("MBRL_REFERENCE_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/reference-data"));
    let csv = dir.join(system).join(set).join("X_train.csv");
    assert!(
        csv.exists(),
        "reference data not found at {} (set MBRL_REFERENCE_DATA)",
        csv.display()
    );
    csv
}

/// The authors' Acrobot data of one policy (`linear` or `random`), as transitions.
pub(crate) fn acrobot_transitions(set: &str) -> Transitions {
    let trace = crate::trace::csv_io::import(
        &reference_csv("acrobot", set),
        &crate::system::acrobot::Acrobot,
        set,
    )
    .unwrap();
    Transitions::from_trace(&trace).unwrap()
}

/// Runs `tests/python/SCRIPT` with the project virtualenv's Python and returns its stdout.
pub(crate) fn python(script: &str, args: &[&str]) -> String {
    let python = std::env::var("MBRL_PYTHON").expect(
        "MBRL_PYTHON is not set: run the tests through `make test`, which sets up the virtualenv",
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(script);
    let out = Command::new(python)
        .arg(&script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}
