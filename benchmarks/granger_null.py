"""Granger leadership under the null and under coupling: `python benchmarks/granger_null.py --json results/granger_null.json`.

For each null (the plain F-test, ``f``, and the circular-shift surrogates, ``shift``) and
lag criterion, the share of windows given a leader

* for two *independent* AR(1) series, phi 0 to 0.95 (the target: at most about 2 alpha, 0.12);
* for a *coupled* pair, ``b_t = a_{t - lag} + noise`` with ``a`` an AR(1) series scaled to unit
  variance, lags 1-5, noise 0.5 and 1 times the signal (the target: ``a`` found in >= 0.9);
* for two independent persistent grid walkers (heading kept with probability 0.8, the study's
  setting: 450 steps, both velocity components, Bonferroni; ``study.runner.leadership``) and for
  a walker copying the other two steps behind.

All on 60-sample windows tiling 600-sample series (``max_lag`` 5, ``alpha`` 0.05), the walkers in
the study's own windows. Seeds are fixed; the counts are in the JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

from hmars_rl.analysis.granger import GrangerConfig, granger_leadership
from hmars_rl.study.runner import StudyConfig, leadership

MOVES = np.array([(0, 1), (1, 0), (0, -1), (-1, 0)])


def ar1(rng: np.random.Generator, n: int, phi: float) -> np.ndarray:
    return lfilter([1.0], [1.0, -phi], rng.normal(size=n))


def persistent_walk(rng: np.random.Generator, n: int, keep: float = 0.8) -> np.ndarray:
    """A grid walker keeping its heading with probability ``keep``, else a uniform new one."""
    heading = np.empty(n, dtype=int)
    heading[0] = rng.integers(4)
    turn, new = rng.random(n) >= keep, rng.integers(0, 4, n)
    for t in range(1, n):
        heading[t] = new[t] if turn[t] else heading[t - 1]
    return np.vstack([[0, 0], np.cumsum(MOVES[heading], axis=0)])


def leader_share(pairs, cfg: GrangerConfig) -> dict:
    labels = [x for a, b in pairs for x in granger_leadership(a, b, 1.0, cfg).leader]
    return {"windows": len(labels), "a": labels.count("a") / len(labels), "b": labels.count("b") / len(labels),
            "any": 1 - labels.count(None) / len(labels)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--series", type=int, default=40, help="series pairs per setting (10 windows each)")
    ap.add_argument("--walkers", type=int, default=40, help="walker pairs (450 steps each)")
    ap.add_argument("--surrogates", type=int, default=199)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    t0 = time.perf_counter()
    nulls = [("f", "bic"), ("f", "aic"), ("shift", "bic"), ("shift", "aic")]
    out: dict = {"independent": [], "coupled": [], "walkers": []}
    for phi in (0.0, 0.5, 0.9, 0.95):
        rng = np.random.default_rng(0)
        pairs = [(ar1(rng, 600, phi), ar1(rng, 600, phi)) for _ in range(args.series)]
        for null, ic in nulls:
            cfg = GrangerConfig(window_s=60, step_s=60, max_lag=5, ic=ic, null=null, surrogates=args.surrogates,
                                velocity="as_given")
            row = {"phi": phi, "null": null, "ic": ic, **leader_share(pairs, cfg)}
            out["independent"].append(row)
            print(row, flush=True)
    for phi in (0.0, 0.6, 0.9):
        for lag in (1, 2, 3, 4, 5):
            for noise in (0.5, 1.0):
                rng = np.random.default_rng(1)
                pairs = []
                for _ in range(args.series // 2):
                    a = ar1(rng, 600 + lag, phi)
                    a /= a.std()
                    pairs.append((a[lag:], a[:-lag] + noise * rng.normal(size=600)))
                for null, ic in nulls:
                    cfg = GrangerConfig(window_s=60, step_s=60, max_lag=5, ic=ic, null=null,
                                        surrogates=args.surrogates, velocity="as_given")
                    row = {"phi": phi, "lag": lag, "noise": noise, "null": null, "ic": ic, **leader_share(pairs, cfg)}
                    out["coupled"].append(row)
                    print(row, flush=True)
    rng = np.random.default_rng(2)
    walks = [(persistent_walk(rng, 450), persistent_walk(rng, 450)) for _ in range(args.walkers)]
    study = StudyConfig()
    for null, ic in nulls:
        s = dataclasses.replace(study, granger=dataclasses.replace(study.granger, null=null, ic=ic,
                                                                   surrogates=args.surrogates))
        for kind, pairs in (("independent", walks), ("copy, 2 steps behind", [(a, np.vstack([a[:2], a[:-2]]))
                                                                              for a, _ in walks])):
            labels = [x for a, b in pairs for x in leadership(a, b, 2.0, s)["leader"]]
            row = {"walkers": kind, "null": null, "ic": ic, "windows": len(labels),
                   "participant": labels.count("participant") / len(labels),
                   "confederate": labels.count("confederate") / len(labels),
                   "any": 1 - labels.count(None) / len(labels)}
            out["walkers"].append(row)
            print(row, flush=True)
    out["wall_s"] = time.perf_counter() - t0
    out["command"] = "python benchmarks/granger_null.py " + " ".join(
        f"--{k} {v}" for k, v in vars(args).items() if v is not None)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
