# First use of any target builds .venv from the project's own files.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
MAP     ?=
CONFIG  ?= configs/default.yaml
OUT     ?= out/demo

.PHONY: venv test demo train bench clean

venv: $(STAMP)

# pyproject.toml declares ranges; constraints.txt holds the exact versions installed here.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first and exactly: the CPU wheel on this disk, not a CUDA build from the index.
	$(BIN)/pip install -q torch==2.13.0
	# ray: the tests start a local Ray cluster (train.collector.backend: ray).
	$(BIN)/pip install -q -c constraints.txt -e '.[dev,ray,serve,video,fast]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest

demo: $(STAMP)
	$(BIN)/hmars demo --config $(CONFIG) --out $(OUT) $(if $(MAP),--map $(MAP),)

train: $(STAMP)
	$(BIN)/hmars train --config $(CONFIG)

# The quick figures of docs/BENCHMARKS.md (a few minutes in all), written to results/; the
# long ones (training throughput, the task benchmark, the study) have their commands there.
# Boston_0_1024 does not ship with the package: timed only where ../shared has it.
BIG_MAP := $(if $(wildcard ../shared/maps/movingai/Boston_0_1024.map),Boston_0_1024,)

bench: $(STAMP)
	$(BIN)/hmars bench env --json results/bench_env.json
	$(BIN)/hmars bench planners --planners hmars --maps Boston_0_256 $(BIG_MAP) --replans 20 --threads 1 \
	    --json results/bench_planners_hmars_tuned.json
	$(BIN)/python benchmarks/bench_onnx_latency.py --json results/bench_onnx.json

clean:
	rm -rf $(VENV) out runs .pytest_cache
