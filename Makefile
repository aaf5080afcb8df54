# Two commands do everything on a fresh machine (Python >= 3.11, pip):
#   make demo   -- reproduce Experiment 1 of the paper and write its figures to out/experiment1
#   make test   -- run the whole test suite
#   make docs   -- build the documentation site into site/ (mkdocs, warnings are errors)
# Each creates (or reuses) the local virtual environment .venv first, printing each install step.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed

.PHONY: demo test bench docs venv clean

$(STAMP): pyproject.toml
	@echo "==> [1/3] creating the virtual environment $(VENV) (once)"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "==> [2/3] upgrading pip"
	$(BIN)/python -m pip install --upgrade pip
	@echo "==> [3/3] installing minattention and its test extras (jax, numpy, scipy, matplotlib, pytest; about a minute)"
	$(BIN)/python -m pip install -e ".[test]"
	touch $(STAMP)
	@echo "==> installed into $(VENV)"

$(DOCS_STAMP): $(STAMP) docs/requirements.txt
	@echo "==> installing the documentation tools (docs/requirements.txt)"
	$(BIN)/python -m pip install -r docs/requirements.txt
	touch $(DOCS_STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/minattention reproduce --experiment 1 --out out/experiment1 --overwrite

# one worker per core (at most 4: a worker peaks at ~2.4 GB), each test file on one worker (its
# module fixtures are built once): 9 min instead of 12.5 on the 2-core machine
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --maxprocesses 4 --dist loadfile

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py --quick

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) out site
