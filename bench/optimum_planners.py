"""Table 5 extended: RS, CEM, iCEM and MPPI on the true dynamics of Acrobot and Pendulum.

Runs `mbrl optimum` for every (system, horizon, planner, n) and prints a Markdown table of
mean reward per step +- 90 % CI, mean sequences evaluated per planning step and the median
planning time per step. Usage: python bench/optimum_planners.py MBRL [EPISODES] > table.md
"""
import json
import subprocess
import sys

MBRL = sys.argv[1]
EPISODES = sys.argv[2] if len(sys.argv) > 2 else "30"
CASES = [("acrobot", 10), ("pendulum", 10), ("pendulum", 30)]
PLANNERS = ["rs", "cem", "icem", "mppi"]

print("| system | horizon | planner | mean reward per step | sequences / step | plan ms / step (p50) |")
print("|---|---|---|---|---|---|")
for system, horizon in CASES:
    for n in (100, 500):
        for planner in PLANNERS:
            out = subprocess.run(
                [MBRL, "optimum", "--system", system, "--planner", f"{planner}:{n}",
                 "--horizon", str(horizon), "--episodes", EPISODES, "--steps", "200",
                 "--seed", "0"],
                check=True, capture_output=True, text=True).stdout
            r = json.loads(out)
            print(f"| {system} | {horizon} | {planner}:{n} | {r['mean_reward']:.3f} ± {r['ci90']:.3f} "
                  f"| {r['sequences_per_step']:.0f} | {r['plan_ms_p50']:.2f} |", flush=True)
