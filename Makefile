# facecloning — every set-up step a new machine needs is here. See README.md.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
REQUIREMENTS := requirements/engine.txt requirements/service.txt requirements/gateway.txt requirements/test.txt
PIP_INSTALL := $(BIN)/pip install -q --disable-pip-version-check
# Source archives (sfepy, the project itself) build in isolated environments: their tools are pinned too.
BUILD_PINS := --build-constraint requirements/build-constraints.txt

.PHONY: install test test-python test-frontend demo serve bench lint clean

$(STAMP): pyproject.toml $(REQUIREMENTS) requirements/constraints.txt requirements/build-constraints.txt \
          $(wildcard requirements/apt-*.txt)
	bash scripts/install_system_deps.sh
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "facecloning needs Python 3.11 (set PYTHON=...)"'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL) pip==25.3
	$(PIP_INSTALL) $(BUILD_PINS) -c requirements/constraints.txt $(addprefix -r ,$(REQUIREMENTS))
	$(PIP_INSTALL) $(BUILD_PINS) --no-deps -e .
	touch $@

install: $(STAMP)

## make test: install everything (apt, venv, pinned pip packages, npm) and run the whole suite.
test: install
	bash scripts/ensure_services.sh
	$(MAKE) lint
	$(MAKE) test-python
	$(MAKE) test-frontend

test-python: install
	$(BIN)/python -m pytest

test-frontend:
	@if [ -f frontend/package.json ]; then bash scripts/test_frontend.sh; else echo "no frontend yet"; fi

## make demo: the main job — runs the demo end to end and prints where the results are.
demo: install
	bash scripts/demo.sh

serve: install
	bash scripts/ensure_services.sh
	bash scripts/serve.sh

# The benchmarks that run as they are; bench_design, bench_preview, bench_service_design and the browser
# frame-time script take a bundle or a mode (their docstrings say how; figures in docs/benchmarks.md).
BENCH_STANDALONE := bench_fem bench_material_fit bench_skin_mesh bench_service bench_gateway bench_hostile_uploads
bench: install
	for name in $(BENCH_STANDALONE); do $(BIN)/python benchmarks/$$name.py || exit 1; done

## make lint: ruff (checks and format) on the Python, ESLint and Prettier on the browser app (`make test` runs it
## first). `.venv/bin/ruff format $(PYTHON_SOURCES)` and `npx prettier --write .` in frontend/ fix the formatting.
PYTHON_SOURCES := worker backend hardware_gateway tests benchmarks scripts
lint: install
	$(BIN)/ruff check $(PYTHON_SOURCES)
	$(BIN)/ruff format --check $(PYTHON_SOURCES)
	@if [ -f frontend/package.json ]; then bash scripts/lint_frontend.sh; fi

clean:
	rm -rf $(VENV) var .pytest_cache
