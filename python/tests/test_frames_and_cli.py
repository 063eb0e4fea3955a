"""Traces and tables as polars frames, checked against the Python `mcap` reader and pyarrow;
the CLI through `run`; and Ctrl-C in a long fit."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

import microbrl
from conftest import REPO, mbrl


def test_open_trace_is_the_mirror_and_agrees_with_the_mcap(traces):
    base = traces["cartpole"]
    frame, info = microbrl.open_trace(f"{base}.mcap", info=True)
    assert frame.equals(pl.from_arrow(pq.read_table(f"{base}.parquet")))
    with open(f"{base}.mcap", "rb") as f:
        reader = make_reader(f)
        metadata = {k: v for m in reader.iter_metadata() for k, v in m.metadata.items()}
        messages = sum(1 for _ in reader.iter_messages())
    assert info["content_hash"] == metadata["content_hash"]
    assert info["metadata"]["system"] == "cartpole" == info["spec"]["name"]
    assert messages >= frame.height


def test_a_trace_whose_pair_disagrees_is_refused(work, traces):
    a, b = work / "pair_a", work / "pair_b"
    mbrl("record", "--system", "pendulum", "--policy", "random", "--episodes", "1", "--steps", "5", "--seed", "1", "--out", a)
    mbrl("record", "--system", "pendulum", "--policy", "random", "--episodes", "1", "--steps", "5", "--seed", "2", "--out", b)
    os.replace(f"{b}.parquet", f"{a}.parquet")
    line = mbrl("info", f"{a}.mcap", ok=False).stderr.strip()
    with pytest.raises(ValueError) as e:
        microbrl.open_trace(f"{a}.mcap")
    assert line == f"error: {e.value}"


def test_metric_and_loop_tables_read_as_polars_reads_them(work):
    committed = REPO / "reports" / "static_acrobot_linear"
    metrics = microbrl.read_metrics(committed)
    assert metrics.equals(pl.read_parquet(committed / "metrics.parquet")) and metrics.height > 0
    run = work / "loop_run"
    mbrl("loop", "--system", "pendulum", "--model", "arlin", "--planner", "rs:20,horizon=5", "--epochs", "2", "--steps", "20", "--seeds", "0..2", "--out", run)
    table = microbrl.read_loop(run)
    assert table.equals(pl.read_parquet(run / "epochs.parquet"))
    assert sorted(set(table["seed"].to_list())) == [0, 1]
    with pytest.raises(FileNotFoundError):
        microbrl.read_metrics(work)


def test_run_is_the_cli(work):
    done = microbrl.run("systems", capture=True)
    assert done.returncode == 0 and "acrobot_sincos" in done.stdout
    assert done.stdout == mbrl("systems").stdout
    with pytest.raises(RuntimeError, match="unknown system"):
        microbrl.run("optimum", "--system", "nosuch", "--planner", "rs:10")
    # The command-line parser's own errors keep what went wrong, not only its --help hint.
    with pytest.raises(RuntimeError, match="^error: unrecognized subcommand 'nonsense'"):
        microbrl.run("nonsense")
    with pytest.raises(RuntimeError, match="unexpected argument '--no-such-flag'"):
        microbrl.run("systems", "--no-such-flag")


def test_ctrl_c_stops_a_long_fit_and_the_interpreter_goes_on(traces):
    code = f"""
import microbrl, sys
print("ready", flush=True)
try:
    microbrl.fit("darmdn:10", "{traces['acrobot']}.parquet", set={{"epochs": 100000}})
    print("finished")
except KeyboardInterrupt:
    print("interrupted", flush=True)
m = microbrl.fit("arlin", "{traces['acrobot']}.parquet")
print("then", m.name, flush=True)
"""
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    time.sleep(4)
    started = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    assert out.split() == ["interrupted", "then", "arlin"], (out, err)
    assert time.monotonic() - started < 30
