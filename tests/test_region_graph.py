"""The graph region policy: order and padding of the regions do not matter; a graph team trains,
checkpoints record its architecture, format-2 checkpoints are read as cnn teams."""

from __future__ import annotations

import pytest
import torch

from hmars_rl.envs.factory import MapPool
from hmars_rl.envs.region_tokens import AGENT_SCALARS, PATCH_CHANNELS, REGION_SCALARS
from hmars_rl.errors import CheckpointError
from hmars_rl.policies import checkpoint
from hmars_rl.policies.checkpoint import load_checkpoint, load_policy, save_checkpoint
from hmars_rl.policies.region_graph import (
    HERE,
    VALID,
    GraphCritic,
    RegionGraphPolicy,
    adjacency_matrices,
    mix_by_world,
)

from .test_trainers import tiny, train

PATCH = 4


def random_graph(r: int, n: int, seed: int = 0):
    """(n, r, F) tokens of r valid regions (agent in a random one) and (r, r) row-normalised adjacency."""
    gen = torch.Generator().manual_seed(seed)
    start = len(PATCH_CHANNELS) * PATCH * PATCH
    tokens = torch.rand(n, r, start + len(REGION_SCALARS) + len(AGENT_SCALARS), generator=gen)
    tokens[..., start + VALID] = 1.0
    here = start + len(REGION_SCALARS) + HERE
    tokens[..., here] = 0.0
    tokens[torch.arange(n), torch.randint(r, (n,), generator=gen), here] = 1.0
    adj = torch.rand(r, r, generator=gen) < 0.4
    adj = (adj | adj.t()) & ~torch.eye(r, dtype=torch.bool)
    nb = torch.full((1, r, r), -1)
    for k in range(r):
        js = torch.nonzero(adj[k]).reshape(-1)
        nb[0, k, : len(js)] = js
    return tokens, adjacency_matrices(nb)[0], adj


def test_adjacency_matrices_average_over_the_neighbours():
    _, a, adj = random_graph(6, 1)
    h = torch.rand(2, 6, 3)
    want = torch.stack([torch.stack([h[n, adj[k]].mean(0) if adj[k].any() else torch.zeros(3) for k in range(6)])
                        for n in range(2)])
    torch.testing.assert_close(mix_by_world(h, None, a), want)
    torch.testing.assert_close(mix_by_world(h, torch.tensor([1, 0]), torch.stack([torch.eye(6), a])),
                               torch.stack([want[0], h[1]]))


def test_relabelled_regions_permute_the_logits():
    policy = RegionGraphPolicy(PATCH, hidden=16, layers=2).eval()
    tokens, a, _ = random_graph(7, 3)
    mask = torch.ones(3, 7, dtype=torch.bool)
    perm = torch.randperm(7, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        base = policy(tokens, a, mask)
        moved = policy(tokens[:, perm], a[perm][:, perm], mask)
    torch.testing.assert_close(moved, base[:, perm], atol=1e-5, rtol=1e-5)


def test_padding_regions_change_nothing_and_are_never_chosen():
    policy, critic = RegionGraphPolicy(PATCH, hidden=16).eval(), GraphCritic(PATCH, [0, 1], 3, hidden=16).eval()
    tokens, a, _ = random_graph(5, 2)
    padded = torch.cat([tokens, torch.zeros(2, 4, tokens.shape[2])], 1)
    a_pad = torch.zeros(9, 9)
    a_pad[:5, :5] = a
    mask = torch.ones(2, 9, dtype=torch.bool)  # even an unmasked padding region stays unchosen
    state = tokens[..., : -len(AGENT_SCALARS)]
    with torch.no_grad():
        small, big = policy(tokens, a, mask[:, :5]), policy(padded, a_pad, mask)
        v_small = critic(state)
        v_big = critic(torch.cat([state, torch.zeros(2, 4, state.shape[2])], 1))
    torch.testing.assert_close(big[:, :5], small, atol=1e-5, rtol=1e-5)
    assert bool((torch.softmax(big, -1)[:, 5:] == 0).all())
    torch.testing.assert_close(v_big, v_small, atol=1e-5, rtol=1e-5)
    assert v_small.shape == (2, 2, 1)


def test_a_graph_team_trains_and_its_checkpoint_names_its_architecture(tmp_path):
    exp = tiny(tmp_path)
    exp.train.policy.region_arch = "graph"
    exp.train.policy.region_patch = PATCH
    result = train(exp)
    policy = load_policy(result["checkpoint"])
    assert policy.cfg.region_arch == "graph" and isinstance(policy.groups["humans"].region, RegionGraphPolicy)
    saved = load_checkpoint(result["checkpoint"])["policy"]
    assert all(torch.equal(v, saved[k]) for k, v in policy.state_dict().items())


def test_a_format_2_checkpoint_is_a_cnn_team_and_format_1_is_refused_naming_both(tmp_path, monkeypatch):
    exp = tiny(tmp_path)
    payload = load_checkpoint(train(exp)["checkpoint"])
    del payload["config"]["train"]["policy"]["region_arch"]  # what format 2 wrote
    payload.pop("versions")
    for fmt in (2, 1):
        monkeypatch.setattr(checkpoint, "FORMAT", fmt)
        save_checkpoint(tmp_path / f"f{fmt}.pt", payload)
    monkeypatch.undo()
    policy = load_policy(tmp_path / "f2.pt")
    assert policy.cfg.region_arch == "cnn"
    with pytest.raises(CheckpointError, match="format 1, this hmars_rl reads format 3 .and migrates format 2"):
        load_policy(tmp_path / "f1.pt")


def test_teacher_tokens_of_workers_with_other_region_counts_line_up(tmp_path):
    """Two workers over maps of different region counts: the tokens are padded to the largest."""
    from hmars_rl.trainers import teacher

    exp = tiny(tmp_path)
    cfg = exp.train.policy
    cfg.region_arch, cfg.region_patch = "graph", PATCH
    data = teacher.collect(exp.env, teacher.TeacherJob(MapPool(2), 2, 3, 0, 1, workers=2, policy=cfg))
    tokens = data["region_images"]
    start = len(PATCH_CHANNELS) * PATCH * PATCH
    valid = tokens[..., start + VALID].astype(bool)
    assert tokens.ndim == 3 and valid.sum(1).tolist() == data["region_n_regions"].tolist()
    assert len(set(data["region_n_regions"].tolist())) == 2 and not tokens[~valid].any()
