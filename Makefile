# Set-up commands for a fresh machine. The CPU build of torch is installed first with an
# exact pin, so that pip never resolves an open range to a multi-GB CUDA build.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
EXTRAS := dev,bench,distributed,evotorch,tensorboard,docs,explore

.PHONY: demo test docs bench results lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m train.demo --out out
	$(PY) -m train.cartpole compare --out out/cartpole
	$(PY) -m train.walker compare --out out/walker

# one worker per core; the tests that share a costly module fixture are grouped on one worker
test: $(STAMP)
	$(PY) -m pytest -n auto --dist loadgroup

# the documentation site, into site/; any warning (a broken link, a page left out of the nav,
# a docstring that names a parameter the signature lacks) fails the build
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict --site-dir site

bench: $(STAMP)
	$(PY) -m bench --json bench/results/bench.json

results: $(STAMP)
	$(PY) -m tests.recorded --full

lint: $(STAMP)
	$(PY) -m ruff check .

clean:
	rm -rf $(VENV) out site
