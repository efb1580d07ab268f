# The two commands of the README. Each sets the machine up on first use.
VENV := .venv
STAMP := $(VENV)/.installed
# `make demo LIDAR_APP=3dscannerapp` (or strayscanner) records the simulated walks in that app's format
LIDAR_APP ?= multiscan

.PHONY: demo test setup bench
demo: $(STAMP)
	$(VENV)/bin/dungeon demo --lidar-app $(LIDAR_APP)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(VENV)/bin/python $$b || exit 1; done

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh
