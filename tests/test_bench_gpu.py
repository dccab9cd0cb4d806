"""benchmarks/bench_gpu.py at tiny sizes on the CPU, so that the GPU benchmark cannot rot unseen."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_gpu.py"


@pytest.fixture(scope="module")
def bench_gpu():
    spec = importlib.util.spec_from_file_location("bench_gpu", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quick_run_writes_every_case_and_the_training_figures(bench_gpu, tmp_path):
    out = tmp_path / "gpu.json"
    assert bench_gpu.main(["--quick", "--device", "cpu", "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    sizes = bench_gpu.QUICK
    assert [(r["map"], r["batch_size"]) for r in got["env"]] == [(m, b) for m in sizes["maps"] for b in sizes["batch_sizes"]]
    for row in got["env"]:
        assert row["prior"] == "uniform" and "error" not in row
        assert row["step"]["env_steps_per_s"] > 0 and row["step+observe"]["env_steps_per_s"] > 0
    train = got["train"]
    assert len(train["iterations"]) == sizes["iterations"] and train["median_env_steps_per_s"] > 0
    assert train["rollout_share"] + train["update_share"] == pytest.approx(1.0, abs=0.002)
    assert got["machine"]["device"] == "cpu" and not got["machine"].get("gpu")
