"""Fold by fold, mbrl's `gp@reference` against the gpytorch peer (`bench/gp_peer.py`) on the
same folds and the same starts: the table and the paired differences of issue "The GP on
sincos is short".

mbrl's values are read from the metric table that `mbrl eval` wrote (split `test`), the peer's
from the JSON lines that `gp_peer.py --starts-from` printed (the default fit's last line of
each fold counts). The CI is the one `mbrl report static` prints, 1.645 standard deviations of the
mean over folds, here of the per-fold differences peer − mbrl: a difference whose CI holds 0
is no difference these folds can see.

Usage: python bench/gp_peer_compare.py METRICS.parquet PEER.jsonl [PEER.jsonl ...]
"""
import json
import math
import sys

import polars as pl


def ci90(values):
    n = len(values)
    mean = sum(values) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else float("nan")
    return mean, 1.645 * sd / math.sqrt(n)


def main():
    metrics, *peer_files = sys.argv[1:]
    test = pl.read_parquet(metrics).filter(pl.col("split") == "test")
    mbrl = {}
    for row in test.filter(pl.col("metric").is_in(["r2", "r2_L"])).iter_rows(named=True):
        mbrl[(row["fold"], row["metric"], row["dimension"])] = row["value"]
    peer = {}
    for path in peer_files:
        for line in open(path):
            line = json.loads(line)
            # The default fit on mbrl's starts: not another choice of inducing points, not a
            # zero prior mean, not a redraw study.
            if (str(line.get("starts", "")).startswith("mbrl's") and line.get("inducing_seed") is None
                    and line.get("prior_mean", "constant") == "constant" and "redraws" not in line):
                peer[line["fold"]] = line
    folds = sorted(f for f in peer if (f, "r2", "all") in mbrl)
    cols = [("R2", "r2", "all", lambda p: p["r2"]),
            ("R2(10)", "r2_L", "all", lambda p: p["r2_10"]),
            ("cos θ1 R2(10)", "r2_L", "cos_theta_1", lambda p: p["r2_10_by_dimension"][0])]
    print("| fold | " + " | ".join(f"{c} mbrl | {c} peer" for c, *_ in cols) + " | peer train CPU s |")
    print("|---" * (2 + 2 * len(cols)) + "|")
    for f in folds:
        cells = []
        for _, metric, dim, of_peer in cols:
            digits = ".5f" if metric == "r2" else ".3f"
            cells += [format(mbrl[(f, metric, dim)], digits), format(of_peer(peer[f]), digits)]
        print(f"| {f} | " + " | ".join(cells) + f" | {peer[f]['train_cpu_s']:.0f} |")
    print()
    for name, metric, dim, of_peer in cols:
        ours = [mbrl[(f, metric, dim)] for f in folds]
        theirs = [of_peer(peer[f]) for f in folds]
        diff = [t - o for o, t in zip(ours, theirs)]
        (m_o, c_o), (m_t, c_t), (m_d, c_d) = ci90(ours), ci90(theirs), ci90(diff)
        higher = sum(d > 0 for d in diff)
        print(f"{name}: mbrl {m_o:.5f} ± {c_o:.5f}, peer {m_t:.5f} ± {c_t:.5f}, "
              f"peer − mbrl {m_d:+.5f} ± {c_d:.5f} over {len(folds)} folds (peer higher on {higher})")


if __name__ == "__main__":
    main()
