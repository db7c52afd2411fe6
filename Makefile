# pixart_cli: every target a user or CI needs. `make demo` and `make test` work on a fresh machine
# with only Python 3.11+ and make.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
PIXART  = $(BIN)/pixart
OUT    ?= out
PYTEST_WORKERS ?= 2

.PHONY: install demo test test-all bench lint schemas samples nightly clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

# The whole pipeline on the bundled samples, into out/.
demo: install
	bash samples/pipeline.sh samples $(OUT) "$(PIXART)"

test: install
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -q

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
