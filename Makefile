# magalign: the first two commands of the README.
#   make demo    create .venv if missing, install magalign into it, run the paper's experiment
#   make test    same set-up, then the linter, the type check and the test suite
#   make bench   same set-up, then the benchmarks (by hand; CI runs tests, not benchmarks):
#                the kernels' and memory's ratios (issue targets), then every model's speed,
#                then the references that are no magnetometer (an attitude, a gyroscope)
#   make fuzz    same set-up, then the command line's fuzzing suite with many more examples

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench fuzz clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/magalign demo

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_cores.py
	$(BIN)/python benchmarks/bench_memory.py --quick
	$(BIN)/python benchmarks/bench_fit.py
	$(BIN)/python benchmarks/bench_references.py

MAGALIGN_FUZZ_EXAMPLES ?= 5000
FUZZ_SECONDS ?= 600
fuzz: $(STAMP)
	MAGALIGN_FUZZ_EXAMPLES=$(MAGALIGN_FUZZ_EXAMPLES) $(BIN)/python -m pytest -p no:cacheprovider \
		--hypothesis-show-statistics tests/test_fuzz_cli.py
	if $(BIN)/python -c 'import atheris' 2>/dev/null; then \
		$(BIN)/python tests/atheris_cli.py -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=4096; \
	else echo "atheris is not installed: coverage-guided fuzzing skipped (pip install atheris)"; fi

clean:
	rm -rf $(VENV) magalign-demo .pytest_cache .ruff_cache .mypy_cache
