"""Reads a sweep folder as an outside client would: the sweep file with tomllib, each cell's
run.json, and every seed's epochs.parquet with polars. Checks that the cells are the product
named in docs/sweeps.md (system__model__planner, other characters as '-') with the file's loop
settings, and that every seed holds each epoch at most once, in order. Prints JSON:
{cell: {seed: [mean_reward per epoch]}}."""

import json
import re
import sys
import tomllib
from pathlib import Path

import polars as pl

if sys.argv[1] == "--curves":
    # report sweep's learning curves: the run labels it holds, and each run's epochs.
    d = pl.read_parquet(sys.argv[2])
    print(json.dumps({r: d.filter(pl.col("run") == r)["epoch"].to_list() for r in d["run"].unique().sort()}))
    sys.exit(0)

if sys.argv[1] == "--run":
    # A plain loop run folder: its seeds' rewards only, for comparison.
    run = Path(sys.argv[2])
    seeds = json.loads((run / "run.json").read_text())["seeds"]
    print(json.dumps({
        str(seed): pl.read_parquet(run / f"seed_{seed}" / "epochs.parquet").sort("epoch")["mean_reward"].to_list()
        for seed in seeds
    }))
    sys.exit(0)

out = Path(sys.argv[1])
sweep = tomllib.loads((out / "sweep.toml").read_text())


def clean(s):
    return re.sub(r"[^A-Za-z0-9_.]", "-", s)


result = {}
for system in sweep["systems"]:
    for model in sweep["models"]:
        for planner in sweep["planners"]:
            cell = f"{clean(system)}__{clean(model)}__{clean(planner)}"
            run = json.loads((out / cell / "run.json").read_text())
            assert run["system"] == system and run["model"] == model, run
            assert run["planner"] == planner, run
            assert run["epochs"] == sweep["epochs"] and run["steps"] == sweep["steps"], run
            assert run["seeds"] == sweep["seeds"], run
            want = [f"{k}={v}" for k, v in sweep.get("set", {}).get(model, {}).items()]
            assert run["overrides"] == want, (run["overrides"], want)
            result[cell] = {}
            for seed in sweep["seeds"]:
                path = out / cell / f"seed_{seed}" / "epochs.parquet"
                if not path.exists():
                    continue
                d = pl.read_parquet(path).sort("epoch")
                epochs = d["epoch"].to_list()
                assert epochs == list(range(1, len(epochs) + 1)), epochs
                result[cell][str(seed)] = d["mean_reward"].to_list()
print(json.dumps(result))
