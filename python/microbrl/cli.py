"""The mbrl command line, for the stages the package does not expose directly. It runs in a
process of its own (`python -m microbrl STAGE …`), built into the package's extension, so it
is always the mbrl that the package is."""
from __future__ import annotations

import os
import subprocess
import sys


def _error_of(stderr: str) -> str | None:
    """The error a failed run printed: from its first `error:` line up to the first blank
    line (mbrl's own errors are one line; the command-line parser's add a `tip:`), without
    the usage text and the `--help` hint after it, nor the progress lines before it."""
    lines = stderr.splitlines()
    start = next((i for i, l in enumerate(lines) if l.startswith("error:")), None)
    if start is None:
        return None
    end = next((i for i in range(start, len(lines)) if not lines[i].strip()), len(lines))
    return " ".join(l.strip() for l in lines[start:end] if l.strip())


def run(stage: str, *args, check: bool = True, capture: bool = False) -> subprocess.CompletedProcess:
    """Runs `mbrl STAGE ARGS…`; with `check`, a non-zero exit raises `RuntimeError` with the
    CLI's error (`error: unrecognized subcommand 'x'`, `error: unknown system …`)."""
    argv = [sys.executable, "-m", "microbrl", str(stage), *map(os.fspath, args)]
    done = subprocess.run(argv, capture_output=capture or check, text=True)
    if check and done.returncode != 0:
        error = _error_of(done.stderr or "")
        if error is None:
            lines = (done.stderr or "").strip().splitlines()
            error = lines[-1] if lines else f"mbrl {stage} exited with {done.returncode}"
        raise RuntimeError(error)
    if check and not capture:
        sys.stdout.write(done.stdout or "")
        sys.stderr.write(done.stderr or "")
    return done
