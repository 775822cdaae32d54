# Two entry points, each creating and using its own virtual environment:
#   make bench   - the main job: `mergebench bench` on the embedded default data
#   make test    - the whole test suite: ruff + pytest
# TORCH_SPEC pins the CPU build that lies on these machines' disk; elsewhere override it,
# e.g. `make test TORCH_SPEC=torch` to take whatever torch>=2.8 your platform offers.
PYTHON ?= python3
TORCH_SPEC ?= torch==2.13.0
BENCH_VENV ?= .venv-bench
TEST_VENV ?= .venv-test
BENCH_OUT ?= bench_out

.PHONY: bench test clean

$(BENCH_VENV)/.installed $(TEST_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(@D)
	$(@D)/bin/pip install --quiet --upgrade pip
	$(@D)/bin/pip install --quiet "$(TORCH_SPEC)" -e ".[dev,commonroad,bench]"
	touch $@

bench: $(BENCH_VENV)/.installed
	$(BENCH_VENV)/bin/mergebench bench --out $(BENCH_OUT)

test: $(TEST_VENV)/.installed
	$(TEST_VENV)/bin/ruff check .
	$(TEST_VENV)/bin/python -m pytest

clean:
	rm -rf $(BENCH_VENV) $(TEST_VENV) $(BENCH_OUT) .pytest_cache .ruff_cache
