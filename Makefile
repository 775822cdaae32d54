# Two entry points, each creating and using its own virtual environment:
#   make bench   - the main job: `mergebench bench` on the embedded default data
#   make test    - the whole test suite: ruff + pytest
#   make docs    - the documentation site (Sphinx) into docs/_build/html, warnings as errors
# TORCH_SPEC pins the CPU build that lies on these machines' disk; elsewhere override it,
# e.g. `make test TORCH_SPEC=torch` to take whatever torch>=2.8 your platform offers.
PYTHON ?= python3
TORCH_SPEC ?= torch==2.13.0
BENCH_VENV ?= .venv-bench
TEST_VENV ?= .venv-test
BENCH_OUT ?= bench_out

.PHONY: bench test docs clean

# extras per venv: the bench needs none beyond the package; the tests also run the docs build,
# the Ray back end, the CommonRoad reader and the highway-env speed baselines
$(BENCH_VENV)/.installed: EXTRAS = bench
$(TEST_VENV)/.installed: EXTRAS = dev,commonroad,bench,docs,ray
$(BENCH_VENV)/.installed $(TEST_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(@D)
	$(@D)/bin/pip install --quiet --upgrade pip
	$(@D)/bin/pip install --quiet "$(TORCH_SPEC)" -e ".[$(EXTRAS)]"
	touch $@

bench: $(BENCH_VENV)/.installed
	$(BENCH_VENV)/bin/mergebench bench --out $(BENCH_OUT)

test: $(TEST_VENV)/.installed
	$(TEST_VENV)/bin/ruff check .
	$(TEST_VENV)/bin/python -m pytest

docs: $(TEST_VENV)/.installed
	$(TEST_VENV)/bin/sphinx-build -b html -W --keep-going -q docs docs/_build/html
	$(TEST_VENV)/bin/python docs/check_site.py docs/_build/html

clean:
	rm -rf $(BENCH_VENV) $(TEST_VENV) $(BENCH_OUT) .pytest_cache .ruff_cache docs/_build docs/_generated
