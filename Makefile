# The two commands of the README:
#   make demo   - create .venv, install c3bf with its extras, run `c3bf paper` (report in out/paper/)
#   make test   - create .venv, install c3bf with the dev extra, run the test suite
# and, while developing:
#   make test-fast - the same without the tests marked slow (scenario library, report pipeline, Ray)
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
OUT    ?= out/paper

.PHONY: demo test test-fast bench validity clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.stamp-all: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[viz,baselines,physics,pybullet,fast]"
	touch $@

$(VENV)/.stamp-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $@

demo: $(VENV)/.stamp-all
	$(BIN)/c3bf paper --out $(OUT)

test: $(VENV)/.stamp-dev
	$(BIN)/python -m pytest -n 2 -q

test-fast: $(VENV)/.stamp-dev
	$(BIN)/python -m pytest -n 2 -q -m "not slow"

bench: $(VENV)/.stamp-all
	$(BIN)/c3bf bench

validity: $(VENV)/.stamp-all
	$(BIN)/c3bf validity

clean:
	rm -rf $(VENV) out build src/*.egg-info .pytest_cache .hypothesis
