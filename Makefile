# Two entry points, both self-contained on a machine with Python >= 3.11 and make.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test setup clean

$(BIN)/fleet: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

setup: $(BIN)/fleet

# The main job: the paper's experiments, paper vs measured, figures in runs/reproduce/.
run: setup
	$(BIN)/fleet reproduce --out runs/reproduce

# The test suite. pytest exits 5 when it collects nothing; that is a failure here too.
test: setup
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) runs .pytest_cache
