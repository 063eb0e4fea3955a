"""Merges `bench/dyna_sb3.py` results (one or more results.csv) into the report's table:
per arm, the mean return over seeds with a 90 % Student-t interval, real steps, model steps
and wall time.

Usage: python bench/dyna_report.py RESULTS.csv… > TABLE.md
"""
import statistics
import sys

import polars as pl

T90 = {1: 6.314, 2: 2.920, 3: 2.353, 4: 2.132, 5: 2.015, 6: 1.943, 7: 1.895, 8: 1.860, 9: 1.833}
LABEL = {
    # One Dyna round: DARMDN(10) on 2,000 random real steps (the earlier one-round runs
    # wrote this arm name).
    "dyna_darmdn10": "SAC inside `ModelEnv` (DARMDN(10) on 2,000 random real steps)",
    "dyna_darmdn10_round1": "SAC inside `ModelEnv`, after round 1 (2,000 random real steps)",
    "dyna_darmdn10_round2": "SAC inside `ModelEnv`, after round 2 (+ 2 of its own real episodes, refitted)",
    "dyna_darmdn10_round3": "SAC inside `ModelEnv`, after round 3 (+ 2 more real episodes, refitted)",
    "sac_real_same_steps": "SAC on Pendulum-v1, the same real steps",
    "sac_real_converged": "SAC on Pendulum-v1, to convergence",
}


def main():
    frame = pl.concat([pl.read_csv(p) for p in sys.argv[1:]]).sort(["arm", "seed"])
    print("| agent | seeds | real steps | model steps | return on Pendulum-v1 (mean ± 90 % CI) | per-seed returns | wall time per seed (s) |")
    print("|---|---:|---:|---:|---:|---|---:|")
    for arm in LABEL:
        rows = frame.filter(pl.col("arm") == arm)
        if rows.is_empty():
            continue
        values = rows["return"].to_list()
        n = len(values)
        half = T90[n - 1] * statistics.stdev(values) / n**0.5 if n > 1 else float("nan")
        print(
            f"| {LABEL[arm]} | {n} | {int(rows['real_steps'].mean()):,} | {int(rows['model_steps'].mean()):,} | "
            f"{statistics.mean(values):.1f} ± {half:.1f} | {', '.join(f'{v:.1f}' for v in values)} | {rows['seconds'].mean():.0f} |"
        )


if __name__ == "__main__":
    main()
