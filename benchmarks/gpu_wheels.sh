#!/usr/bin/env bash
# The wheels benchmarks/bench_gpu.py needs on a GPU machine that has its own Python and CUDA
# build of torch but no network (docs/BENCHMARKS.md, "GPU throughput"). Run where pip can reach
# the index; carry DIR over; install there with
#   python -m venv --system-site-packages .venv-gpu    # sees the machine's CUDA torch
#   .venv-gpu/bin/pip install --no-index --find-links DIR hmars_rl
# usage: benchmarks/gpu_wheels.sh PYTHON_VERSION [DIR]      e.g. benchmarks/gpu_wheels.sh 3.12 wheels
set -euo pipefail
py=${1:?usage: gpu_wheels.sh PYTHON_VERSION [DIR]}
out=${2:-wheels}
here=$(cd "$(dirname "$0")/.." && pwd)
pip=${PIP:-pip}
reqs=$(mktemp)
trap 'rm -f "$reqs"' EXIT
# The core's pins without torch, and without the packages whose metadata pulls torch in (taken
# below without their dependencies, which are listed here instead); no extras (ray, dev).
grep -vE '^(#|$|torch==|torchrl==|tensordict==|ray==|pytest==|hypothesis==|import-linter==)' "$here/constraints.txt" > "$reqs"
printf '%s\n' cloudpickle packaging importlib_metadata orjson 'pyvers>=0.2.3,<0.3' >> "$reqs"
common=(--only-binary=:all: --python-version "$py" --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64
        --platform manylinux_2_17_x86_64 -d "$out")
"$pip" download "${common[@]}" -r "$reqs"
"$pip" download "${common[@]}" --no-deps $(grep -E '^(torchrl|tensordict)==' "$here/constraints.txt") 'hoptorch>=0.1.4'
"$pip" wheel --no-deps -w "$out" "$here"
