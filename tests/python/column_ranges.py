"""Prints the minimum and maximum of the named columns of a Parquet file, read by polars.

Usage: column_ranges.py FILE.parquet COLUMN [COLUMN ...]; prints JSON {COLUMN: [min, max]}.
"""
import json
import sys

import polars as pl

df = pl.read_parquet(sys.argv[1])
print(json.dumps({c: [df[c].min(), df[c].max()] for c in sys.argv[2:]}))
