# The README's two commands: `make demo` (set-up + main job) and `make test` (set-up + tests).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: demo test lint install install-test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# CPU build of torch first where this machine has it on disk (no multi-GB CUDA download); elsewhere pip
# resolves torch normally when the project is installed.
$(VENV)/.torch: | $(BIN)/python
	$(BIN)/python -m pip install -q --no-index --no-deps torch==2.13.0 >/dev/null 2>&1 \
		&& $(BIN)/python -m pip install -q torch==2.13.0 \
		&& echo "torch: CPU build 2.13.0 from local disk" \
		|| echo "torch: no local CPU build; pip resolves torch from the index"
	touch $@

# constraints.txt: the exact versions the committed results were made with (MuJoCo releases change the physics).
$(VENV)/.installed: pyproject.toml constraints.txt $(VENV)/.torch
	$(BIN)/python -m pip install -q -c constraints.txt -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml constraints.txt $(VENV)/.installed
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[test,cluster,docs]"
	touch $@

install: $(VENV)/.installed
install-test: $(VENV)/.installed-test

demo: install
	$(BIN)/stability-nav demo

test: install-test
	$(BIN)/python -m pytest -q

# The house rules: ruff (style, imports, complexity <= 10), the import-linter layer contracts and the docs
# site (MkDocs with the API reference from the docstrings; warnings fail it).
lint: install-test
	$(BIN)/ruff check .
	$(BIN)/python .ci/lint_imports.py
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -q

bench: install
	$(BIN)/python benchmarks/bench_sim.py

clean:
	rm -rf $(VENV) runs site build/api_mirror
