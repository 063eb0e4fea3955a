"""The notebook-style example runs, and its figure's numbers are the metric table's own,
recomputed here with polars from the committed Parquet file."""
import subprocess
import sys

import numpy as np
import polars as pl

from conftest import REPO


def test_the_tour_example_runs_and_draws_the_reports_numbers(work, traces):
    out = work / "tour"
    report = REPO / "reports" / "static_acrobot_linear"
    done = subprocess.run(
        [sys.executable, str(REPO / "examples" / "python_tour.py"), "--trace", f"{traces['pendulum']}.parquet", "--report", str(report), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert "a random agent inside darmdn:3 of pendulum: return" in done.stdout
    png = (out / "r2_by_model.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    drawn = pl.read_csv(out / "r2_by_model.csv")
    raw = pl.read_parquet(report / "metrics.parquet")
    for row in drawn.iter_rows(named=True):
        values = raw.filter(
            (pl.col("model") == row["model"]) & (pl.col("metric") == "r2_L") & (pl.col("split") == "valid") & (pl.col("dimension") == "all")
        )["value"].to_numpy()
        assert row["folds"] == len(values) and np.isclose(row["r2_10"], values.mean(), rtol=1e-12)
