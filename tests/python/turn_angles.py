"""Rewrites a reference-format CSV as a multi-turn encoder would have logged it: each named
angle column is unwrapped along every episode (consecutive values differ by their short way
round, so the column counts turns past ±pi), every other value copied as written.

Usage: turn_angles.py IN.csv OUT.csv COLUMN [COLUMN ...]; prints JSON {COLUMN: [min, max]}.
"""
import csv
import json
import math
import sys


def short_way(d):
    return (d + math.pi) % (2 * math.pi) - math.pi


src, dst, columns = sys.argv[1], sys.argv[2], sys.argv[3:]
with open(src, newline="") as f:
    rows = list(csv.reader(f))
header, body = rows[0], rows[1:]
index = {c: header.index(c) for c in columns}
restart = header.index("restart")
last = {}
for row in body:
    for c, j in index.items():
        v = float(row[j])
        if float(row[restart]) == 1.0 or c not in last:
            unwrapped = v
        else:
            previous_logged, previous_unwrapped = last[c]
            unwrapped = previous_unwrapped + short_way(v - previous_logged)
        last[c] = (v, unwrapped)
        row[j] = repr(unwrapped)
with open(dst, "w", newline="") as f:
    csv.writer(f, lineterminator="\n").writerows([header] + body)
spans = {c: [min(float(r[j]) for r in body), max(float(r[j]) for r in body)] for c, j in index.items()}
print(json.dumps(spans))
