"""The mbrl command line, for the stages the package does not expose directly. It runs in a
process of its own (`python -m microbrl STAGE …`), built into the package's extension, so it
is always the mbrl that the package is."""
from __future__ import annotations

import os
import subprocess
import sys


def run(stage: str, *args, check: bool = True, capture: bool = False) -> subprocess.CompletedProcess:
    """Runs `mbrl STAGE ARGS…`; with `check`, a non-zero exit raises `RuntimeError` with the
    CLI's error line."""
    argv = [sys.executable, "-m", "microbrl", str(stage), *map(os.fspath, args)]
    done = subprocess.run(argv, capture_output=capture or check, text=True)
    if check and done.returncode != 0:
        line = (done.stderr or "").strip().splitlines()
        raise RuntimeError(line[-1] if line else f"mbrl {stage} exited with {done.returncode}")
    if check and not capture:
        sys.stdout.write(done.stdout or "")
        sys.stderr.write(done.stderr or "")
    return done
