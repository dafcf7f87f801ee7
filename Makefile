# VER-Sim: `make demo` runs the main job on procedural houses, `make test` runs the tests.
# Both install what they need first (make setup is idempotent: a second run takes seconds).
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out

.PHONY: setup demo test test-slow bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) scripts/demo.py --out $(OUT)/demo

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

bench: setup
	$(PY) benchmarks/bench_labels.py
	$(PY) benchmarks/bench_procedural.py
	$(PY) benchmarks/bench_render.py --viewpoints 8
	$(PY) benchmarks/bench_dataset.py
	$(PY) benchmarks/bench_cva.py --configs tiny,small
	$(PY) benchmarks/bench_state.py
	$(PY) benchmarks/bench_nav.py --batches 1,8,32
	$(PY) benchmarks/bench_perception.py --configs tiny,small

clean:
	rm -rf $(OUT) .pytest_cache
