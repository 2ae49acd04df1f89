# The few commands people type. `make run` and `make test` each set up everything they need
# (a virtualenv in .venv, the Rust extension built in release mode) on a fresh machine.

VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
RESULTS ?= results

.PHONY: run test setup setup-test lint bench fmt clean

$(VENV)/.created:
	python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	touch $@

## setup: build and install quadnmpc (release) with its runtime dependencies into .venv
setup: $(VENV)/.created
	$(PIP) install --quiet -e .

## setup-test: setup plus test, lint and RL extras
setup-test: $(VENV)/.created
	$(PIP) install --quiet -e '.[test,rl]'

## run: the project's main job — the controller benchmark on the seed's three scenarios
run: setup
	$(VENV)/bin/quadnmpc bench --json $(RESULTS)/bench.json --plots $(RESULTS)

## test: every test — Rust (cargo test) and Python (pytest), plus lints
test: setup-test
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	cargo test --workspace --release
	$(VENV)/bin/ruff check python tests benchmarks
	QUADNMPC_NO_SKIP=1 $(VENV)/bin/pytest -q -rs tests

lint: setup-test
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benchmarks

## bench: the speed benchmarks (tables printed, JSON under benchmarks/results/)
bench: setup-test
	cargo bench -p quadnmpc-plant --bench plant -- --noplot
	$(PY) benchmarks/bench_plant.py
	$(PY) benchmarks/bench_nmpc.py
	$(PY) benchmarks/bench_env.py

fmt:
	cargo fmt --all
	$(VENV)/bin/ruff format python tests benchmarks

clean:
	rm -rf $(VENV) target
