"""Shared fixtures: the mbrl CLI the package is checked against, recorded traces of every
built-in system, a user's logged system, and the authors' reference data.

The CLI is the release binary `make` built (`MBRL_BIN`), so the package's numbers are
compared with the real command line, not with the package itself; without `MBRL_BIN` the
package's own `python -m microbrl` stands in."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TOOLS = REPO / "tests" / "python"


def cli_argv():
    binary = os.environ.get("MBRL_BIN")
    return [binary] if binary else [sys.executable, "-m", "microbrl"]


def mbrl(*args, ok=True):
    """Runs the CLI; returns the completed process (asserting success unless ok=False)."""
    done = subprocess.run(cli_argv() + [str(a) for a in args], capture_output=True, text=True)
    if ok:
        assert done.returncode == 0, f"mbrl {' '.join(map(str, args))}: {done.stderr}"
    return done


@pytest.fixture(scope="session")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("microbrl")


@pytest.fixture(scope="session")
def traces(work):
    """A random-policy trace of every built-in system: {name: path without extension}."""
    import microbrl

    out = {}
    for name in microbrl.systems():
        base = work / f"random_{name}"
        mbrl("record", "--system", name, "--policy", "random", "--episodes", "4", "--steps", "60", "--seed", "1", "--out", base)
        out[name] = base
    return out


@pytest.fixture(scope="session")
def logged_trace(work):
    """A user's own MCAP log (ROS 2 encoding, the swinging pendulum whose joint counts turns),
    imported with the committed log spec: the trace of system `log:pendulum_log`."""
    log = work / "swing.mcap"
    subprocess.run(
        [sys.executable, str(TOOLS / "write_pendulum_log.py"), "ros2", str(log), str(work / "swing.truth.json"), "--swing", "--unwrapped"],
        check=True,
    )
    # The committed spec with the swing's ±6 N·m motor (as tests/all/logs.rs does).
    text = (REPO / "tests" / "data" / "pendulum_log.toml").read_text()
    spec = work / "swing.toml"
    spec.write_text(text.replace("low = -2.0\nhigh = 2.0", "low = -6.0\nhigh = 6.0"))
    assert "low = -6.0" in spec.read_text()
    out = work / "swing_trace"
    mbrl("import-mcap", log, "--spec", spec, "--out", out)
    return out


@pytest.fixture(scope="session")
def reference_data():
    root = Path(os.environ.get("MBRL_REFERENCE_DATA", REPO.parent / "shared" / "reference-data"))
    if not (root / "acrobot").is_dir():
        pytest.fail(f"the authors' reference data is not at {root} (set MBRL_REFERENCE_DATA)")
    return root
