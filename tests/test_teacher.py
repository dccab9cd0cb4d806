"""Teacher data and DAgger: the learner's whole team drives when asked to, the teacher labels."""

from __future__ import annotations

import numpy as np

from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import MapPool, make_worlds
from hmars_rl.policies.team import TeamSpec
from hmars_rl.trainers import teacher
from hmars_rl.policies.checkpoint import build_policy

from .test_trainers import tiny


def setup():
    exp = tiny("/nonexistent")
    core = SearchCore(exp.env, make_worlds(exp.env, 1), 1)
    spec = TeamSpec.of(core)
    learner = {"spec": spec, "cfg": exp.train.policy, "state": build_policy(spec, exp.train.policy, 7).state_dict()}
    return exp.env, learner


def run(env, learner=None, beta=1.0):
    return teacher.rollout(env, MapPool(1), [0], 2, 16, seed=3, region_every=1, learner=learner, beta=beta)


def test_dagger_with_beta_one_is_the_teachers_own_rollout():
    env, learner = setup()
    alone, mixed = run(env), run(env, learner, beta=1.0)
    assert alone.keys() == mixed.keys()
    for k in alone:
        np.testing.assert_array_equal(alone[k], mixed[k], err_msg=k)


def test_dagger_with_beta_zero_visits_the_learners_states_with_teacher_labels():
    env, learner = setup()
    alone, driven = run(env), run(env, learner, beta=0.0)
    # Same first state, then the untrained learner takes the team elsewhere.
    first_step = 2 * 4  # 2 environments x 4 agents
    np.testing.assert_array_equal(alone["cell_window"][:first_step], driven["cell_window"][:first_step])
    assert not np.array_equal(alone["cell_window"], driven["cell_window"])
    # Labels stay legal moves of the visited states (the teacher's, not the learner's, mask-checked).
    legal = np.take_along_axis(driven["cell_mask"], driven["cell_action"][:, None].astype(np.int64), 1)
    assert legal.all()
    assert len(driven["region_target"]) > 0 and (driven["region_target"] < driven["region_n_regions"]).all()


def test_a_fractional_epoch_visits_that_share_of_each_levels_rows():
    import pytest

    from hmars_rl.policies.team import TeamPolicy, region_pools
    from hmars_rl.trainers import bc

    env, learner = setup()
    data = run(env)
    core = SearchCore(env, make_worlds(env, 1), 1)
    policy = TeamPolicy(learner["spec"], learner["cfg"])
    seen = {"cell": 0, "region": 0}
    for g in policy.spec.groups:
        nets = {"cell": policy.groups[g].cell, "region": policy.groups[g].region.encoder}  # bc reads pixel logits
        for level in seen:
            nets[level].register_forward_hook(
                lambda m, args, out, level=level: seen.__setitem__(level, seen[level] + out.shape[0]))
    pools = region_pools(core)
    for fraction in (1.0, 0.25):
        seen.update(cell=0, region=0)
        bc.clone(policy, data, pools, bc.CloneSettings(epochs=2, batch_size=8, lr=1e-3, seed=0, epoch_fraction=fraction))
        want = {lvl: 2 * sum(max(1, round(fraction * int(np.isin(data[f"{lvl}_agent"], policy.spec.agents(g)).sum())))
                             for g in policy.spec.groups) for lvl in seen}
        assert seen == want, fraction
    assert want["cell"] < len(data["cell_action"]) * 2  # the quarter epoch did visit fewer rows
    with pytest.raises(ValueError, match="epoch_fraction: must lie in .*got 0.0"):
        bc.clone(policy, data, pools, bc.CloneSettings(epochs=1, batch_size=8, lr=1e-3, seed=0, epoch_fraction=0.0))
    with pytest.raises(ValueError, match="augment: levels are 'cell' and 'region', got \\('cells',\\)"):
        bc.clone(policy, data, pools, bc.CloneSettings(epochs=1, batch_size=8, lr=1e-3, seed=0, augment=("cells",)))


def test_the_teachers_masked_waiting_defuse_is_labelled_as_the_stay_the_simulator_executes():
    """Under defuse.mask_idle the teacher plays the same states (a masked defuse is a stay) and its
    labels differ only where its lone waiting defuse is masked: there the label is stay."""
    import dataclasses

    env, _ = setup()
    out = {}
    for idle in (False, True):
        cfg = dataclasses.replace(env, defuse=dataclasses.replace(env.defuse, mask_idle=idle))
        out[idle] = teacher.rollout(cfg, MapPool(1), [0], 2, 120, seed=3, region_every=4)
    np.testing.assert_array_equal(out[False]["cell_window"], out[True]["cell_window"])
    defuse = out[True]["cell_mask"].shape[1] - 1
    changed = out[False]["cell_action"] != out[True]["cell_action"]
    assert changed.any()  # the teacher waited at a mine alone at least once
    assert (out[False]["cell_action"][changed] == defuse).all() and (out[True]["cell_action"][changed] == 0).all()
    assert not out[True]["cell_mask"][changed, defuse].any() and out[False]["cell_mask"][changed, defuse].all()
    legal = np.take_along_axis(out[True]["cell_mask"], out[True]["cell_action"][:, None].astype(np.int64), 1)
    assert legal.all()
