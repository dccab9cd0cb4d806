"""The simulator's numbers bit for bit against values recorded from the reference implementation.

The batched step and the observations are optimised code (preallocated buffers, cached static
channels, incremental per-cell tables); every optimisation must leave trajectories and
observations unchanged for the same seed. The digests below were recorded by running
:func:`fingerprint` on the eager step of the main branch before those optimisations (commit
afe5212); a change of the simulator's rules must re-record them on purpose.
"""

from __future__ import annotations

import dataclasses
import hashlib

import pytest
import torch

from hmars_rl.envs import EnvConfig
from hmars_rl.envs.core import SearchCore
from tests.conftest import make_world


def _case(name: str):
    cfg = EnvConfig()
    if name == "default_pool":
        cfg.max_steps = 25
        cfg.defuse.mask_idle = True
        worlds = [make_world(), make_world(seed=1)]
        return cfg, worlds, 6
    cfg.max_steps = 30
    cfg.targets.prior = "uniform"
    cfg.targets.n_targets = 12
    cfg.drones.sensor_radius = 3.0
    cfg.humans = dataclasses.replace(cfg.humans, confirm_radius=1.5, sensor_radius=2.5)
    cfg.defuse.mode = "single"
    cfg.observation.global_size = 16
    cfg.observation.window_radius = 3
    return cfg, [make_world(32, 48, seed=2, connectivity=8)], 5


def fingerprint(name: str, steps: int = 60) -> str:
    """sha256 over every step's result, the whole simulator state and every observation of a
    seeded run with random (some illegal) actions, random goals and resets of finished episodes."""
    cfg, worlds, batch = _case(name)
    cfg.validate()
    core = SearchCore(cfg, worlds, batch)
    core.reset(seed=3)
    gen = torch.Generator().manual_seed(5)
    digest = hashlib.sha256()

    def feed(t: torch.Tensor) -> None:
        digest.update(t.detach().contiguous().numpy().tobytes())

    for i in range(steps):
        if i % 7 == 0:
            core.set_goals(torch.randint(-1, core.max_regions, (batch, core.A), generator=gen))
        actions = torch.randint(-1, core.n_actions + 1, (batch, core.A), generator=gen)
        res = core.step(actions)
        for f in dataclasses.fields(res):
            feed(getattr(res, f.name))
        done = res.terminated | res.truncated
        if done.any():
            core.reset(done)
        for k in SearchCore._STATE:
            feed(getattr(core, k))
        for k, v in sorted(core.observe().items()):
            feed(v)
        feed(core.region_inputs(torch.tensor([0, batch - 1, 0]), torch.tensor([1, 0, core.A - 1])))
    return digest.hexdigest()


RECORDED = {
    "default_pool": "920b453bf042797dd0abacb60f143536561fcc009d6ce2c9f1180fb864c1e2d2",
    "uniform_8conn": "b3fd50e336ffce2a395c076b8f51782936b5fbb0f2378bc2d51a63add1e7027d",
}


@pytest.fixture
def one_thread():
    """The digests were recorded with torch's two threads and are the same with one; one keeps the
    many tiny ops from waiting on a second thread of a busy machine (seconds instead of a minute)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("name", sorted(RECORDED))
def test_trajectories_and_observations_are_those_recorded(name, one_thread):
    assert fingerprint(name) == RECORDED[name]


@pytest.mark.parametrize("kh, kw", [(2, 2), (2, 3), (3, 3), (4, 4), (8, 8), (2, 8), (5, 5)])
def test_masks_pooled_as_counts_give_the_float_pools_bits(kh, kw):
    """The searched and open-mine channels pool 0/1 masks as byte counts where that is exact; the
    bits must be those of pooling the float image (block_mean or avg_pool2d, as before)."""
    g = 4
    cfg = EnvConfig()
    cfg.observation.global_size = g
    core = SearchCore(cfg, [make_world(g * kh, g * kw, seed=kh + kw)], 3)
    mask = torch.rand(3, g * kh, g * kw, generator=torch.Generator().manual_seed(kh * kw)) < 0.4
    assert torch.equal(core._pool_mask(mask), core._pool(mask.float()[:, None])[:, 0])
