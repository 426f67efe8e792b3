# MATE-RL developer commands. `make help` lists them. The README's two commands are
# `make demo` (main job) and `make test` (every test); both set everything up on a fresh machine.

SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
export VIRTUAL_ENV := $(abspath $(VENV))
# The ONNX Runtime library the Rust runtime loads (from the onnxruntime wheel); empty -> its own search.
export ORT_DYLIB_PATH ?= $(shell $(PY) -c "import onnxruntime, pathlib; print(next((pathlib.Path(onnxruntime.__file__).parent / 'capi').glob('libonnxruntime.so*')))" 2>/dev/null)
DEPS_STAMP := $(VENV)/.deps-installed
BUILD_STAMP := $(VENV)/.core-built
RUST_SOURCES := $(shell find rust -name '*.rs' -o -name Cargo.toml) Cargo.toml Cargo.lock pyproject.toml

.DEFAULT_GOAL := help
.PHONY: help setup build demo test test-rust test-python lint fmt bench bench-training clean reproduce-curves reproduce-reference reproduce-bpush reproduce-rware reproduce-table1-lbf reproduce-table1-bpush reproduce-table1-mpe reproduce-table1-rware reproduce-mix-lag reproduce-all reproduce-report

help: ## list the targets
	@grep -hE '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk -F':.*?## ' '{printf "  make %-12s %s\n", $$1, $$2}'

$(DEPS_STAMP): requirements/dev.txt requirements/train.txt requirements/export.txt requirements/reference.txt requirements/analysis.txt requirements/interop.txt requirements/render.txt requirements/benchmarl.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements/dev.txt -r requirements/train.txt -r requirements/export.txt -r requirements/analysis.txt -r requirements/interop.txt -r requirements/render.txt
	$(PY) -m pip install -q --disable-pip-version-check -r requirements/reference.txt || echo "warning: reference envs not installed; differential tests will skip"
	rm -rf $(VENV)/benchmarl-overlay && $(PY) -m pip install -q --disable-pip-version-check --no-deps --target $(VENV)/benchmarl-overlay -r requirements/benchmarl.txt
	touch $@

$(BUILD_STAMP): $(DEPS_STAMP) $(RUST_SOURCES)
	$(VENV)/bin/maturin develop --release -q
	touch $@

setup: $(BUILD_STAMP) ## create .venv, install pinned Python deps, build the Rust extension

build: $(BUILD_STAMP) ## (re)build the Rust extension into .venv

DEMO_TASK ?= lbf-8x8-2p-2f
DEMO_STEPS ?= 60k

demo: setup ## the main job: random play (returns, steps/s, GIF), then train Mix-MATE -> export ONNX -> evaluate + render in Rust
	cargo build --release -q -p mate-cli
	$(VENV)/bin/mate demo
	rm -rf out/demo-run out/demo-team
	$(VENV)/bin/mate train --task $(DEMO_TASK) --algorithm mix-mate --steps $(DEMO_STEPS) --seed 0 --run-dir out/demo-run
	$(VENV)/bin/mate export out/demo-run --out out/demo-team
	target/release/mate-rt eval out/demo-team --episodes 32 --greedy
	target/release/mate-rt render --bundle out/demo-team --greedy --steps 50 --out out/demo-team.gif

test: setup lint test-rust test-python ## every test: lints, Rust unit/golden/property tests, Python tests, stub check

test-rust: ## Rust tests (golden replays, rules, properties); the closed-loop example runs; the native-only runtime builds
	cargo test --workspace --exclude mate-py --quiet
	cargo run --profile test -p mate-runtime --example closed_loop --quiet -- models/lbf-8x8-2p-2f-mix-mate 8
	cargo run --profile test -p mate-runtime --example closed_loop --quiet -- models/lbf-8x8-2p-2f-mix-mate 8 --native
	cargo check -p mate-runtime --no-default-features --quiet

test-python: setup ## Python tests and the stub check
	$(PY) -m pytest tests/python tests/e2e -m "slow or not slow"
	$(PY) -m mypy.stubtest mate._core

lint: setup ## rustfmt, clippy -D warnings, ruff
	cargo fmt --all --check
	cargo clippy --workspace --all-targets --quiet -- -D warnings
	$(VENV)/bin/ruff check python tests
	$(VENV)/bin/ruff format --check python tests
	$(PY) -m mypy

fmt: setup ## format Rust and Python
	cargo fmt --all
	$(VENV)/bin/ruff format python tests
	$(VENV)/bin/ruff check --fix python tests

bench: setup ## env benchmarks (native, and vs the PyPI reference envs) and the runtime benchmark; prints figures
	cargo run --release -q -p mate-envs --example bench
	$(PY) benchmarks/bench_envs.py
	$(PY) benchmarks/bench_runtime.py
	$(PY) benchmarks/bench_cli.py

bench-training: setup ## training throughput: 100k steps on RWARE tiny, MAA2C vs each MATE variant (minutes)
	$(PY) benchmarks/bench_training.py

reproduce-curves reproduce-reference reproduce-bpush reproduce-rware reproduce-table1-lbf reproduce-table1-bpush reproduce-table1-mpe reproduce-table1-rware: reproduce-%: setup ## the paper-budget reproduction blocks (resumable mate grid; days of CPU: docs/results/README.md)
	docs/results/paper-budget.sh $*
	docs/results/paper-budget.sh export
	docs/results/paper-budget.sh report

reproduce-mix-lag: setup ## Mix-MATE's lag study on rware-tiny-2ag (docs/results/mix-lag/; resumable, about 2 h on 2 cores)
	docs/results/mix-lag/run.sh
	$(PY) docs/results/mix-lag/summarise.py

reproduce-all: setup ## every paper-budget block, one seed at a time (resumable; run it again to continue)
	docs/results/paper-budget.sh all
	docs/results/paper-budget.sh report

reproduce-report: setup ## docs/results/paper-budget/<domain>/ from the committed curve files alone (seconds)
	docs/results/paper-budget.sh report

clean: ## remove build outputs and the venv
	cargo clean
	rm -rf $(VENV) python/mate/_core*.so out
