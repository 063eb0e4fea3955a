"""Traces and tables as polars frames. A trace is checked as the CLI checks it (its MCAP and
Parquet mirror must agree, every episode must be sound) before polars reads the mirror."""
from __future__ import annotations

import json
import os
from pathlib import Path

import polars as pl

from ._load import _native


def trace_info(path) -> dict:
    """A trace's metadata (`system`, `policy`, `seed`, `content_hash`, …), its system's spec,
    and the path of its Parquet mirror."""
    meta, spec_json, parquet, content_hash = _native.trace_info(os.fspath(path))
    return {"metadata": dict(meta), "spec": json.loads(spec_json), "parquet": str(parquet), "content_hash": content_hash}


def open_trace(path, info: bool = False):
    """The trace at `path` (`.mcap`, `.parquet` or the name without extension) as one row per
    logged observation; with `info=True`, `(frame, trace_info(path))`."""
    details = trace_info(path)
    parquet = Path(details["parquet"])
    if not parquet.exists():
        raise FileNotFoundError(f"{parquet}: the trace's Parquet mirror is missing (`mbrl export` writes it)")
    frame = pl.read_parquet(parquet)
    return (frame, details) if info else frame


def _table(path: Path, what: str) -> pl.DataFrame:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no {what} here")
    return pl.read_parquet(path)


def read_metrics(report_dir) -> pl.DataFrame:
    """The per-fold, per-dimension metric table of an `mbrl eval` report folder."""
    return _table(Path(report_dir) / "metrics.parquet", "metric table (mbrl eval writes metrics.parquet)")


def read_loop(run_dir) -> pl.DataFrame:
    """The per-epoch table of an `mbrl loop` run folder (all its seeds)."""
    return _table(Path(run_dir) / "epochs.parquet", "loop table (mbrl loop writes epochs.parquet)")
