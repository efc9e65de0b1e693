# The two commands of the README: `make demo` runs the main job, `make test` runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTEST_ARGS ?=

.PHONY: demo test test-fast bootstrap openapi fuzz bench pictures fusion-bench sensing-seasons integration-guide

bootstrap:
	@./scripts/bootstrap.sh

demo: bootstrap
	$(VENV)/bin/tpvp demo

test: bootstrap
	$(PY) -m pytest $(PYTEST_ARGS)

test-fast: bootstrap
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

# The contract and the pages rendered from the models: docs/api.md (OpenAPI), docs/options.md (PlannerConfig).
openapi: bootstrap
	$(VENV)/bin/tpvp openapi --output openapi/openapi.json --reference docs/api.md
	$(PY) -m tpvp_service.reference docs/options.md

# The reliability suite's schemathesis fuzz with FUZZ_EXAMPLES examples per operation (the suite's
# own run takes 15), on SQLite and PostgreSQL (127.0.0.1:5432; skipped when unreachable).
FUZZ_EXAMPLES ?= 150
fuzz: bootstrap
	TPVP_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PY) -m pytest tests/reliability/test_fuzz.py $(PYTEST_ARGS)

bench: bootstrap
	$(VENV)/bin/tpvp bench --json bench-out/planning.json --markdown bench-out/planning.md

# The README's and docs' pictures (docs/pictures/): benchmark charts, viewer screenshots, season chart.
pictures: bootstrap
	$(PY) scripts/docs_pictures.py

# Realistic sensing (docs/fusion.md): the fusion benchmark and the sensing seasons (tomato and
# maize, both view spaces, every sensing; about an hour on 2 cores), each with its report.
PLANTS_DIR ?= ../shared/data/plants
fusion-bench: bootstrap
	$(VENV)/bin/tpvp bench fusion --dataset $(PLANTS_DIR)/prbonn_4d_tomato --camera paper --pose-error 1,0.25 \
		--json bench-out/fusion-tomato-r1.json --markdown docs/reports/fusion-tomato-r1.md
	$(VENV)/bin/tpvp bench fusion --dataset $(PLANTS_DIR)/prbonn_4d_tomato --camera paper --pose-error 3,1 \
		--json bench-out/fusion-tomato-r3.json --markdown docs/reports/fusion-tomato-r3.md
	$(VENV)/bin/tpvp bench fusion --dataset $(PLANTS_DIR)/phenotrack3d_maize_2022 --camera paper \
		--pose-error 1,0.25 --json bench-out/fusion-maize-r1.json --markdown docs/reports/fusion-maize-r1.md

sensing-seasons: bootstrap
	$(PY) scripts/sensing_seasons.py run bench-out/sensing-seasons
	$(PY) scripts/sensing_seasons.py report bench-out/sensing-seasons docs/reports/sensing-seasons.md

# docs/integration.md: one whole cycle over plain HTTP and with the SDK, run against a real service.
integration-guide: bootstrap
	$(PY) scripts/integration_guide.py --output docs/integration.md
