# The few commands people type. `make run` and `make test` each set up everything they need
# (a virtualenv in .venv, the Rust extension built in release mode) on a fresh machine.

VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
RESULTS ?= results

# CPU=native builds the Rust code for this machine's instruction set (-C target-cpu=native):
# 1.06-1.21x faster cold NMPC labels here (rust/nmpc/ABLATION.md, "Cold-start labels"), but the
# build then runs only on CPUs that have the build host's instructions, so it is off by default:
# leave it off for a venv shared with other machines (Ray workers on other hosts).
CPU ?=
ifneq ($(CPU),)
export RUSTFLAGS += -C target-cpu=$(CPU)
endif

.PHONY: run test setup setup-test lint bench fmt sync-docs clean mutants mutants-rust mutants-py mutants-learn setup-mutants

$(VENV)/.created:
	python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	touch $@

## setup: build and install quadnmpc (release) with its runtime dependencies into .venv
setup: $(VENV)/.created
	$(PIP) install --quiet -e .

## setup-test: setup plus test, lint, RL, data, Ray, video and multi-agent extras
setup-test: $(VENV)/.created
	$(PIP) install --quiet -e '.[test,rl,data,ray,video,multi]'

## run: the project's main job — the controller benchmark on the seed's three scenarios
run: setup
	$(VENV)/bin/quadnmpc bench --json $(RESULTS)/bench.json --plots $(RESULTS)

## test: every test — Rust (cargo test) and Python (pytest), plus lints
test: setup-test
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	cargo test --workspace --release
	$(VENV)/bin/ruff check python tests benchmarks tools oracles
	QUADNMPC_NO_SKIP=1 $(VENV)/bin/pytest -q -rs tests

lint: setup-test
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	$(VENV)/bin/ruff check python tests benchmarks tools oracles

## bench: the speed benchmarks (tables printed, JSON under benchmarks/results/)
bench: setup-test
	cargo bench -p quadnmpc-plant --bench plant -- --noplot
	$(PY) benchmarks/bench_plant.py
	$(PY) benchmarks/bench_nmpc.py
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_shm.py

## mutants: mutation testing, scoped to fit well under an hour on 2 cores (not part of `test`);
## scores and the surviving mutants judged harmless are in docs/testing.md
mutants: mutants-rust mutants-py mutants-learn

# cargo-mutants edits the tree in place (one mutant at a time, restored after each) so the
# `mutants` profile's incremental build in target/ is reused: do not edit rust/ during a run.
CARGO_MUTANTS := cargo mutants --in-place --test-tool cargo --profile mutants \
	--no-shuffle --minimum-test-timeout 60
MUTANTS_ENV  := -p quadnmpc-env -f rust/env/src/config.rs -F 'validate|check_range'
MUTANTS_NMPC := -p quadnmpc-nmpc -f rust/nmpc/src/sqp/merit.rs -f rust/nmpc/src/sqp/warm.rs

mutants-rust:
	@cargo mutants --version >/dev/null 2>&1 || cargo install --locked cargo-mutants
	$(CARGO_MUTANTS) $(MUTANTS_ENV) -o target/mutants-env -- --lib --tests
	$(CARGO_MUTANTS) $(MUTANTS_NMPC) -o target/mutants-nmpc -- --lib --tests

## setup-mutants: setup-test plus mutmut
setup-mutants: $(VENV)/.created
	$(PIP) install --quiet -e '.[test,rl,mutants]'

# mutmut 3 maps file paths to modules by stripping `src/` only, so it runs in a staging copy with
# python/ as src/; its configuration is [tool.mutmut] in pyproject.toml. `build_config` (274
# mutants, each running every selected test) is left out to keep the run within the hour.
MUTMUT_DIR := target/mutmut
MUTMUT_NAMES := 'quadnmpc.envs._common.*' 'quadnmpc.envs._config.x_[!b]*' \
                'quadnmpc.envs.quad_env.*' 'quadnmpc.vector.*' 'quadnmpc.sb3.*' \
                'quadnmpc.policies.*' 'quadnmpc.cli.*'
mutants-py: setup-mutants
	rm -rf $(MUTMUT_DIR) && mkdir -p $(MUTMUT_DIR)
	cp -r python $(MUTMUT_DIR)/src
	cp -r tests oracles pyproject.toml $(MUTMUT_DIR)/
	cd $(MUTMUT_DIR) && $(abspath $(VENV))/bin/mutmut run --max-children 1 $(MUTMUT_NAMES)
	cd $(MUTMUT_DIR) && $(abspath $(VENV))/bin/mutmut results --all true

# The learning layer (DAgger/BC, PPO recipes, the leaderboard and its suite, Minari data), in a
# staging copy of its own; the table formatting (`heatmap`, `tables`) is left out. The shm and
# Ray label paths are not in it: their tests start a server or a Ray cluster per run, which
# mutmut's per-test timeouts do not account for (docs/testing.md).
MUTMUT_LEARN_DIR := target/mutmut-learn
MUTMUT_LEARN := 'quadnmpc.learn.imitate.*' 'quadnmpc.learn.train.*' 'quadnmpc.learn.data.*' \
                'quadnmpc.learn.suite.*' 'quadnmpc.learn.leaderboard.x_[!ht]*' \
                'quadnmpc.learn.leaderboard.x_trajectory_cost*' 'quadnmpc.learn.leaderboard.xǁ*'
mutants-learn: setup-mutants
	rm -rf $(MUTMUT_LEARN_DIR) && mkdir -p $(MUTMUT_LEARN_DIR)
	cp -r python $(MUTMUT_LEARN_DIR)/src
	cp -r tests oracles pyproject.toml $(MUTMUT_LEARN_DIR)/
	sed -i -e 's/^timeout_constant = 1.0$$/timeout_constant = 20.0/' \
	       -e 's/^process_isolation = "fork"$$/process_isolation = "forkserver"/' \
	       $(MUTMUT_LEARN_DIR)/pyproject.toml
	cd $(MUTMUT_LEARN_DIR) && $(abspath $(VENV))/bin/mutmut run --max-children 2 $(MUTMUT_LEARN)
	cd $(MUTMUT_LEARN_DIR) && $(abspath $(VENV))/bin/mutmut results --all true

## sync-docs: copy the docstrings of python/quadnmpc/_core.pyi into the Rust bindings' /// docs
## (the run-time __doc__); rebuild (make setup) to see them in help()
sync-docs:
	python3 tools/sync_docs.py

fmt:
	cargo fmt --all
	$(VENV)/bin/ruff format python tests benchmarks tools oracles

clean:
	rm -rf $(VENV) target
