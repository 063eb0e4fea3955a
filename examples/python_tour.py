"""A tour of the `microbrl` package, the way a notebook would use it.

1. A committed `mbrl eval` report's metric table as a polars frame: the per-model R2(10) on
   held-out folds, with a 90 % interval over folds, drawn as one figure (PNG).
2. A model trained on a trace, then used as a gymnasium environment: a random agent's
   episode inside the model, scored with the system's own reward.

Usage: python examples/python_tour.py --trace TRACE --report REPORT_DIR --out OUT_DIR
Prints the table and the episode's return; writes OUT_DIR/r2_by_model.png and
OUT_DIR/r2_by_model.csv (the figure's numbers).
"""
import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import numpy as np
import polars as pl

import microbrl

T90 = {2: 6.314, 3: 2.920, 4: 2.353, 5: 2.132, 6: 2.015, 7: 1.943, 8: 1.895, 9: 1.860, 10: 1.833}


def r2_by_model(report: Path) -> pl.DataFrame:
    metrics = microbrl.read_metrics(report)
    cells = metrics.filter((pl.col("metric") == "r2_L") & (pl.col("split") == "valid") & (pl.col("dimension") == "all"))
    table = cells.group_by("model").agg(
        pl.col("value").mean().alias("r2_10"),
        pl.col("value").std().alias("sd"),
        pl.len().alias("folds"),
    )
    half = [T90.get(n, 1.645) * sd / np.sqrt(n) for sd, n in zip(table["sd"], table["folds"])]
    return table.with_columns(pl.Series("ci90", half)).sort("r2_10", descending=True)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--trace", required=True)
    p.add_argument("--report", required=True)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    table = r2_by_model(Path(a.report))
    print(table)
    table.write_csv(out / "r2_by_model.csv")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.barh(table["model"].to_list(), table["r2_10"].to_list(), xerr=table["ci90"].to_list(), color="#4c72b0")
    ax.set_xlabel("R2(10) on validation folds, 90 % CI")
    ax.set_title(Path(a.report).name)
    ax.invert_yaxis()
    fig.tight_layout()
    fig.savefig(out / "r2_by_model.png", dpi=120)

    model = microbrl.fit("darmdn:3", a.trace, set={"epochs": 20}, seed=0)
    env = microbrl.ModelEnv(model)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    total, steps, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        total += reward
        steps += 1
        done = terminated or truncated
    print(f"a random agent inside {model.name} of {model.system.name}: return {total:.2f} over {steps} steps")
    print(f"wrote {out / 'r2_by_model.png'} and {out / 'r2_by_model.csv'}")


if __name__ == "__main__":
    main()
