# The two commands of the README: `make demo` runs the main job, `make test` runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: demo test test-fast bootstrap openapi bench pictures

bootstrap:
	@./scripts/bootstrap.sh

demo: bootstrap
	$(VENV)/bin/tpvp demo

test: bootstrap
	$(PY) -m pytest $(PYTEST_ARGS)

test-fast: bootstrap
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

openapi: bootstrap
	$(VENV)/bin/tpvp openapi --output openapi/openapi.json

bench: bootstrap
	$(VENV)/bin/tpvp bench --json bench-out/planning.json --markdown bench-out/planning.md

# The README's and docs' pictures (docs/pictures/): benchmark charts, viewer screenshots, season chart.
pictures: bootstrap
	$(PY) scripts/docs_pictures.py
