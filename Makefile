# The two commands of the README: `make train` and `make test`. Both set everything up first.
SHELL := /bin/bash
ARGS ?=
PYTEST_ARGS ?=
SETUP := bash tools/bootstrap.sh
ENV := source install/setup.bash

.PHONY: setup train test test-unit stand bench lint clean

setup:
	@$(SETUP)

train: setup
	@$(ENV) && exec python -m sea_bringup train $(ARGS)

# The browser test (sea_console) needs Chromium: the set-up installs it (as root) or says how.
test:
	@SEA_NEED_BROWSER=1 $(SETUP)
	@$(ENV) && exec python -m pytest $(PYTEST_ARGS)

test-unit: setup
	@$(ENV) && exec python -m pytest -m "not graph" $(PYTEST_ARGS)

stand: setup
	@$(ENV) && exec python -m sea_bringup stand $(ARGS)

bench: setup
	@$(ENV) && exec python bench/run_all.py $(ARGS)

lint: setup
	@$(ENV) && ruff check .

clean:
	rm -rf build install log
