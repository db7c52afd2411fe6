# pixart_cli: every target a user or CI needs. `make demo` and `make test` work on a fresh machine
# with only Python 3.11+ and make.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
PIXART  = $(BIN)/pixart
OUT    ?= out
PYTEST_WORKERS ?= 2

.PHONY: install demo test test-slow test-all bench figures lint schemas samples nightly clean

# Also byte-compiles the package (py_compile writes .pyc files even where PYTHONDONTWRITEBYTECODE
# is set, as on the lab machines; without them every command recompiles pixart_cli, ~0.15 s CPU).
# Only sources changed since the last run are compiled again.
install: $(VENV)/.installed
	$(BIN)/python -m compileall -q pixart_cli

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

# The whole pipeline on the bundled samples, into out/.
demo: install
	bash samples/pipeline.sh samples $(OUT) "$(PIXART)"

# The fast suite (a few minutes on 2 cores): everything but the tests marked slow.
test: install
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -q -m "not slow"

# Only the slow ones: the large ensembles (honesty of the sigmas over many seeds), the end-to-end
# nights, the 16-camera pipelines, subprocess and terminal tests. CI runs it after `make test`.
test-slow: install
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -q -m slow

# Everything, in one run.
test-all: install
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -q

# Every figure README.md and docs/ quote, each with the command that produced it (bench/figures.py).
figures: install
	$(BIN)/python -m bench figures

bench: install
	PIXART_BENCH_FILTER_MINUTES=$${PIXART_BENCH_FILTER_MINUTES:-60} $(BIN)/python -m bench

lint: install
	$(BIN)/ruff check pixart_cli tests bench
	$(BIN)/mypy pixart_cli

schemas: install
	$(PIXART) schema --write schemas
	$(PIXART) dbc --rig samples/rig.json -o schemas/pixart.dbc

samples: install
	bash samples/make_samples.sh "$(PIXART)"

nightly: install
	bash samples/nightly.sh "$(PIXART)"

clean:
	rm -rf $(OUT) .pytest_cache .mypy_cache .ruff_cache
