# Marangoni: the two commands a newcomer types are `make bake` and `make test`.
# Both run tools/setup.sh first (idempotent: returns at once when nothing changed).
PY      := .venv/bin/python
SCENE   ?= default
OUT     ?= out/default
FRAMES  ?=
THREADS ?=

.PHONY: setup bake test test-slow bench clean

setup:
	@bash tools/setup.sh

bake: setup
	$(PY) -m pipeline.cli bake $(SCENE) --cache $(OUT) $(if $(FRAMES),--frames $(FRAMES)) $(if $(THREADS),--threads $(THREADS))

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

bench: setup
	$(PY) tools/bench_transfers.py

clean:
	rm -rf out .pytest_cache
	find solver pipeline -name __pycache__ -type d -prune -exec rm -rf {} +
