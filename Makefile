# The two commands of the README: `make demo` (main job) and `make test` (everything).
# Both set themselves up: a project virtualenv with libtorch and the Python clients, then a
# release build whose binary finds libtorch through its rpath.

SHELL := /bin/bash
CACHE ?= $(HOME)/.cache/mbrl
VENV ?= $(CACHE)/venv
REFERENCE_DATA ?= $(abspath ../shared/reference-data)

export CARGO_TARGET_DIR ?= $(CACHE)/target
export VIRTUAL_ENV := $(VENV)
export PATH := $(VENV)/bin:$(PATH)
export LIBTORCH_USE_PYTORCH := 1
export MBRL_PYTHON := $(VENV)/bin/python
export MBRL_REFERENCE_DATA := $(REFERENCE_DATA)

MBRL := $(CARGO_TARGET_DIR)/release/mbrl
TRACES := traces

MODELS := models

.PHONY: demo test slurm-up slurm-down venv build package demo-traces demo-models demo-eval demo-plan demo-loop demo-render bench clean-demo

venv:
	@if ! cmp -s requirements.txt $(VENV)/.mbrl-requirements; then \
	  echo "setting up $(VENV) (PyTorch for tch, and the Python clients the tests use)"; \
	  python3 -m venv $(VENV) && \
	  $(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements.txt && \
	  cp requirements.txt $(VENV)/.mbrl-requirements; \
	fi

build: venv
	cargo build --release --locked

# The Python package `microbrl` (python/): maturin builds its extension against the same
# target folder and libtorch, then pip installs the wheel into the project venv, so pytest
# and the examples run against the installed build, not the source folder.
WHEELS := $(CACHE)/wheels
package: build
	rm -rf $(WHEELS)
	cd python && maturin build --release --locked --auditwheel skip --out $(WHEELS)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check --force-reinstall --no-deps $(WHEELS)/microbrl-*.whl

# The Slurm tests need a cluster: `slurm-up` starts a single-node one (installing Debian's
# slurm-wlm and munge as root when missing). Where it cannot, the tests say so loudly and
# skip only themselves.
test: package
	scripts/debian-packages.sh
	@conf=$$(scripts/slurm-cluster.sh up) && eval "$$conf" || echo "!!! make test: no Slurm cluster; the Slurm tests will not run !!!" >&2; \
	cargo test --release --locked
	@# pytest exits 5 when it collects nothing: that fails here like any other non-zero exit.
	MBRL_BIN=$(MBRL) $(VENV)/bin/pytest -p no:cacheprovider -q python/tests

slurm-up:
	@scripts/slurm-cluster.sh up

slurm-down:
	@scripts/slurm-cluster.sh down

REPORTS := reports
RUNS := runs

demo: build demo-traces demo-models demo-eval demo-plan demo-loop demo-render demo-python

bench: build
	$(MBRL) bench train --epochs 5
	$(MBRL) bench plan --repeats 20
	$(MBRL) bench plan --repeats 20 --planner icem:100
	$(MBRL) bench plan --repeats 20 --planner mppi:100

# Stage 1 — traces: record random-policy runs of both systems, import the reference data,
# and check every trace against the simulator.
demo-traces:
	$(MBRL) systems
	$(MBRL) record --system acrobot --policy random --episodes 10 --steps 500 --seed 0 --out $(TRACES)/random_acrobot
	$(MBRL) record --system acrobot_sincos --policy random --episodes 10 --steps 500 --seed 0 --out $(TRACES)/random_acrobot_sincos
	$(MBRL) replay $(TRACES)/random_acrobot.mcap
	$(MBRL) replay $(TRACES)/random_acrobot_sincos.parquet
	@for sys in acrobot acrobot_sincos; do for set in linear random; do \
	  $(MBRL) import $(REFERENCE_DATA)/$$sys/$$set/X_train.csv --system $$sys --policy $$set --out $(TRACES)/reference_$${sys}_$$set || exit 1; \
	  $(MBRL) replay $(TRACES)/reference_$${sys}_$$set.parquet --each-step || exit 1; \
	done; done
	$(MBRL) import $(REFERENCE_DATA)/acrobot/real_traces_random_policy.csv --system acrobot --policy random --out $(TRACES)/reference_acrobot_real_random
	$(MBRL) import $(REFERENCE_DATA)/acrobot/real_traces_rs_true_dynamics.csv --system acrobot --policy true-rs:100 --out $(TRACES)/reference_acrobot_real_rs
	$(MBRL) replay $(TRACES)/reference_acrobot_real_random.mcap --each-step
	$(MBRL) replay $(TRACES)/reference_acrobot_real_rs.mcap --each-step
	@for sys in pendulum cartpole mountaincar_continuous; do \
	  $(MBRL) record --system $$sys --policy random --episodes 5 --steps 200 --seed 0 --out $(TRACES)/random_$$sys || exit 1; \
	  $(MBRL) replay $(TRACES)/random_$$sys.mcap || exit 1; \
	done
	$(MBRL) info $(TRACES)/random_acrobot.parquet

# Stage 2 — models: ARLin (closed form), then a short training run of every other family on
# the reference linear data (the paper's budgets are 100–300 epochs; `--set epochs=N`).
demo-models:
	$(MBRL) train --model arlin --trace $(TRACES)/reference_acrobot_linear.parquet --out $(MODELS)/demo_arlin
	@for m in darnn dmdn:10 darmdn:10 pets gp vae realnvp; do \
	  $(MBRL) train --model $$m --trace $(TRACES)/reference_acrobot_linear.parquet --out $(MODELS)/demo_$${m/:/_} --set epochs=10 || exit 1; \
	done

# Stage 3 — static evaluation: cross-validation on the reference linear data (a short budget;
# drop the --set for the paper's), then the Table-4 report.
demo-eval:
	$(MBRL) eval --models arlin,darnn,darmdn:10,darmdn_det:10 --train $(TRACES)/reference_acrobot_linear.parquet --out $(REPORTS)/demo_static --folds 5 --set epochs=10 --starts 50 --futures 50
	$(MBRL) report static $(REPORTS)/demo_static

# Stage 4 — planning on the true dynamics (the paper's Table 5, few episodes) and a static data
# set made with the paper's "linear" recipe.
demo-plan:
	$(MBRL) optimum --system acrobot --planner rs:100 --episodes 5 --steps 200
	$(MBRL) optimum --system pendulum --planner cem:100 --episodes 5 --steps 200
	$(MBRL) optimum --system cartpole --planner rs:100 --episodes 5 --steps 500
	$(MBRL) dataset linear --system acrobot --seed 0 --out $(TRACES)/made_linear --train-episodes 2 --test-episodes 2 --steps 200

# Stage 5 — a short MBRL loop (3 epochs, a small budget) and its Table-3 report.
demo-loop:
	rm -rf $(RUNS)/demo
	$(MBRL) loop --system acrobot --model darmdn:10 --set epochs=20 --planner rs:100 --epochs 3 --steps 200 --seeds 0..2 --out $(RUNS)/demo
	$(MBRL) report loop $(RUNS)/demo --out $(REPORTS)/demo_loop.md

# Stage 6 — rerun recordings of the demo's data (open each with `rerun FILE.rrd`).
demo-render:
	$(MBRL) render trace $(TRACES)/random_acrobot.mcap --out $(REPORTS)/demo_render/trace.rrd --episodes 2
	$(MBRL) render trace $(REPORTS)/demo_static/futures.mcap --out $(REPORTS)/demo_render/futures.rrd --episodes 50
	$(MBRL) render trace $(RUNS)/demo/seed_0/trace.mcap --out $(REPORTS)/demo_render/loop_episodes.rrd
	$(MBRL) render loop $(RUNS)/demo --out $(REPORTS)/demo_render/curves.rrd
	$(MBRL) render calibration $(REPORTS)/demo_static --out $(REPORTS)/demo_render/calibration.rrd
	$(MBRL) render futures --trace $(TRACES)/reference_acrobot_linear.parquet --models darmdn:10,pets --model-files $(MODELS)/demo_darmdn_10,$(MODELS)/demo_pets --episode 3 --start 18 --out $(REPORTS)/demo_render/futures_simulated.rrd
	$(MBRL) render futures --trace $(TRACES)/reference_acrobot_linear.parquet --models gp,vae,realnvp --model-files $(MODELS)/demo_gp,$(MODELS)/demo_vae,$(MODELS)/demo_realnvp --episode 3 --start 18 --out $(REPORTS)/demo_render/futures_simulated_gp_vae_realnvp.rrd
	$(MBRL) render futures --trace $(TRACES)/reference_acrobot_linear.parquet --futures $(REPORTS)/demo_static/futures.mcap --models arlin,darnn,darmdn:10 --split valid --out $(REPORTS)/demo_render/futures_figure.rrd
	@echo "recordings in $(REPORTS)/demo_render/: open one with  $(VENV)/bin/rerun $(REPORTS)/demo_render/trace.rrd"

# Stage 7 — the Python package: a trained model as a gymnasium environment, and a committed
# report's table as a polars frame and a figure.
demo-python: package
	$(VENV)/bin/python examples/python_tour.py --trace $(TRACES)/random_pendulum.parquet --report $(REPORTS)/static_acrobot_linear --out $(REPORTS)/demo_python

clean-demo:
	rm -f $(TRACES)/*.mcap $(TRACES)/*.parquet $(TRACES)/*.partial
	rm -rf $(MODELS) $(RUNS) $(REPORTS)/demo_*
