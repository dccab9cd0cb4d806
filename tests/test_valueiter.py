"""The compiled value-iteration sweep gives the numpy sweep's values bit for bit, and MARS the
same decisions with either (numba is the optional ``fast`` extra)."""

from __future__ import annotations

import numpy as np
import pytest

from hmars_rl.envs.config import EnvConfig
from hmars_rl.evaluation.bench_planners import make_bench_world
from hmars_rl.planning import valueiter
from hmars_rl.planning.valueiter import neighbour_table, value_iteration
from hmars_rl.rollout.episode import make_episode, run_episode
from hmars_rl.world.generators import generate

pytest.importorskip("numba")


def both(monkeypatch, *args, **kw):
    out = {}
    for compiled in (True, False):
        monkeypatch.setattr(valueiter, "COMPILED", compiled)
        out[compiled] = value_iteration(*args, **kw)
    return out[True], out[False]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_compiled_sweep_equals_the_numpy_sweep_bit_for_bit(monkeypatch, seed):
    rng = np.random.default_rng(seed)
    grid = generate("random", 60, 70, seed=seed, density=0.2)
    table = neighbour_table(grid.graph)
    r = rng.random(table.shape[0]) * (rng.random(table.shape[0]) < 0.05) - 0.01
    (vc, kc), (vn, kn) = both(monkeypatch, table, r, 0.95, tol=1e-6)
    assert kc == kn > 10 and vc.dtype == np.float64
    assert np.array_equal(vc, vn)
    (vc, kc), (vn, kn) = both(monkeypatch, table, r, 0.9, tol=1e-300, max_iter=7)  # stopped by max_iter
    assert kc == kn == 7 and np.array_equal(vc, vn)
    init = rng.random(table.shape[0])
    (vc, _), (vn, _) = both(monkeypatch, table, r, 0.9, init=init)
    assert np.array_equal(vc, vn)


def test_mars_plays_the_same_episode_with_either_sweep(monkeypatch):
    world = make_bench_world("random100")
    runs = {}
    for compiled in (True, False):
        monkeypatch.setattr(valueiter, "COMPILED", compiled)
        ep = make_episode(EnvConfig(), "mars", world=world, seed=3, max_steps=12, compliance=0.9, human_seed=21)
        decisions = []
        log = run_episode(ep.core, ep.planner, humans=ep.humans, seed=3, max_steps=12,
                          on_step=lambda view, d, decisions=decisions: decisions.append(
                              [(n, x.action, x.target_cell, x.value, tuple(sorted(x.values.items())),
                                np.asarray(x.path).tolist()) for n, x in sorted(d.items())]))
        runs[compiled] = (decisions, {k: v for k, v in log.summary().items() if not k.startswith("replan_ms")})
    assert len(runs[True][0]) == 12
    assert runs[True] == runs[False]
