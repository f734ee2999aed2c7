# Two entry points: `make run` (the default scenario) and `make test` (the whole suite).
# Both set up what they need on a new machine: Debian packages, the .venv, the FMUs.

VENV   := .venv
PY     := $(VENV)/bin/python
WIPRIG := $(VENV)/bin/wiprig
RUFF   := $(VENV)/bin/ruff
FMU    := build/WheeledInvertedPendulum.fmu
FMU_SOURCES := $(wildcard fmu/src/* fmu/include/*) fmu/variables.toml $(addprefix rig/plant/,build.py header.py model_description.py variables.py)
# the hot path compiled with mypyc (rig/compiled.py: MODULES); mypyc reads the types of what they import too
COMPILED := $(VENV)/.compiled
COMPILED_SOURCES := $(shell find rig can_dbc controllers -name '*.py')
LINTED := rig controllers can_dbc tests
# pytest-xdist workers of the parallel part (auto: one a core); more pytest arguments for
# each part, e.g. `make test PYTEST_ARGS=-x`
JOBS   ?= auto
PYTEST_ARGS ?=
# The serial and guest parts collect only the test files that use their mark (collecting all of
# tests/ imports every test module, about 7 s a part): a test can only have a mark its file names.
SERIAL_TESTS := $(shell grep -rl --include='test_*.py' 'mark\.serial\b' tests)
GUEST_TESTS  := $(shell grep -rl --include='test_*.py' 'mark\.vcan_guest\b' tests)

.PHONY: run test lint test-parallel test-serial test-guest fmu compiled clean
.NOTPARALLEL:  # the parts of `make test` run one after the other, even under make -j

run: $(FMU) $(COMPILED)
	$(WIPRIG) run

# The whole suite, in this order:
#   lint           ruff (lint and format check) and the import contracts (lint-imports)
#   test-parallel  every test but the two kinds below, on JOBS workers (pytest-xdist);
#                  tests that share a resource are pinned to one worker (xdist_group, --dist loadgroup)
#   test-serial    the tests marked `serial`, one at a time with nothing beside them
#                  (they need the default Zenoh port 7447 or the machine's timing to themselves)
#   test-guest     the qemu guest suite (`vcan_guest`: scripts/vcan-run), alone: the emulated
#                  guest is slow and its time depends on the host's load
test: lint test-parallel test-serial test-guest

lint: $(VENV)/.installed
	$(RUFF) check $(LINTED)
	$(RUFF) format --check $(LINTED)
	$(VENV)/bin/lint-imports

test-parallel: $(FMU) $(COMPILED)
	$(PY) -m pytest -n $(JOBS) --dist loadgroup -m "not vcan_guest and not serial" $(PYTEST_ARGS)

# exit status 5 (no test selected) is fine here: no test may need to run alone
test-serial: $(FMU) $(COMPILED)
	$(PY) -m pytest -p no:xdist -m "serial and not vcan_guest" $(PYTEST_ARGS) $(SERIAL_TESTS); s=$$?; [ $$s -eq 0 ] || [ $$s -eq 5 ]

test-guest: $(FMU) $(COMPILED)
	$(PY) -m pytest -p no:xdist -m vcan_guest $(PYTEST_ARGS) $(GUEST_TESTS)

fmu: $(FMU)

# Compiled beside their sources (*.so, not committed); without mypy or a C compiler the build says
# so and the rig runs the same sources as pure Python (WIPRIG_PURE=1 forces that anyway)
compiled: $(COMPILED)

$(COMPILED): $(VENV)/.installed $(COMPILED_SOURCES)
	$(PY) -c 'import sys; from rig.compiled import main; sys.exit(main())'
	touch $@

$(FMU): $(VENV)/.installed $(FMU_SOURCES)
	$(WIPRIG) build-fmu

$(VENV)/.installed: pyproject.toml setup.py scripts/install-system-deps
	scripts/install-system-deps
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,compile]'
	touch $@

clean:
	rm -rf build runs $(COMPILED)
	find rig -name '*.so' -delete
