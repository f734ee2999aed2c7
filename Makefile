# Two entry points: `make run` (the default scenario) and `make test` (the whole suite).
# Both set up what they need on a new machine: Debian packages, the .venv, the FMUs.

VENV   := .venv
PY     := $(VENV)/bin/python
WIPRIG := $(VENV)/bin/wiprig
FMU    := build/WheeledInvertedPendulum.fmu
FMU_SOURCES := $(wildcard fmu/src/* fmu/include/*) fmu/variables.toml $(addprefix rig/plant/,build.py header.py model_description.py variables.py)

.PHONY: run test fmu clean

run: $(FMU)
	$(WIPRIG) run

test: $(FMU)
	$(PY) -m pytest

fmu: $(FMU)

$(FMU): $(VENV)/.installed $(FMU_SOURCES)
	$(WIPRIG) build-fmu

$(VENV)/.installed: pyproject.toml setup.py scripts/install-system-deps
	scripts/install-system-deps
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@

clean:
	rm -rf build runs
