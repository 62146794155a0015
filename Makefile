# APR Pianist: `make demo` runs the main job end to end, `make test` runs the suite.
SHELL := /bin/bash
VENV ?= .venv
ENV := source scripts/env.sh &&
DEMO_PRESET ?= demo
PYTEST_ARGS ?=

.PHONY: install test demo lint bench colcon clean

install: $(VENV)/.apr-stamps/editable

$(VENV)/.apr-stamps/editable: scripts/install.sh requirements.txt src/apr_msgs/msg/*.msg
	bash scripts/install.sh

test: install
	$(ENV) python -m ruff check src tests bench scripts
	$(ENV) python -m pytest -q $(PYTEST_ARGS)

demo: install
	$(ENV) python scripts/demo.py --preset $(DEMO_PRESET)

lint: install
	$(ENV) python -m ruff check src tests bench scripts && python -m ruff format --check src tests bench scripts

colcon: install
	$(ENV) colcon build --base-paths src --build-base build/colcon --install-base install

bench: install
	$(ENV) for b in bench/*.py; do python $$b; done

clean:
	rm -rf build install log
