# Two entry points, both self-contained on a machine with Python >= 3.11 and make.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run reproduce test lint setup vm-setup bench clean docs reference

$(BIN)/fleet: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	# MAVProxy for the ground-station test, without its map/GUI dependencies (vtk, opencv,
	# matplotlib): headless it needs only these.
	$(BIN)/pip install --quiet --no-deps MAVProxy==1.8.75 pyserial defusedxml pynmeagps
	touch $@

setup: $(BIN)/fleet

# The main job: the four-robot square on the HIL fleet (robot_sim + one firmware process per
# robot, CiA 402 drives on CAN, zenoh, MAVLink), report and logs in runs/square-hil/.
run: setup
	$(BIN)/fleet run square --out runs/square-hil

# The paper's experiments in the reference engine, paper vs measured, in runs/reproduce/.
reproduce: setup
	$(BIN)/fleet reproduce --out runs/reproduce

# The test suite, in three parts. First every test that does not need the cores to itself, on a
# pytest-xdist worker per core: the in-process folders and the lockstep fleets, which are exact at
# any speed. CF_SHARED_CPUS makes a realtime fleet refuse to start there, so a test that needs one
# and is not marked `realtime` fails at once rather than running late. The tests that take minutes
# start first (tests/conftest.py). Beside it, from its start, the vcan suite (tests/vcan, every test
# marked `vcan`) where SocketCAN is: on this host if its kernel has it, else in the QEMU VM
# (tests/vcan/suite.py); its pytest output, each test by name, is printed when it ends. Then the
# tests marked `realtime`, one at a time, since a realtime fleet needs every core for itself.
# pytest exits 5 when it collects nothing; that is a failure here too.
VCAN_SUITE := runs/vcan-suite
test: setup
	$(BIN)/python tests/vcan/suite.py start $(VCAN_SUITE)
	CF_SHARED_CPUS=1 $(BIN)/python -m pytest -q -n auto --dist worksteal -m "not realtime and not vcan" tests; \
	  rc=$$?; $(BIN)/python tests/vcan/suite.py wait $(VCAN_SUITE) || rc=1; exit $$rc
	$(BIN)/python -m pytest -q -m "realtime and not vcan" tests

# Lint: ruff check, ruff format and mypy (all configured in pyproject.toml); fails on any finding.
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# The docs site (MkDocs, Material theme) into site/, warnings as errors: a broken link or anchor
# fails, and so does a generated page (docs/reference/, docs/index.md) older than the code.
docs: setup
	$(BIN)/python -m hil.cli.reference --check docs
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --quiet

# Regenerate those pages from the code: the parsers, the declarations, the EDS, the README.
reference: setup
	$(BIN)/python -m hil.cli.reference docs

# The QEMU VM for the vcan tests where the kernel has no CAN (Debian packages: needs root).
vm-setup: setup
	$(BIN)/fleet vm setup

# Timing figures of the HIL fleet (realtime loop health, lockstep speed, CAN load).
bench: setup
	$(BIN)/fleet bench --out runs/bench

clean:
	rm -rf $(VENV) runs .pytest_cache site
