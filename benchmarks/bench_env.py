"""Simulator throughput benchmark (issue 2): `python benchmarks/bench_env.py --json results/bench_env.json` (what `make bench` runs).

The same as `hmars bench env`; kept here so every benchmark lives in benchmarks/.
"""

import sys

from hmars_rl.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "env", *sys.argv[1:]]))
